//! The fast direct interaction sum: structure-of-arrays positions, blocks of agents in lanes the
//! compiler vectorises, a branch-free exp, periodic images skipped when their contribution is
//! provably below a tolerance, and at d = 2 the far images summed by one fitted polynomial
//! (`image_fit`): 9 of the 25 images are evaluated per pair.
//!
//! Each pair's separation is wrapped into [-pi, pi]^d and reflected to |x_a| (f is odd in each
//! coordinate, f_a(s x) = s_a f_a(x) for signs s_a, so the sign is put back afterwards). Every
//! image n then has a lower bound on its distance that holds for every pair: per axis
//! (2 |n_a| - 1) pi for n_a != 0. Since |g| is bounded by the decreasing sum of
//! |c_j| exp(-r / l_j), an image whose bound at that distance is at most `tolerance` times the
//! bound at r = 0 is dropped for all pairs. The difference from the full image sum is then at
//! most (N - 1) times [`PairwiseSum::skipped_bound`] per agent (tested).
//!
//! The bound depends on |n_a| only, so an image is kept together with its mirror images
//! (n_a -> -n_a). That keeps the summed kernel continuous where a separation coordinate
//! crosses zero. A tighter bound for the reflected separation (2 pi n_a for n_a > 0) would drop
//! the far one of a mirror pair and keep the near one; the two swap roles when x_a changes
//! sign, so the force would jump there (by about 1e-6 for the unit kernel). Agents on a lattice
//! sit at such zero crossings, and in the monomodal regulation scenario that jump kept the
//! settled swarm oscillating (final E 2.8 % instead of 2.7 %).

use rayon::prelude::*;

use super::fastmath::exp;
use super::grid::PERIOD;
use super::image_fit::FarFit;
use super::kernel::{Kernel, KernelKind};

/// Agents processed together. Sixteen (two or four vectors per value) keep enough independent
/// work in flight to hide the latency of the exp polynomial's chain; eight were 15 % slower.
const LANES: usize = 16;

/// Agents at or above this count split the sum across threads (full rows, no symmetry).
pub const PARALLEL_MIN: usize = 512;

/// Default image tolerance: an image is skipped when |g| beyond its distance bound is at most
/// 1e-6 of |g| at r = 0 (for the unit repulsive kernel: images farther than 13.8 L; with the
/// default 2 images that keeps all 25 at d = 2 and 117 of 125 at d = 3).
pub const DEFAULT_TOLERANCE: f64 = 1e-6;

/// Rounds to the nearest integer (ties to even) with arithmetic only, so loops vectorise.
#[inline(always)]
fn round_fast(x: f64) -> f64 {
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    (x + MAGIC) - MAGIC
}

/// Lower bound on |y + 2 pi n| for y in [-pi, pi]: the same for n and -n.
fn axis_bound(n: i64) -> f64 {
    if n == 0 {
        0.0
    } else {
        (2 * n.abs() - 1) as f64 * std::f64::consts::PI
    }
}

/// Planned direct interaction sum for one kernel; owns its scratch, allocation-free per call.
#[derive(Debug, Clone)]
pub struct PairwiseSum {
    dim: usize,
    morse: bool,
    /// g(r) = c0 exp(-a0 r) + c1 exp(-a1 r): (c0, a0, c1, a1).
    terms: [f64; 4],
    /// Image offsets evaluated directly, applied to reflected separations.
    images: Vec<[f64; 3]>,
    /// At d = 2, the kept images with max |n_a| >= 2 as one fitted polynomial.
    far: Option<FarFit>,
    skipped_bound: f64,
    pos: [Vec<f64>; 3],
    out: [Vec<f64>; 3],
}

impl PairwiseSum {
    /// Plans the sum for `agents` agents with image tolerance `tolerance` (0 keeps every image).
    pub fn new(kernel: &Kernel, dim: usize, agents: usize, tolerance: f64) -> Self {
        let p = kernel.params();
        let (morse, terms) = match p.kind {
            KernelKind::Repulsive => (false, [p.strength, 1.0 / p.length, 0.0, 1.0]),
            KernelKind::Morse => (
                true,
                [
                    p.strength * p.repulsion / p.repulsion_length,
                    1.0 / p.repulsion_length,
                    -p.strength * p.attraction / p.attraction_length,
                    1.0 / p.attraction_length,
                ],
            ),
        };
        let bound = |r: f64| {
            terms[0].abs() * (-terms[1] * r).exp() + terms[2].abs() * (-terms[3] * r).exp()
        };
        let cut = tolerance * bound(0.0);
        let n = p.images as i64;
        let range = |on: bool| if on { -n..=n } else { 0..=0 };
        let (mut images, mut skipped_bound) = (Vec::new(), 0.0);
        for a in range(true) {
            for b in range(dim > 1) {
                for c in range(dim > 2) {
                    let r = [a, b, c]
                        .iter()
                        .map(|m| axis_bound(*m).powi(2))
                        .sum::<f64>()
                        .sqrt();
                    let g = bound(r);
                    if r > 0.0 && g <= cut {
                        skipped_bound += g;
                    } else {
                        images.push([a as f64 * PERIOD, b as f64 * PERIOD, c as f64 * PERIOD]);
                    }
                }
            }
        }
        let mut far = None;
        if dim == 2 {
            let ring = |o: &[f64; 3]| o.iter().any(|x| x.abs() > 1.5 * PERIOD);
            let (far_images, near): (Vec<_>, Vec<_>) = images.iter().partition(|o| ring(o));
            if !far_images.is_empty() {
                far = FarFit::new(terms, &far_images, bound(0.0));
                if far.is_some() {
                    images = near;
                }
            }
        }
        let padded = (agents.div_ceil(LANES) + 1) * LANES;
        Self {
            dim,
            morse,
            terms,
            images,
            far,
            skipped_bound,
            pos: std::array::from_fn(|_| vec![0.0; padded]),
            out: std::array::from_fn(|_| vec![0.0; padded]),
        }
    }

    /// Number of image offsets summed per pair (evaluated directly or through the fit).
    pub fn images_kept(&self) -> usize {
        self.images.len() + self.far.as_ref().map_or(0, |f| f.images())
    }

    /// Number of image offsets evaluated directly per pair.
    pub fn images_evaluated(&self) -> usize {
        self.images.len()
    }

    /// Bound on the far-image fit's error per pair (|f| difference; 0 without a fit).
    pub fn fit_bound(&self) -> f64 {
        self.far
            .as_ref()
            .map_or(0.0, |f| std::f64::consts::SQRT_2 * 2.0 * f.error())
    }

    /// Sum over the skipped images of their bound on |f|: the per-pair error bound.
    pub fn skipped_bound(&self) -> f64 {
        self.skipped_bound
    }

    /// out_i = sum_k f({x_i, x_k}) (both flat with stride d). Below [`PARALLEL_MIN`] agents
    /// (or on one thread) each pair is evaluated once; above, full rows run in parallel.
    pub fn compute(&mut self, positions: &[f64], out: &mut [f64]) {
        match (self.dim, self.morse) {
            (1, false) => self.run::<1, false>(positions, out),
            (2, false) => self.run::<2, false>(positions, out),
            (3, false) => self.run::<3, false>(positions, out),
            (1, true) => self.run::<1, true>(positions, out),
            (2, true) => self.run::<2, true>(positions, out),
            _ => self.run::<3, true>(positions, out),
        }
    }

    fn run<const D: usize, const MORSE: bool>(&mut self, positions: &[f64], out: &mut [f64]) {
        let n = positions.len() / D;
        if self.pos[0].len() < (n.div_ceil(LANES) + 1) * LANES {
            // a swarm larger than planned (not on the tick path): grow once
            let padded = (n.div_ceil(LANES) + 1) * LANES;
            self.pos
                .iter_mut()
                .chain(self.out.iter_mut())
                .for_each(|v| v.resize(padded, 0.0));
        }
        for a in 0..D {
            for (dst, p) in self.pos[a].iter_mut().zip(positions.chunks_exact(D)) {
                *dst = p[a];
            }
        }
        if n >= PARALLEL_MIN && super::threads::available() > 1 {
            let this = &*self;
            // blocks of rows per task: few, coarse jobs keep rayon's queues from growing
            const ROWS: usize = 32;
            let rows = out
                .par_chunks_mut(D * ROWS)
                .enumerate()
                .flat_map_iter(|(b, o)| {
                    o.chunks_mut(D)
                        .enumerate()
                        .map(move |(r, oi)| (b * ROWS + r, oi))
                });
            rows.for_each(|(i, oi)| {
                let xi = std::array::from_fn(|a| if a < D { this.pos[a][i] } else { 0.0 });
                let mut acc = [[0.0; LANES]; 3];
                for k0 in (0..n).step_by(LANES) {
                    let f = this.block::<D, MORSE>(&xi, k0, n, i);
                    for a in 0..D {
                        for l in 0..LANES {
                            acc[a][l] += f[a][l];
                        }
                    }
                }
                for a in 0..D {
                    oi[a] = acc[a].iter().sum();
                }
            });
            return;
        }
        for o in self.out.iter_mut().take(D) {
            o.iter_mut().for_each(|v| *v = 0.0);
        }
        for i in 0..n {
            let xi = std::array::from_fn(|a| if a < D { self.pos[a][i] } else { 0.0 });
            let mut acc = [[0.0; LANES]; 3];
            // each pair once: the periodised kernel is odd
            for k0 in (i + 1..n).step_by(LANES) {
                let f = self.block::<D, MORSE>(&xi, k0, n, usize::MAX);
                for a in 0..D {
                    let dst = &mut self.out[a][k0..k0 + LANES];
                    for l in 0..LANES {
                        acc[a][l] += f[a][l];
                        dst[l] -= f[a][l];
                    }
                }
            }
            for a in 0..D {
                self.out[a][i] += acc[a].iter().sum::<f64>();
            }
        }
        for (i, o) in out.chunks_exact_mut(D).enumerate() {
            for a in 0..D {
                o[a] = self.out[a][i];
            }
        }
    }

    /// f(x_i - x_k) for the LANES agents k0.. (zero for k >= n and k == skip).
    #[inline(always)]
    fn block<const D: usize, const MORSE: bool>(
        &self,
        xi: &[f64; 3],
        k0: usize,
        n: usize,
        skip: usize,
    ) -> [[f64; LANES]; 3] {
        let mut y = [[0.0; LANES]; 3];
        let mut s = [[0.0; LANES]; 3];
        for a in 0..D {
            let src = &self.pos[a][k0..k0 + LANES];
            for l in 0..LANES {
                let d = xi[a] - src[l];
                let d = d - PERIOD * round_fast(d * (1.0 / PERIOD));
                let valid = k0 + l < n && k0 + l != skip;
                s[a][l] = if !valid {
                    0.0
                } else if d < 0.0 {
                    -1.0
                } else {
                    1.0
                };
                y[a][l] = d.abs();
            }
        }
        let [c0, a0, c1, a1] = self.terms;
        let mut f = [[0.0; LANES]; 3];
        for o in &self.images {
            for l in 0..LANES {
                let mut z = [0.0; 3];
                let mut r2 = 0.0;
                for a in 0..D {
                    z[a] = y[a][l] + o[a];
                    r2 += z[a] * z[a];
                }
                let r = r2.sqrt();
                let inv = if r2 > 0.0 { 1.0 / r } else { 0.0 };
                let mut g = c0 * exp(-a0 * r);
                if MORSE {
                    g += c1 * exp(-a1 * r);
                }
                let gi = g * inv;
                for a in 0..D {
                    f[a][l] += gi * z[a];
                }
            }
        }
        if D == 2 {
            if let Some(fit) = &self.far {
                for l in 0..LANES {
                    let (fx, fy) = fit.eval(y[0][l], y[1][l]);
                    f[0][l] += fx;
                    f[1][l] += fy;
                }
            }
        }
        for a in 0..D {
            for l in 0..LANES {
                f[a][l] *= s[a][l];
            }
        }
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::continuum::grid::wrap;
    use crate::continuum::kernel::KernelParams;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn clustered(n: usize, d: usize, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let g = Normal::new(0.0, 1.0).unwrap();
        (0..n * d).map(|_| wrap(g.sample(&mut rng))).collect()
    }

    fn check(params: KernelParams, dim: usize, n: usize, tolerance: f64, threads: usize) {
        let kernel = Kernel::new(params, dim);
        let pos = clustered(n, dim, 5 + dim as u64);
        let mut exact = vec![0.0; n * dim];
        kernel.pairwise(&pos, &mut exact);
        let mut fast = PairwiseSum::new(&kernel, dim, n, tolerance);
        let mut got = vec![0.0; n * dim];
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| fast.compute(&pos, &mut got));
        let bound = (n - 1) as f64 * (fast.skipped_bound() + fast.fit_bound()) + 1e-11;
        let scale = exact.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (i, (e, g)) in exact.chunks(dim).zip(got.chunks(dim)).enumerate() {
            let err = e
                .iter()
                .zip(g)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                err <= bound + 1e-12 * scale,
                "dim {dim} tol {tolerance} agent {i}: |fast - exact| = {err:e} > bound {bound:e}"
            );
        }
    }

    #[test]
    fn fast_sum_is_within_its_bound_of_the_full_image_sum() {
        let morse = KernelParams {
            kind: KernelKind::Morse,
            ..KernelParams::default()
        };
        for dim in 1..=3 {
            check(KernelParams::default(), dim, 37, DEFAULT_TOLERANCE, 1);
            check(KernelParams::default(), dim, 37, 0.0, 1);
            check(morse, dim, 29, DEFAULT_TOLERANCE, 1);
            check(KernelParams::default(), dim, 21, 1e-3, 1);
        }
        check(
            KernelParams::default(),
            2,
            PARALLEL_MIN + 5,
            DEFAULT_TOLERANCE,
            2,
        );
    }

    #[test]
    fn the_default_tolerance_drops_only_far_images() {
        let kernel = Kernel::new(KernelParams::default(), 2);
        // 2 images: the farthest bound at d = 2 is sqrt(9 + 9) pi = 13.3 < 13.8, none dropped
        let p = PairwiseSum::new(&kernel, 2, 10, DEFAULT_TOLERANCE);
        assert_eq!(p.images_kept(), 25);
        assert_eq!(p.skipped_bound(), 0.0);
        // the 16 with max |n_a| = 2 are summed by the fit, to round-off
        assert_eq!(p.images_evaluated(), 9);
        assert!(p.fit_bound() < 1e-15, "{:e}", p.fit_bound());
        // d = 3: the 8 images with |n_a| = 2 on every axis (sqrt(27) pi = 16.3) are dropped
        let k3 = Kernel::new(KernelParams::default(), 3);
        let p3 = PairwiseSum::new(&k3, 3, 10, DEFAULT_TOLERANCE);
        assert_eq!(p3.images_kept(), 117);
        assert!(p3.skipped_bound() < 8.0 * 1e-7, "{}", p3.skipped_bound());
        // 3 images at d = 2: every image with |n_a| = 3 (bound 5 pi = 15.7) is dropped
        let wide = KernelParams {
            images: 3,
            ..KernelParams::default()
        };
        let p = PairwiseSum::new(&Kernel::new(wide, 2), 2, 10, DEFAULT_TOLERANCE);
        assert_eq!(p.images_kept(), 25);
        assert_eq!(PairwiseSum::new(&kernel, 2, 10, 0.0).images_kept(), 25);
    }

    #[test]
    fn the_summed_force_is_continuous_where_a_separation_crosses_zero() {
        // two agents whose separation along axis 0 is +-delta: the axis-0 force is odd in it,
        // so it must vanish with delta (a kept image without its mirror would leave a jump)
        let wide = KernelParams {
            images: 3,
            ..KernelParams::default()
        };
        for (params, dim) in [(KernelParams::default(), 2), (wide, 2), (wide, 3)] {
            let kernel = Kernel::new(params, dim);
            let mut sum = PairwiseSum::new(&kernel, dim, 2, 1e-3);
            assert!(sum.skipped_bound() > 0.0, "the case must skip images");
            for delta in [1e-9, -1e-9] {
                let mut pos = vec![0.0; 2 * dim];
                pos[dim] = delta;
                pos[dim + 1] = 1.0;
                let mut out = vec![0.0; 2 * dim];
                sum.compute(&pos, &mut out);
                assert!(
                    out[0].abs() < 1e-8,
                    "dim {dim}: axis-0 force {:e} at separation {delta:e}",
                    out[0]
                );
                assert!(out[1].abs() > 0.1);
            }
        }
    }
}
