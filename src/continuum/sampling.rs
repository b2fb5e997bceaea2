//! Sampling the control velocity U = w / max(rho, floor) at agent positions: multilinear
//! interpolation of U's node values, or cubic B-spline interpolation of w and rho separately
//! (their spline coefficients come from the prefilter 1 / B(k) applied in Fourier space, where
//! both fields already are) followed by the division.

use serde::{Deserialize, Serialize};

use super::density::{int_of, node_units, wrap_index};
use super::fft::Spectral;
use super::grid::Grid;

/// How U is sampled at the agents (`control.sampling`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// `linear` where it is within 1 % of exact interpolation for the grid and bandwidth at
    /// hand, else `cubic` ([`Sampling::resolve`]).
    #[default]
    Auto,
    /// Cubic B-splines of w and rho, then w / max(rho, floor): fourth-order accurate; one more
    /// inverse transform per tick and 4^d nodes per agent. Use it in 3-D or on coarse meshes.
    Cubic,
    /// Multilinear interpolation of U at the 2^d surrounding nodes: second-order accurate, and
    /// at d = 2, M = 200 already within about 0.3 % of exact (docs/controller.md).
    Linear,
}

/// The largest [`linear_error_index`] at which `auto` samples linearly, for d = 1, 2, 3.
/// Measured on 99 clustered snapshots (fixed seeds, d = 1, 2, 3, M = 8 to 200, sigma = 0.2 to
/// 1), multilinear sampling is off exact interpolation by at most 0.11 (d = 1), 0.09 (d = 2)
/// and 0.14 (d = 3) times the index, so these keep it within about 0.9 %, 0.9 % and 0.6 %
/// (docs/controller.md, "Sampling accuracy"; `auto_sampling_is_within_one_percent`).
pub const AUTO_LINEAR_MAX_INDEX: [f64; 3] = [0.08, 0.1, 0.04];

/// d (h / sigma)^2: multilinear interpolation misses a field smoothed at the KDE bandwidth
/// sigma by about (k h)^2 / 8 per axis for its modes at k ~ 1 / sigma, so the relative error of
/// U grows with this index (h = 2 pi / M, the grid spacing).
pub fn linear_error_index(grid: &Grid, sigma: f64) -> f64 {
    grid.dim() as f64 * (grid.spacing() / sigma).powi(2)
}

impl Sampling {
    /// The concrete sampling (`linear` or `cubic`) on `grid` with KDE bandwidth `sigma`: `auto`
    /// is `linear` when [`linear_error_index`] is at most [`AUTO_LINEAR_MAX_INDEX`] for the
    /// grid's dimension (d = 2, M = 200, sigma = 0.4: 0.012), else `cubic` (d = 3, M = 32:
    /// 0.72).
    pub fn resolve(self, grid: &Grid, sigma: f64) -> Sampling {
        let max = AUTO_LINEAR_MAX_INDEX[grid.dim().clamp(1, 3) - 1];
        match self {
            Sampling::Auto if linear_error_index(grid, sigma) <= max => Sampling::Linear,
            Sampling::Auto => Sampling::Cubic,
            other => other,
        }
    }
}

/// The cubic B-spline sampled at the integer nodes, in Fourier space: 2/3 + cos(k h) / 3 per
/// axis. Returns its reciprocal per spectral index (the interpolation prefilter).
pub(crate) fn bspline_prefilter(spectral: &Spectral) -> Vec<f64> {
    let grid = spectral.grid();
    let h = grid.spacing();
    (0..spectral.spectral_len())
        .map(|flat| {
            let idx = spectral.unflatten(flat);
            let b: f64 = (0..grid.dim())
                .map(|a| 2.0 / 3.0 + (spectral.wavenumber(a, idx[a]) * h).cos() / 3.0)
                .product();
            1.0 / b
        })
        .collect()
}

/// Node indices and cubic B-spline weights along one axis for a position `u` in node units.
#[inline(always)]
fn cubic_axis(u: f64, m: usize) -> ([usize; 4], [f64; 4]) {
    let f = u.floor();
    let t = u - f;
    let t2 = t * t;
    let t3 = t2 * t;
    let s = 1.0 - t;
    let w = [
        s * s * s / 6.0,
        (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0,
        (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0,
        t3 / 6.0,
    ];
    let first = f as i64 - 1;
    let mi = m as i64;
    let idx = if first >= 0 && first + 3 < mi {
        let b = first as usize;
        [b, b + 1, b + 2, b + 3]
    } else {
        std::array::from_fn(|j| (first + j as i64).rem_euclid(mi) as usize)
    };
    (idx, w)
}

/// Calls `f(row)` for every grid row (index along axis 0) that sampling at `positions` (flat,
/// stride d) reads with `sampling` (resolved: `linear` or `cubic`).
pub(crate) fn for_each_row(
    grid: &Grid,
    sampling: Sampling,
    positions: &[f64],
    mut f: impl FnMut(usize),
) {
    let (m, d) = (grid.mesh(), grid.dim());
    for p in positions.chunks_exact(d) {
        let u = node_units(p[0], m);
        if sampling == Sampling::Cubic {
            cubic_axis(u, m).0.iter().for_each(|&i| f(i));
        } else {
            linear_axis(u, m).0.iter().for_each(|&i| f(i));
        }
    }
}

/// Node indices and linear weights along one axis.
#[inline(always)]
fn linear_axis(u: f64, m: usize) -> ([usize; 2], [f64; 2]) {
    let f = u.floor();
    let t = u - f;
    let base = wrap_index(int_of(f), m as i64);
    let next = if base + 1 == m { 0 } else { base + 1 };
    ([base, next], [1.0 - t, t])
}

/// The flux w at the grid nodes, one value per axis and node: one field per axis, or the sum
/// of two ([`SumOf`]: a held target's flux and the rest, added only at the nodes sampled).
pub trait FluxNodes {
    /// w_a at node `n`.
    fn at(&self, a: usize, n: usize) -> f64;
}

impl FluxNodes for [Vec<f64>] {
    #[inline(always)]
    fn at(&self, a: usize, n: usize) -> f64 {
        self[a][n]
    }
}

/// The node-by-node sum of two flux fields (each one field per axis).
#[derive(Debug, Clone, Copy)]
pub struct SumOf<'a>(pub &'a [Vec<f64>], pub &'a [Vec<f64>]);

impl FluxNodes for SumOf<'_> {
    #[inline(always)]
    fn at(&self, a: usize, n: usize) -> f64 {
        self.0[a][n] + self.1[a][n]
    }
}

/// Cubic B-spline sample of U at `p`: w and rho from their coefficients, then the division.
#[inline]
pub fn sample_cubic<W: FluxNodes + ?Sized>(
    grid: &Grid,
    w: &W,
    rho: &[f64],
    floor: f64,
    p: &[f64],
    out: &mut [f64],
) {
    let m = grid.mesh();
    let mut acc = [0.0f64; 4];
    match grid.dim() {
        1 => {
            let (i, wx) = cubic_axis(node_units(p[0], m), m);
            for a in 0..4 {
                acc[0] += wx[a] * rho[i[a]];
                acc[1] += wx[a] * w.at(0, i[a]);
            }
        }
        2 => {
            let (ix, wx) = cubic_axis(node_units(p[0], m), m);
            let (iy, wy) = cubic_axis(node_units(p[1], m), m);
            for a in 0..4 {
                let row = ix[a] * m;
                let mut r = [0.0; 3];
                for b in 0..4 {
                    let n = row + iy[b];
                    r[0] += wy[b] * rho[n];
                    r[1] += wy[b] * w.at(0, n);
                    r[2] += wy[b] * w.at(1, n);
                }
                for (c, v) in r.iter().enumerate() {
                    acc[c] += wx[a] * v;
                }
            }
        }
        _ => {
            let (ix, wx) = cubic_axis(node_units(p[0], m), m);
            let (iy, wy) = cubic_axis(node_units(p[1], m), m);
            let (iz, wz) = cubic_axis(node_units(p[2], m), m);
            for a in 0..4 {
                for b in 0..4 {
                    let row = (ix[a] * m + iy[b]) * m;
                    let wab = wx[a] * wy[b];
                    let mut r = [0.0; 4];
                    for c in 0..4 {
                        let n = row + iz[c];
                        r[0] += wz[c] * rho[n];
                        r[1] += wz[c] * w.at(0, n);
                        r[2] += wz[c] * w.at(1, n);
                        r[3] += wz[c] * w.at(2, n);
                    }
                    for (k, v) in r.iter().enumerate() {
                        acc[k] += wab * v;
                    }
                }
            }
        }
    }
    let inv = 1.0 / acc[0].max(floor);
    for (o, a) in out.iter_mut().zip(&acc[1..]) {
        *o = a * inv;
    }
}

/// Calls `add(node, weight)` for the 2^d nodes around `p` with their multilinear weights.
#[inline(always)]
fn linear_stencil(grid: &Grid, p: &[f64], mut add: impl FnMut(usize, f64)) {
    let m = grid.mesh();
    match grid.dim() {
        1 => {
            let (i, wx) = linear_axis(node_units(p[0], m), m);
            (0..2).for_each(|a| add(i[a], wx[a]));
        }
        2 => {
            let (ix, wx) = linear_axis(node_units(p[0], m), m);
            let (iy, wy) = linear_axis(node_units(p[1], m), m);
            for a in 0..2 {
                for b in 0..2 {
                    add(ix[a] * m + iy[b], wx[a] * wy[b]);
                }
            }
        }
        _ => {
            let (ix, wx) = linear_axis(node_units(p[0], m), m);
            let (iy, wy) = linear_axis(node_units(p[1], m), m);
            let (iz, wz) = linear_axis(node_units(p[2], m), m);
            for a in 0..2 {
                for b in 0..2 {
                    for c in 0..2 {
                        add((ix[a] * m + iy[b]) * m + iz[c], wx[a] * wy[b] * wz[c]);
                    }
                }
            }
        }
    }
}

/// Multilinear sample at `p` of U's node values w / max(rho, floor).
#[inline]
pub fn sample_linear<W: FluxNodes + ?Sized>(
    grid: &Grid,
    w: &W,
    rho: &[f64],
    floor: f64,
    p: &[f64],
    out: &mut [f64],
) {
    let d = grid.dim();
    let mut acc = [0.0f64; 3];
    linear_stencil(grid, p, |n, wt| {
        let s = wt / rho[n].max(floor);
        for a in 0..d {
            acc[a] += s * w.at(a, n);
        }
    });
    // element by element: a copy of run-time length would call memmove per agent
    for (o, a) in out.iter_mut().zip(&acc) {
        *o = *a;
    }
}

/// Multilinear sample at `p` of the node fields `u` (one per axis): U when its node values
/// were computed once for the whole grid, which large swarms do (one division per node instead
/// of 2^d per agent).
#[inline]
pub fn sample_linear_nodes(grid: &Grid, u: &[Vec<f64>], p: &[f64], out: &mut [f64]) {
    let d = grid.dim();
    let mut acc = [0.0f64; 3];
    linear_stencil(grid, p, |n, wt| {
        for a in 0..d {
            acc[a] += wt * u[a][n];
        }
    });
    for (o, a) in out.iter_mut().zip(&acc) {
        *o = *a;
    }
}

/// [`sample_linear_nodes`] at d = 2 for every point of `positions` (flat, stride 2) into
/// `out`, with the two node fields bound once for the whole loop.
pub fn sample_linear_nodes_2d(grid: &Grid, u: &[Vec<f64>], positions: &[f64], out: &mut [f64]) {
    let m = grid.mesh();
    let (u0, u1) = (&u[0][..], &u[1][..]);
    for (p, o) in positions.chunks_exact(2).zip(out.chunks_exact_mut(2)) {
        let (ix, wx) = linear_axis(node_units(p[0], m), m);
        let (iy, wy) = linear_axis(node_units(p[1], m), m);
        let (r0, r1) = (ix[0] * m, ix[1] * m);
        let n = [r0 + iy[0], r0 + iy[1], r1 + iy[0], r1 + iy[1]];
        let at = |f: &[f64]| {
            wx[0] * (wy[0] * f[n[0]] + wy[1] * f[n[1]])
                + wx[1] * (wy[0] * f[n[2]] + wy[1] * f[n[3]])
        };
        o[0] = at(u0);
        o[1] = at(u1);
    }
}

/// Node values of the cubic spline with coefficients `coef`: (c_{j-1} + 4 c_j + c_{j+1}) / 6
/// along every axis (a diagnostic; it allocates).
pub fn spline_node_values(grid: &Grid, coef: &[f64]) -> Vec<f64> {
    let m = grid.mesh();
    let mut cur = coef.to_vec();
    for a in 0..grid.dim() {
        let stride = grid.stride(a);
        let prev = cur.clone();
        for (flat, c) in cur.iter_mut().enumerate() {
            let j = (flat / stride) % m;
            let base = flat - j * stride;
            let lo = base + ((j + m - 1) % m) * stride;
            let hi = base + ((j + 1) % m) * stride;
            *c = (prev[lo] + 4.0 * prev[flat] + prev[hi]) / 6.0;
        }
    }
    cur
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::continuum::grid::wrap;
    use crate::continuum::{
        ControlParams, Controller, Desired, DesiredSpec, Kernel, KernelParams, Mode,
    };
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    /// Exact trigonometric interpolation of the grid samples `f` at the points `p` (flat,
    /// stride d): the band-limited field whose DFT the samples are, Nyquist terms as cosines.
    fn trig_interpolate(grid: &Grid, f: &[f64], p: &[f64]) -> Vec<f64> {
        let d = grid.dim();
        let m = grid.mesh();
        let mut sp = Spectral::new(*grid);
        let mut hat = sp.make_spectrum();
        sp.forward(f, &mut hat);
        let nyq = |k: f64| m.is_multiple_of(2) && k.abs() * 2.0 == m as f64;
        p.chunks_exact(d)
            .map(|x| {
                // per axis and index: the basis function at x (node 0 sits at -pi)
                let basis: Vec<Vec<(f64, f64)>> = (0..d)
                    .map(|a| {
                        (0..m)
                            .map(|i| {
                                let k = sp.wavenumber(a, i);
                                let th = k * (x[a] + std::f64::consts::PI);
                                if nyq(k) {
                                    (th.cos(), 0.0)
                                } else {
                                    (th.cos(), th.sin())
                                }
                            })
                            .collect()
                    })
                    .collect();
                let mut acc = 0.0;
                for (flat, c) in hat.iter().enumerate() {
                    let idx = sp.unflatten(flat);
                    let (mut re, mut im) = (c.re, c.im);
                    for a in 0..d {
                        let (br, bi) = basis[a][idx[a]];
                        (re, im) = (re * br - im * bi, re * bi + im * br);
                    }
                    let last = sp.wavenumber(d - 1, idx[d - 1]);
                    let weight = if last == 0.0 || nyq(last) { 1.0 } else { 2.0 };
                    acc += weight * re;
                }
                acc / grid.len() as f64
            })
            .collect()
    }

    /// A controller with KDE bandwidth `sigma` on a clustered random snapshot: three Gaussian
    /// clusters of spread 0.35.
    fn snapshot(
        dim: usize,
        mesh: usize,
        sigma: f64,
        n: usize,
        sampling: Sampling,
    ) -> (Controller, Vec<f64>) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2024 + dim as u64);
        let centres: Vec<f64> = (0..3 * dim).map(|_| rng.gen_range(-2.5..2.5)).collect();
        let g = Normal::new(0.0, 0.35).unwrap();
        let pos: Vec<f64> = (0..n)
            .flat_map(|i| {
                let c = (i % 3) * dim;
                (0..dim)
                    .map(|a| wrap(centres[c + a] + g.sample(&mut rng)))
                    .collect::<Vec<_>>()
            })
            .collect();
        let grid = Grid::new(dim, mesh);
        let kernel = Kernel::new(KernelParams::default(), dim);
        let params = ControlParams {
            sampling,
            ..ControlParams::default()
        };
        let mut c = Controller::new(grid, &kernel, sigma, params, n as f64);
        let spec = DesiredSpec {
            modes: vec![Mode {
                mean: vec![0.3; dim],
                kappa: vec![1.5; dim],
                weight: 1.0,
                trajectory: vec![],
            }],
        };
        let mut des = Desired::new(&spec, dim, n as f64).unwrap();
        {
            let (rd, rdt) = c.desired_buffers();
            des.evaluate(&grid, 0.0, rd, rdt);
        }
        c.estimate(&pos);
        c.compute();
        (c, pos)
    }

    /// Relative L2 difference of the sampled velocities from w / rho interpolated exactly.
    fn error_against_trig(dim: usize, mesh: usize, sigma: f64, sampling: Sampling) -> f64 {
        let n = 150;
        let (mut c, pos) = snapshot(dim, mesh, sigma, n, sampling);
        let grid = c.grid();
        let rho = trig_interpolate(&grid, c.rho(), &pos);
        let w: Vec<Vec<f64>> = c
            .flux()
            .iter()
            .map(|f| trig_interpolate(&grid, f, &pos))
            .collect();
        let mut u = vec![0.0; pos.len()];
        c.sample(&pos, &mut u);
        let floor = c.floor();
        let (mut num, mut den) = (0.0, 0.0);
        for i in 0..n {
            for a in 0..dim {
                let exact = w[a][i] / rho[i].max(floor);
                num += (u[i * dim + a] - exact).powi(2);
                den += exact * exact;
            }
        }
        (num / den).sqrt()
    }

    #[test]
    fn cubic_sampling_matches_exact_trigonometric_interpolation() {
        for (dim, mesh, target) in [(1, 64, 0.01), (2, 64, 0.01), (3, 32, 0.01)] {
            let cubic = error_against_trig(dim, mesh, 0.4, Sampling::Cubic);
            let linear = error_against_trig(dim, mesh, 0.4, Sampling::Linear);
            assert!(
                cubic < target,
                "d = {dim}, M = {mesh}: cubic relative L2 {cubic}"
            );
            assert!(
                cubic < linear / 3.0,
                "d = {dim}, M = {mesh}: cubic {cubic}, linear {linear}"
            );
            eprintln!("d = {dim}, M = {mesh}: relative L2 cubic {cubic:.2e}, linear {linear:.2e}");
        }
    }

    #[test]
    fn auto_sampling_is_within_one_percent() {
        // (d, M, sigma, what auto picks); the d = 3, M = 32 case is the d = 3 accuracy test
        // going through the default sampling
        use Sampling::{Cubic, Linear};
        for (dim, mesh, sigma, picked) in [
            (1, 24, 0.4, Cubic),
            (1, 128, 0.4, Linear),
            (2, 64, 0.4, Cubic),
            (2, 96, 0.4, Linear),
            (2, 200, 0.4, Linear),
            (2, 200, 0.2, Linear),
            (3, 32, 0.4, Cubic),
        ] {
            let grid = Grid::new(dim, mesh);
            assert_eq!(Sampling::default(), Sampling::Auto);
            assert_eq!(
                Sampling::default().resolve(&grid, sigma),
                picked,
                "d = {dim}, M = {mesh}"
            );
            let err = error_against_trig(dim, mesh, sigma, Sampling::default());
            assert!(
                err < 0.01,
                "d = {dim}, M = {mesh}, sigma = {sigma}: auto {err}"
            );
        }
        // linear where auto picks cubic in 3-D is off by more than 1 %
        assert!(error_against_trig(3, 32, 0.4, Linear) > 0.05);
    }

    #[test]
    fn spline_node_values_invert_the_prefilter() {
        let grid = Grid::new(2, 12);
        let mut sp = Spectral::new(grid);
        let f: Vec<f64> = (0..grid.len())
            .map(|i| ((i * 37) % 11) as f64 - 5.0)
            .collect();
        let mut hat = sp.make_spectrum();
        sp.forward(&f, &mut hat);
        hat.iter_mut()
            .zip(bspline_prefilter(&sp))
            .for_each(|(c, p)| *c *= p);
        let mut coef = vec![0.0; grid.len()];
        sp.inverse(&mut hat, &mut coef);
        let back = spline_node_values(&grid, &coef);
        for (a, b) in f.iter().zip(&back) {
            assert!((a - b).abs() < 1e-10, "{a} vs {b}");
        }
        // the cubic sample at a node is the node value (w = f, rho = 1 everywhere)
        let one = vec![1.0; grid.len()];
        let w = [coef.clone(), coef];
        let mut out = [0.0; 2];
        let p = [grid.node(3), grid.node(7)];
        sample_cubic(&grid, &w[..], &one, 1e-9, &p, &mut out);
        assert!((out[0] - f[3 * 12 + 7]).abs() < 1e-10, "{out:?}");
    }
}
