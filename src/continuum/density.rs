//! Density estimation: periodic Gaussian kernel density estimates of agent positions
//! (TSC deposit, deconvolution and Gaussian smoothing in Fourier space), and grid sampling.

use rayon::prelude::*;
use rustfft::num_complex::Complex64;

use super::fft::Spectral;
use super::grid::{Grid, PERIOD};

/// Swarms at or above this size deposit on several threads (one partial grid per extra
/// thread, summed in a fixed order, so the result does not depend on scheduling).
pub const PARALLEL_DEPOSIT_MIN: usize = 32_768;

/// Wraps a node index in [-m, 2m) into [0, m) without a division.
#[inline(always)]
pub(crate) fn wrap_index(v: i64, m: i64) -> usize {
    let v = if v < 0 { v + m } else { v };
    (if v >= m { v - m } else { v }) as usize
}

/// 1.5 * 2^52: adding it to |x| < 2^51 rounds x to the nearest integer (ties to even), which
/// then sits in the low mantissa bits.
const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

/// The integer nearest to `x` (|x| < 2^51), as a float and as an integer, with arithmetic and
/// bit operations only (no saturating float-to-int conversion in the per-agent loops).
#[inline(always)]
pub(crate) fn round_int(x: f64) -> (f64, i64) {
    // NaN maps to node 0 as a saturating conversion would (a broken state is then refused by
    // the caller's checks instead of indexing out of the grid)
    let x = if x.is_nan() {
        0.0
    } else {
        x.clamp(-1e15, 1e15)
    };
    let t = x + ROUND_MAGIC;
    (
        t - ROUND_MAGIC,
        (t.to_bits() as i64) - (ROUND_MAGIC.to_bits() as i64),
    )
}

/// `x` (an integer-valued float, |x| < 2^51) as an integer.
#[inline(always)]
pub(crate) fn int_of(x: f64) -> i64 {
    round_int(x).1
}

/// Quadratic B-spline (TSC) weights of a coordinate in node units: (first node, weights).
/// The nearest node breaks ties to even; at a tie either choice gives the same weights on
/// the same nodes (one of them zero).
#[inline(always)]
pub(crate) fn tsc(u: f64, m: usize) -> ([usize; 3], [f64; 3]) {
    let (n, c) = round_int(u);
    let d = u - n;
    let w = [
        0.5 * (0.5 - d) * (0.5 - d),
        0.75 - d * d,
        0.5 * (0.5 + d) * (0.5 + d),
    ];
    let mi = m as i64;
    let idx = [
        wrap_index(c - 1, mi),
        wrap_index(c, mi),
        wrap_index(c + 1, mi),
    ];
    (idx, w)
}

/// Position in node units along one axis (node j sits at -pi + j h).
#[inline(always)]
pub(crate) fn node_units(x: f64, m: usize) -> f64 {
    // a multiplication by the nodes per unit length, not a division in every agent loop
    (x + std::f64::consts::PI) * (m as f64 * (1.0 / PERIOD))
}

/// Per-axis TSC node indices and weights of a point (unused axes weigh 1).
#[inline(always)]
fn tsc_stencil(grid: &Grid, p: &[f64]) -> ([[usize; 3]; 3], [[f64; 3]; 3]) {
    let m = grid.mesh();
    let mut ix = [[0usize; 3]; 3];
    let mut wx = [[1.0f64; 3]; 3];
    for a in 0..grid.dim() {
        let (i, w) = tsc(node_units(p[a], m), m);
        ix[a] = i;
        wx[a] = w;
    }
    (ix, wx)
}

/// Adds each agent's unit mass to the grid with TSC weights (`out` is cleared first).
pub fn deposit(grid: &Grid, positions: &[f64], out: &mut [f64]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    deposit_add(grid, positions, out);
}

/// TSC deposit on several threads: the agents are split into `1 + partials` fixed chunks, the
/// first deposited into `out`, the others into their own partial grids, then summed.
#[derive(Debug)]
pub struct Depositor {
    partials: Vec<Vec<f64>>,
}

impl Depositor {
    /// One partial grid per rayon thread beyond the first (none on one thread).
    pub fn new(grid: &Grid) -> Self {
        let extra = super::threads::available().saturating_sub(1);
        Self {
            partials: (0..extra).map(|_| vec![0.0; grid.len()]).collect(),
        }
    }

    /// Deposits `positions` into `out` (cleared first).
    pub fn run(&mut self, grid: &Grid, positions: &[f64], out: &mut [f64]) {
        let d = grid.dim();
        let n = positions.len() / d;
        if n < PARALLEL_DEPOSIT_MIN || self.partials.is_empty() {
            deposit(grid, positions, out);
            return;
        }
        let chunks = self.partials.len() + 1;
        let per = n.div_ceil(chunks) * d;
        let chunk = |j: usize| positions.chunks(per).nth(j).unwrap_or(&[]);
        rayon::join(
            || deposit(grid, chunk(0), out),
            || {
                self.partials
                    .par_iter_mut()
                    .enumerate()
                    .for_each(|(j, g)| deposit(grid, chunk(j + 1), g))
            },
        );
        const BLOCK: usize = 4096;
        let partials = &self.partials;
        out.par_chunks_mut(BLOCK).enumerate().for_each(|(b, o)| {
            for g in partials {
                for (x, y) in o.iter_mut().zip(&g[b * BLOCK..]) {
                    *x += y;
                }
            }
        });
    }
}

/// Adds the agents' TSC weights to `out`. Consecutive agents with the same centre node (a
/// swarm kept in cell order has many) add up in registers and reach the grid once, instead of
/// each read-modify-writing the same nodes right after the previous agent.
fn deposit_add(grid: &Grid, positions: &[f64], out: &mut [f64]) {
    match grid.dim() {
        1 => deposit_run::<1, 3>(grid, positions, out),
        2 => deposit_run::<2, 9>(grid, positions, out),
        _ => deposit_run::<3, 27>(grid, positions, out),
    }
}

/// [`deposit_add`] for dimension `D` with `S` = 3^D stencil nodes.
fn deposit_run<const D: usize, const S: usize>(grid: &Grid, positions: &[f64], out: &mut [f64]) {
    let m = grid.mesh();
    let mut acc = [0.0f64; S];
    let mut nodes = [usize::MAX; S];
    let flush = |acc: &mut [f64; S], nodes: &[usize; S], out: &mut [f64]| {
        if nodes[0] != usize::MAX {
            for (n, a) in nodes.iter().zip(acc.iter()) {
                out[*n] += a;
            }
        }
        *acc = [0.0; S];
    };
    for p in positions.chunks_exact(D) {
        let (ix, wx) = tsc_stencil(grid, p);
        // stencil node k = (a, b, c) in row-major order over the D axes
        let first = match D {
            1 => ix[0][0],
            2 => ix[0][0] * m + ix[1][0],
            _ => (ix[0][0] * m + ix[1][0]) * m + ix[2][0],
        };
        if first != nodes[0] {
            flush(&mut acc, &nodes, out);
            for (k, n) in nodes.iter_mut().enumerate() {
                *n = match D {
                    1 => ix[0][k],
                    2 => ix[0][k / 3] * m + ix[1][k % 3],
                    _ => (ix[0][k / 9] * m + ix[1][(k / 3) % 3]) * m + ix[2][k % 3],
                };
            }
        }
        for (k, a) in acc.iter_mut().enumerate() {
            *a += match D {
                1 => wx[0][k],
                2 => wx[0][k / 3] * wx[1][k % 3],
                _ => wx[0][k / 9] * wx[1][(k / 3) % 3] * wx[2][k % 3],
            };
        }
    }
    flush(&mut acc, &nodes, out);
}

/// TSC-gathers the grid fields `fields` (one per output component, at most 3) at every point
/// of `positions` (flat, stride d) into `out` (stride `fields.len()`), with the same weights as
/// [`deposit`]; the field count is fixed at compile time so the inner loops unroll.
pub fn gather_tsc_all(grid: &Grid, fields: &[Vec<f64>], positions: &[f64], out: &mut [f64]) {
    fn run<const K: usize>(grid: &Grid, f: &[Vec<f64>], pos: &[f64], out: &mut [f64]) {
        let d = grid.dim();
        let f: [&[f64]; K] = std::array::from_fn(|c| &f[c][..]);
        for (p, o) in pos.chunks_exact(d).zip(out.chunks_exact_mut(K)) {
            gather_tsc_n::<K>(grid, &f, p, o);
        }
    }
    match fields.len() {
        1 => run::<1>(grid, fields, positions, out),
        2 => run::<2>(grid, fields, positions, out),
        _ => run::<3>(grid, fields, positions, out),
    }
}

#[inline(always)]
fn gather_tsc_n<const K: usize>(grid: &Grid, f: &[&[f64]; K], p: &[f64], out: &mut [f64]) {
    let m = grid.mesh();
    let (ix, wx) = tsc_stencil(grid, p);
    let mut acc = [0.0f64; K];
    match grid.dim() {
        1 => {
            for a in 0..3 {
                for c in 0..K {
                    acc[c] += f[c][ix[0][a]] * wx[0][a];
                }
            }
        }
        2 => {
            // separable: each row's three nodes first, then the rows
            for a in 0..3 {
                let row = ix[0][a] * m;
                let mut r = [0.0f64; K];
                for b in 0..3 {
                    let n = row + ix[1][b];
                    for c in 0..K {
                        r[c] += f[c][n] * wx[1][b];
                    }
                }
                for c in 0..K {
                    acc[c] += r[c] * wx[0][a];
                }
            }
        }
        _ => {
            for a in 0..3 {
                for b in 0..3 {
                    let row = (ix[0][a] * m + ix[1][b]) * m;
                    let wab = wx[0][a] * wx[1][b];
                    for e in 0..3 {
                        let wt = wab * wx[2][e];
                        let n = row + ix[2][e];
                        for c in 0..K {
                            acc[c] += f[c][n] * wt;
                        }
                    }
                }
            }
        }
    }
    // a fixed-length copy: no memmove call per agent
    out[..K].copy_from_slice(&acc);
}

/// Multilinear interpolation of a periodic grid field at a point.
#[inline]
pub fn interpolate(grid: &Grid, field: &[f64], p: &[f64]) -> f64 {
    interpolate_with(grid, p, |i| field[i])
}

/// Multilinear interpolation at `p` of the grid field whose value at flat node `i` is
/// `node(i)`; only the 2^d corner nodes around `p` are evaluated.
pub fn interpolate_with(grid: &Grid, p: &[f64], node: impl Fn(usize) -> f64) -> f64 {
    let d = grid.dim();
    let m = grid.mesh();
    let mut i0 = [0usize; 3];
    let mut i1 = [0usize; 3];
    let mut t = [0.0; 3];
    for a in 0..d {
        let u = node_units(p[a], m);
        let f = u.floor();
        t[a] = u - f;
        let base = wrap_index(f as i64, m as i64);
        i0[a] = base;
        i1[a] = if base + 1 == m { 0 } else { base + 1 };
    }
    match d {
        1 => node(i0[0]) * (1.0 - t[0]) + node(i1[0]) * t[0],
        2 => {
            let r0 = i0[0] * m;
            let r1 = i1[0] * m;
            let a = node(r0 + i0[1]) * (1.0 - t[1]) + node(r0 + i1[1]) * t[1];
            let b = node(r1 + i0[1]) * (1.0 - t[1]) + node(r1 + i1[1]) * t[1];
            a * (1.0 - t[0]) + b * t[0]
        }
        _ => {
            let mut acc = 0.0;
            for (c0, w0) in [(i0[0], 1.0 - t[0]), (i1[0], t[0])] {
                for (c1, w1) in [(i0[1], 1.0 - t[1]), (i1[1], t[1])] {
                    for (c2, w2) in [(i0[2], 1.0 - t[2]), (i1[2], t[2])] {
                        acc += node((c0 * m + c1) * m + c2) * w0 * w1 * w2;
                    }
                }
            }
            acc
        }
    }
}

/// sinc(u) = sin(u) / u.
#[inline]
fn sinc(u: f64) -> f64 {
    if u.abs() < 1e-12 {
        1.0
    } else {
        u.sin() / u
    }
}

/// TSC assignment transfer function per spectral index, prod_a sinc(k_a h / 2)^3.
pub(crate) fn tsc_transfer(spectral: &Spectral) -> Vec<f64> {
    let grid = spectral.grid();
    let h = grid.spacing();
    let d = grid.dim();
    (0..spectral.spectral_len())
        .map(|flat| {
            let idx = spectral.unflatten(flat);
            (0..d)
                .map(|a| sinc(spectral.wavenumber(a, idx[a]) * h / 2.0).powi(3))
                .product()
        })
        .collect()
}

/// Periodic Gaussian KDE on the grid: rho(x) = sum_i G_sigma(x - x_i), integrating to N.
#[derive(Debug)]
pub struct DensityEstimator {
    grid: Grid,
    multiplier: Vec<f64>,
    /// Largest per-axis |k| with a non-zero multiplier: rho_hat vanishes outside it.
    band: usize,
    /// Whether [`Self::counts_hat`] must hold every mode (particle-mesh interaction reads it);
    /// otherwise only the band is transformed.
    full_counts: bool,
    counts: Vec<f64>,
    /// Spectrum of the raw TSC counts of the last estimate (shared with particle-mesh).
    counts_hat: Vec<Complex64>,
    depositor: Depositor,
    work: Vec<Complex64>,
    /// The grid rows (index along axis 0, d = 2) the last deposit touched.
    rows: Vec<bool>,
}

impl DensityEstimator {
    /// Plans the estimator for bandwidth `sigma`.
    pub fn new(spectral: &Spectral, sigma: f64) -> Self {
        let grid = spectral.grid();
        let d = grid.dim();
        let s = tsc_transfer(spectral);
        let scale = 1.0 / grid.cell_volume();
        let multiplier: Vec<f64> = (0..spectral.spectral_len())
            .map(|flat| {
                let idx = spectral.unflatten(flat);
                let k2: f64 = (0..d).map(|a| spectral.wavenumber(a, idx[a]).powi(2)).sum();
                // Modes damped below 1e-20 are dropped outright: keeping them would fill
                // every downstream spectrum with subnormal numbers, which are slow.
                let g = (-0.5 * sigma * sigma * k2).exp();
                if g < 1e-20 {
                    0.0
                } else {
                    g / s[flat] * scale
                }
            })
            .collect();
        // the largest per-axis |k| the multiplier keeps: every spectrum built from the
        // estimate is zero outside it, so transforms of those spectra can be pruned
        let band = multiplier
            .iter()
            .enumerate()
            .filter(|(_, m)| **m != 0.0)
            .map(|(flat, _)| {
                let idx = spectral.unflatten(flat);
                (0..d)
                    .map(|a| spectral.wavenumber(a, idx[a]).abs() as usize)
                    .max()
                    .unwrap_or(0)
            })
            .max()
            .unwrap_or(0);
        Self {
            grid,
            multiplier,
            band,
            full_counts: false,
            counts: vec![0.0; grid.len()],
            rows: if d == 2 {
                vec![false; grid.mesh()]
            } else {
                Vec::new()
            },
            counts_hat: spectral.make_spectrum(),
            depositor: Depositor::new(&grid),
            work: spectral.make_spectrum(),
        }
    }

    /// Spectrum of the TSC counts of the last [`Self::estimate`]: every mode when
    /// [`Self::set_full_counts`] asked for them, else only those inside [`Self::band`]
    /// (zero outside).
    pub fn counts_hat(&self) -> &[Complex64] {
        &self.counts_hat
    }

    /// Largest per-axis |k| the estimate keeps (modes whose Gaussian factor
    /// exp(-sigma^2 |k|^2 / 2) is below 1e-20 are dropped; the rest form this box).
    pub fn band(&self) -> usize {
        self.band
    }

    /// Keeps every mode of the counts' spectrum (for particle-mesh interaction sharing it).
    pub fn set_full_counts(&mut self, full: bool) {
        self.full_counts = full;
    }

    /// Estimates the density of `positions`, writing its spectrum and its grid values.
    pub fn estimate(
        &mut self,
        spectral: &mut Spectral,
        positions: &[f64],
        rho_hat: &mut [Complex64],
        rho: &mut [f64],
    ) {
        self.depositor.run(&self.grid, positions, &mut self.counts);
        let counts_band = if self.full_counts {
            usize::MAX
        } else {
            self.band
        };
        // a small swarm, or one in part of the domain, leaves rows empty: their transforms
        // are skipped (a few agents per row fill every row)
        let m = self.grid.mesh();
        if !self.rows.is_empty() && positions.len() / 2 <= 4 * m {
            self.rows.fill(false);
            for p in positions.chunks_exact(2) {
                tsc(node_units(p[0], m), m)
                    .0
                    .iter()
                    .for_each(|&i| self.rows[i] = true);
            }
            spectral.forward_band_rows(&self.counts, &mut self.counts_hat, counts_band, &self.rows);
        } else {
            spectral.forward_band(&self.counts, &mut self.counts_hat, counts_band);
        }
        rho_hat
            .iter_mut()
            .zip(&self.counts_hat)
            .zip(&self.multiplier)
            .for_each(|((r, c), m)| *r = c * *m);
        let used = spectral.band_len(self.band);
        self.work[..used].copy_from_slice(&rho_hat[..used]);
        spectral.inverse_band(&mut self.work, rho, self.band);
    }
}

/// The exact periodic Gaussian KDE on the grid nodes, by direct separable sums over images
/// (the reference the FFT estimate is tested against; O(N M^d)).
pub fn exact_kde(grid: &Grid, sigma: f64, positions: &[f64], images: i64) -> Vec<f64> {
    let d = grid.dim();
    let m = grid.mesh();
    let norm = 1.0 / (sigma * (2.0 * std::f64::consts::PI).sqrt());
    let mut out = vec![0.0; grid.len()];
    let mut g = vec![vec![0.0; m]; d];
    for p in positions.chunks_exact(d) {
        for a in 0..d {
            for (j, gj) in g[a].iter_mut().enumerate() {
                let x = grid.node(j) - p[a];
                *gj = (-images..=images)
                    .map(|n| {
                        let y = x + n as f64 * PERIOD;
                        norm * (-0.5 * y * y / (sigma * sigma)).exp()
                    })
                    .sum();
            }
        }
        for (flat, o) in out.iter_mut().enumerate() {
            let idx = grid.unflatten(flat);
            *o += (0..d).map(|a| g[a][idx[a]]).product::<f64>();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_positions(n: usize, d: usize, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n * d)
            .map(|_| rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI))
            .collect()
    }

    fn check_kde(dim: usize, mesh: usize, sigma: f64, n: usize) {
        let grid = Grid::new(dim, mesh);
        let mut sp = Spectral::new(grid);
        let mut est = DensityEstimator::new(&sp, sigma);
        let pos = random_positions(n, dim, 7 + dim as u64);
        let mut rho_hat = sp.make_spectrum();
        let mut rho = vec![0.0; grid.len()];
        est.estimate(&mut sp, &pos, &mut rho_hat, &mut rho);
        let mass = grid.integrate(&rho);
        assert!((mass - n as f64).abs() < 1e-9 * n as f64, "mass {mass}");
        let exact = exact_kde(&grid, sigma, &pos, 3);
        let diff: f64 = rho.iter().zip(&exact).map(|(a, b)| (a - b).powi(2)).sum();
        let base: f64 = exact.iter().map(|b| b * b).sum();
        let rel = (diff / base).sqrt();
        assert!(
            rel < 1e-3,
            "dim {dim} mesh {mesh} sigma {sigma}: relative L2 {rel:e}"
        );
    }

    #[test]
    fn kde_integrates_to_n_and_matches_the_exact_sum() {
        check_kde(1, 64, 0.3, 50);
        check_kde(2, 64, 0.3, 100);
        check_kde(2, 200, 0.3, 100);
        check_kde(3, 32, 0.5, 40);
    }

    #[test]
    fn parallel_and_serial_deposits_agree() {
        for (dim, mesh) in [(1, 64), (2, 48), (3, 16)] {
            let grid = Grid::new(dim, mesh);
            let n = PARALLEL_DEPOSIT_MIN + 1001;
            let pos = random_positions(n, dim, 9);
            let mut serial = vec![0.0; grid.len()];
            deposit(&grid, &pos, &mut serial);
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(3)
                .build()
                .unwrap();
            let mut par = vec![1.0; grid.len()];
            pool.install(|| Depositor::new(&grid).run(&grid, &pos, &mut par));
            let worst = serial
                .iter()
                .zip(&par)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-9, "dim {dim}: worst node difference {worst:e}");
            assert!((par.iter().sum::<f64>() - n as f64).abs() < 1e-6);
        }
    }

    #[test]
    fn deposit_conserves_mass() {
        let grid = Grid::new(3, 8);
        let pos = random_positions(17, 3, 3);
        let mut out = vec![0.0; grid.len()];
        deposit(&grid, &pos, &mut out);
        assert!((out.iter().sum::<f64>() - 17.0).abs() < 1e-12);
    }

    #[test]
    fn interpolation_is_exact_at_nodes_and_linear_between() {
        let grid = Grid::new(2, 16);
        let f: Vec<f64> = (0..grid.len()).map(|i| i as f64).collect();
        let [a, b, _] = grid.unflatten(37);
        let p = [grid.node(a), grid.node(b)];
        assert!((interpolate(&grid, &f, &p) - 37.0).abs() < 1e-9);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        // a field linear along axis 1 inside a row is reproduced
        let g: Vec<f64> = (0..grid.len()).map(|i| (i % 16) as f64).collect();
        let x = grid.node(3);
        let y = grid.node(4) + rng.gen_range(0.0..grid.spacing());
        let expect = 4.0 + (y - grid.node(4)) / grid.spacing();
        assert!((interpolate(&grid, &g, &[x, y]) - expect).abs() < 1e-9);
    }
}
