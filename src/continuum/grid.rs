//! The periodic grid on Omega = [-pi, pi)^d: geometry, node coordinates, circular lags and wrapping.

use std::f64::consts::PI;

/// Side length of the periodic cube Omega.
pub const PERIOD: f64 = 2.0 * PI;

/// Smallest and largest supported mesh size per axis.
pub const MESH_RANGE: (usize, usize) = (8, 1024);

/// Wraps a coordinate into [-pi, pi) (by a floor, not a division remainder: no libm call, so
/// loops over agents vectorise).
#[inline]
pub fn wrap(x: f64) -> f64 {
    // (x + pi) mod 2 pi: for x in [-3 pi, 3 pi) the subtraction is exact, so this equals the
    // division remainder there
    let s = x + PI;
    let t = s - PERIOD * (s * (1.0 / PERIOD)).floor();
    let t = if t < 0.0 { t + PERIOD } else { t };
    let y = t - PI;
    // rounding can leave y at exactly pi
    if y >= PI {
        y - PERIOD
    } else {
        y
    }
}

/// A regular M^d grid on Omega, nodes at x_j = -pi + j h, stored row-major (axis 0 slowest).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    dim: usize,
    mesh: usize,
}

impl Grid {
    /// Builds a grid; `dim` in 1..=3 and `mesh` in [`MESH_RANGE`] are checked by the configuration.
    pub fn new(dim: usize, mesh: usize) -> Self {
        debug_assert!((1..=3).contains(&dim));
        debug_assert!(mesh >= 2);
        Self { dim, mesh }
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn mesh(&self) -> usize {
        self.mesh
    }

    /// Grid spacing h = 2 pi / M.
    pub fn spacing(&self) -> f64 {
        PERIOD / self.mesh as f64
    }

    /// Cell volume h^d, the quadrature weight of every node.
    pub fn cell_volume(&self) -> f64 {
        self.spacing().powi(self.dim as i32)
    }

    /// Number of nodes M^d.
    pub fn len(&self) -> usize {
        self.mesh.pow(self.dim as u32)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Volume of Omega, (2 pi)^d.
    pub fn volume(&self) -> f64 {
        PERIOD.powi(self.dim as i32)
    }

    /// Coordinate of node index `j` along any axis.
    #[inline]
    pub fn node(&self, j: usize) -> f64 {
        -PI + j as f64 * self.spacing()
    }

    /// Circular lag of index `j`: the offset j h wrapped into [-pi, pi).
    /// Kernels are sampled here, not at node coordinates, so that a circular
    /// convolution by FFT computes sum_k f(x_j - x_k) rho_k h^d.
    #[inline]
    pub fn lag(&self, j: usize) -> f64 {
        let m = self.mesh;
        let jj = if 2 * j < m {
            j as f64
        } else {
            j as f64 - m as f64
        };
        jj * self.spacing()
    }

    /// Splits a flat index into per-axis indices (axis 0 first).
    #[inline]
    pub fn unflatten(&self, mut flat: usize) -> [usize; 3] {
        let mut idx = [0usize; 3];
        for a in (0..self.dim).rev() {
            idx[a] = flat % self.mesh;
            flat /= self.mesh;
        }
        idx
    }

    /// Row-major stride of axis `a`.
    #[inline]
    pub fn stride(&self, a: usize) -> usize {
        self.mesh.pow((self.dim - 1 - a) as u32)
    }

    /// Integral of a grid function over Omega (rectangle rule, spectrally accurate for smooth periodic data).
    pub fn integrate(&self, f: &[f64]) -> f64 {
        f.iter().sum::<f64>() * self.cell_volume()
    }

    /// Squared L2 norm over Omega.
    pub fn norm_sq(&self, f: &[f64]) -> f64 {
        f.iter().map(|v| v * v).sum::<f64>() * self.cell_volume()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn lags_are_circular() {
        let g = Grid::new(1, 8);
        let h = g.spacing();
        let lags: Vec<f64> = (0..8).map(|j| g.lag(j) / h).collect();
        assert_eq!(lags, vec![0.0, 1.0, 2.0, 3.0, -4.0, -3.0, -2.0, -1.0]);
    }

    #[test]
    fn unflatten_inverts_row_major() {
        let g = Grid::new(3, 8);
        let flat = 5 * 64 + 3 * 8 + 7;
        assert_eq!(g.unflatten(flat), [5, 3, 7]);
        assert_eq!(g.stride(0), 64);
        assert_eq!(g.stride(2), 1);
    }

    proptest! {
        #[test]
        fn wrap_lands_in_omega(x in -1.0e6f64..1.0e6) {
            let y = wrap(x);
            prop_assert!((-PI..PI).contains(&y));
            let k = ((x - y) / PERIOD).round();
            prop_assert!((x - y - k * PERIOD).abs() < 1e-6 * (1.0 + x.abs()));
        }
    }
}
