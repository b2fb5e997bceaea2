//! The divergence term div(rho V) of the tracking law, computed on a coarser grid without
//! aliasing (d = 2).
//!
//! rho and V = f * rho lie in the estimate's band (per-axis |k_a| <= K), so their product lies
//! in per-axis |k_a| <= 2 K, and the law keeps its spectrum only in the product's band
//! |k_a| <= B (`law::product_band`). Sampled on an M_c-point grid, a mode k of the product
//! lands on k - j M_c; no mode of the product reaches a kept mode when M_c > 2 K + B. On such
//! a grid the product's kept coefficients equal the fine grid's exactly (up to rounding and the
//! factor (M / M_c)^2 between the two grids' unnormalised transforms), and the central
//! difference of the fine grid is the multiplier i sin(k_a h) / h on them (h the fine spacing).
//! So three inverse and two forward transforms on the M_c grid replace two inverse and one
//! forward transform on the fine one: at d = 2, M = 200, sigma = 0.4 (K = 23, B = 34) M_c is 96,
//! a quarter of the nodes; at the station's sigma = 0.2 (K = 47, B = 68), 192.

use rustfft::num_complex::Complex64;

use super::fft::Spectral;
use super::grid::Grid;

/// Plans, fields and spectra of the coarse product grid; allocation-free per tick.
#[derive(Debug)]
pub struct ProductGrid {
    /// The fine grid's mesh M.
    fine: usize,
    spectral: Spectral,
    /// The estimate's band K these were planned for, and the product's band B.
    band: usize,
    out_band: usize,
    /// sin(k h) / h of the fine grid per integer wavenumber index 0..M (the central
    /// difference's multiplier, with i), Nyquist included (its sine is 0).
    diff: Vec<f64>,
    rho: Vec<f64>,
    v: Vec<f64>,
    spec: Vec<Complex64>,
    /// The product's coarse spectrum, one per axis.
    p_hat: [Vec<Complex64>; 2],
}

/// The smallest mesh of the form 2^a 3^b (even, so rows pair) that is at least `n`: sizes the
/// planned FFTs handle fastest.
fn smooth_mesh(n: usize) -> usize {
    let mut best = usize::MAX;
    let mut p3 = 1usize;
    while p3 < 4 * n.max(2) {
        let mut m = 2 * p3;
        while m < n {
            m *= 2;
        }
        best = best.min(m);
        p3 *= 3;
    }
    best
}

impl ProductGrid {
    /// The coarse grid for a fine d = 2 grid whose estimate keeps per-axis |k| <= `band`, with
    /// the product kept in |k| <= `out_band`; `None` when no grid smaller than the fine one
    /// avoids aliasing (or d != 2).
    pub fn new(grid: Grid, band: usize, out_band: usize) -> Option<Self> {
        let m = grid.mesh();
        if grid.dim() != 2 || out_band >= m / 2 || band > out_band {
            return None;
        }
        let mc = smooth_mesh(2 * band + out_band + 1);
        // five transforms on M_c^2 nodes replace three on M^2: only a grid of at most half
        // the nodes is clearly cheaper (M = 200: sigma = 0.4 gives 96, 0.23 of the nodes, and
        // a tick 0.74 times as long; sigma = 0.2 gives 192, and a tick 1.11 times as long)
        if 2 * mc * mc > m * m {
            return None;
        }
        let coarse = Grid::new(2, mc);
        let spectral = Spectral::new(coarse);
        let h = grid.spacing();
        let diff = (0..m)
            .map(|i| {
                let k = if 2 * i <= m {
                    i as f64
                } else {
                    i as f64 - m as f64
                };
                (k * h).sin() / h
            })
            .collect();
        let n = coarse.len();
        Some(Self {
            fine: m,
            band,
            out_band,
            diff,
            rho: vec![0.0; n],
            v: vec![0.0; n],
            spec: spectral.make_spectrum(),
            p_hat: [spectral.make_spectrum(), spectral.make_spectrum()],
            spectral,
        })
    }

    /// The coarse mesh M_c.
    pub fn mesh(&self) -> usize {
        self.spectral.grid().mesh()
    }

    /// The estimate's band this grid was planned for.
    pub fn band(&self) -> usize {
        self.band
    }

    /// Writes `scale * fine[k] * mult[k]` (fine d = 2 layout) into the coarse spectrum for
    /// every k in the band; the coarse inverse reads nothing else.
    fn load_coarse(&mut self, fine: &[Complex64], mult: Option<&[Complex64]>, scale: f64) {
        let (m, mc, band) = (self.fine, self.mesh(), self.band);
        let cols = self.spec.chunks_exact_mut(mc).take(band + 1);
        for (k1, dst) in cols.enumerate() {
            let src = &fine[k1 * m..(k1 + 1) * m];
            let at = |i: usize| match mult {
                Some(f) => src[i] * f[k1 * m + i] * scale,
                None => src[i] * scale,
            };
            for k0 in 0..=band {
                dst[k0] = at(k0);
            }
            for k0 in 1..=band {
                dst[mc - k0] = at(m - k0);
            }
        }
    }

    /// Adds the fine-grid spectrum of the central-difference divergence div(rho V) to `q_hat`
    /// (fine d = 2 layout) for every mode in the product's band, from rho's spectrum `rho_hat`
    /// (zero outside the band) and the kernel's spectra `kernel_hat` (V_a = f_a * rho).
    pub fn add_divergence(
        &mut self,
        rho_hat: &[Complex64],
        kernel_hat: &[Vec<Complex64>],
        q_hat: &mut [Complex64],
    ) {
        let (m, mc, band, out) = (self.fine, self.mesh(), self.band, self.out_band);
        // fine and coarse unnormalised transforms of the same samples differ by (M_c / M)^2
        let down = (mc * mc) as f64 / (m * m) as f64;
        self.load_coarse(rho_hat, None, down);
        self.spectral
            .inverse_band(&mut self.spec, &mut self.rho, band);
        for (a, kernel) in kernel_hat.iter().enumerate().take(2) {
            self.load_coarse(rho_hat, Some(kernel), down);
            self.spectral
                .inverse_band(&mut self.spec, &mut self.v, band);
            self.v.iter_mut().zip(&self.rho).for_each(|(v, r)| *v *= r);
            self.spectral.forward_band(&self.v, &mut self.p_hat[a], out);
        }
        let up = 1.0 / down;
        let (p0, p1) = (&self.p_hat[0], &self.p_hat[1]);
        for k1 in 0..=out {
            let s1 = self.diff[k1];
            let dst = &mut q_hat[k1 * m..(k1 + 1) * m];
            let (c0, c1) = (&p0[k1 * mc..(k1 + 1) * mc], &p1[k1 * mc..(k1 + 1) * mc]);
            let mut add = |fi: usize, ci: usize| {
                // i (s_0 P_0 + s_1 P_1)
                let t = (c0[ci] * self.diff[fi] + c1[ci] * s1) * up;
                dst[fi] += Complex64::new(-t.im, t.re);
            };
            for k0 in 0..=out {
                add(k0, k0);
            }
            for k0 in 1..=out {
                add(m - k0, mc - k0);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_meshes_are_the_next_even_2_3_number() {
        assert_eq!(smooth_mesh(81), 96);
        assert_eq!(smooth_mesh(96), 96);
        assert_eq!(smooth_mesh(163), 192);
        assert_eq!(smooth_mesh(7), 8);
        assert_eq!(smooth_mesh(100), 108);
    }

    #[test]
    fn no_coarse_grid_when_it_would_not_be_smaller() {
        assert!(ProductGrid::new(Grid::new(2, 200), 23, 34).is_some_and(|p| p.mesh() == 96));
        assert!(ProductGrid::new(Grid::new(2, 200), 35, 51).is_some_and(|p| p.mesh() == 128));
        assert!(ProductGrid::new(Grid::new(2, 200), 47, 68).is_none());
        assert!(ProductGrid::new(Grid::new(2, 64), 20, 29).is_none());
        assert!(ProductGrid::new(Grid::new(3, 64), 5, 8).is_none());
    }
}
