//! Interaction kernels f = -grad F (soft-core repulsive, Morse), their periodisation by images,
//! sampling at circular lags, and the direct pairwise interaction sum.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::grid::{wrap, Grid, PERIOD};
use super::swarm::InteractionMethod;

/// Agents above this count split the pairwise sum across threads.
const PAIRWISE_PARALLEL_MIN: usize = 512;

/// Which radial profile the kernel has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum KernelKind {
    /// The paper's soft-core repulsion, g(r) = exp(-r / L).
    #[default]
    Repulsive,
    /// Morse: F(r) = Cr exp(-r/lr) - Ca exp(-r/la), so g(r) = Cr/lr exp(-r/lr) - Ca/la exp(-r/la)
    /// (short-range repulsion, long-range attraction when Cr > Ca and lr < la).
    Morse,
}

/// A periodised interaction kernel on Omega: f(x) = strength g(|x|) x / |x|, f(0) = 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KernelParams {
    pub kind: KernelKind,
    /// L of the repulsive kernel.
    pub length: f64,
    /// Multiplies f for a swarm of `reference_agents` agents (see [`KernelParams::effective`]).
    pub strength: f64,
    /// The swarm size `strength` is given for: a swarm of N agents interacts with strength
    /// `strength * reference_agents / N`, a mean field whose velocity does not grow with N.
    pub reference_agents: usize,
    /// Periodic images per axis on each side: 2 sums offsets -2..=2 in every axis.
    pub images: usize,
    /// Morse Cr.
    pub repulsion: f64,
    /// Morse lr.
    pub repulsion_length: f64,
    /// Morse Ca.
    pub attraction: f64,
    /// Morse la.
    pub attraction_length: f64,
}

impl Default for KernelParams {
    fn default() -> Self {
        Self {
            kind: KernelKind::Repulsive,
            length: 1.0,
            strength: 1.0,
            reference_agents: 100,
            images: 2,
            repulsion: 1.0,
            repulsion_length: 0.5,
            attraction: 0.5,
            attraction_length: 2.0,
        }
    }
}

impl KernelParams {
    /// The kernel as it acts on a swarm of `agents` agents that interact by `interaction`:
    /// the strength normalised as a mean field, `strength * reference_agents / agents`, and 0
    /// when the agents do not interact (`none`), so that the controller, which compensates
    /// the interaction it models, models the one the agents feel.
    ///
    /// With the normalisation the sum over all agents has the velocity of `reference_agents`
    /// agents spread the same way, whatever the swarm size, so one configuration controls
    /// 10^2 to 10^6 agents with the same time step. The result is normalised to this swarm
    /// (its `reference_agents` is `agents`), so applying it again changes nothing, and a swarm
    /// of exactly `reference_agents` keeps `strength` bit for bit.
    pub fn effective(&self, agents: usize, interaction: InteractionMethod) -> KernelParams {
        let agents = agents.max(1);
        let strength = if interaction == InteractionMethod::None {
            0.0
        } else {
            // the ratio first: it is exactly 1 when the sizes agree
            self.strength * (self.reference_agents as f64 / agents as f64)
        };
        KernelParams {
            strength,
            reference_agents: agents,
            ..*self
        }
    }
}

/// A kernel bound to a dimension, with its image offsets precomputed.
#[derive(Debug, Clone)]
pub struct Kernel {
    params: KernelParams,
    dim: usize,
    offsets: Vec<[f64; 3]>,
}

impl Kernel {
    pub fn new(params: KernelParams, dim: usize) -> Self {
        let n = params.images as i64;
        let mut offsets = Vec::new();
        let range = || -n..=n;
        for a in range() {
            for b in if dim > 1 { range() } else { 0..=0 } {
                for c in if dim > 2 { range() } else { 0..=0 } {
                    offsets.push([a as f64 * PERIOD, b as f64 * PERIOD, c as f64 * PERIOD]);
                }
            }
        }
        Self {
            params,
            dim,
            offsets,
        }
    }

    pub fn params(&self) -> &KernelParams {
        &self.params
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    #[inline]
    fn radial(&self, r: f64) -> f64 {
        let p = &self.params;
        let g = match p.kind {
            KernelKind::Repulsive => (-r / p.length).exp(),
            KernelKind::Morse => {
                p.repulsion / p.repulsion_length * (-r / p.repulsion_length).exp()
                    - p.attraction / p.attraction_length * (-r / p.attraction_length).exp()
            }
        };
        self.params.strength * g
    }

    /// The non-periodic kernel f(x).
    #[inline]
    pub fn base(&self, x: [f64; 3]) -> [f64; 3] {
        let r2 = x[0] * x[0] + x[1] * x[1] + x[2] * x[2];
        if r2 == 0.0 {
            return [0.0; 3];
        }
        let r = r2.sqrt();
        let s = self.radial(r) / r;
        [s * x[0], s * x[1], s * x[2]]
    }

    /// The periodised kernel: sum over images of f(x + 2 pi n). `x` should already lie in Omega.
    #[inline]
    pub fn periodic(&self, x: [f64; 3]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for o in &self.offsets {
            let f = self.base([x[0] + o[0], x[1] + o[1], x[2] + o[2]]);
            out[0] += f[0];
            out[1] += f[1];
            out[2] += f[2];
        }
        out
    }

    /// The periodised kernel sampled at the grid's circular lags, one real field per axis.
    pub fn sample_at_lags(&self, grid: &Grid) -> Vec<Vec<f64>> {
        let d = self.dim;
        let mut fields = vec![vec![0.0; grid.len()]; d];
        for flat in 0..grid.len() {
            let idx = grid.unflatten(flat);
            let mut x = [0.0; 3];
            for a in 0..d {
                x[a] = grid.lag(idx[a]);
            }
            let f = self.periodic(x);
            for a in 0..d {
                fields[a][flat] = f[a];
            }
        }
        fields
    }

    /// Direct interaction sum out_i = sum_k f({x_i, x_k}) over all pairs and images.
    /// `positions` and `out` are flat with stride `dim`.
    pub fn pairwise(&self, positions: &[f64], out: &mut [f64]) {
        let d = self.dim;
        let n = positions.len() / d;
        let rel = |i: usize, k: usize| {
            let mut r = [0.0; 3];
            for a in 0..d {
                r[a] = wrap(positions[i * d + a] - positions[k * d + a]);
            }
            r
        };
        if n >= PAIRWISE_PARALLEL_MIN && super::threads::available() > 1 {
            out.par_chunks_mut(d).enumerate().for_each(|(i, oi)| {
                oi.iter_mut().for_each(|v| *v = 0.0);
                for k in 0..n {
                    if k != i {
                        let f = self.periodic(rel(i, k));
                        for a in 0..d {
                            oi[a] += f[a];
                        }
                    }
                }
            });
            return;
        }
        out.iter_mut().for_each(|v| *v = 0.0);
        // The periodised kernel is odd, so each pair is evaluated once.
        for i in 0..n {
            for k in i + 1..n {
                let f = self.periodic(rel(i, k));
                for a in 0..d {
                    out[i * d + a] += f[a];
                    out[k * d + a] -= f[a];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repulsive_kernel_points_away_and_vanishes_at_zero() {
        let k = Kernel::new(KernelParams::default(), 2);
        assert_eq!(k.base([0.0; 3]), [0.0; 3]);
        let f = k.base([0.5, 0.0, 0.0]);
        assert!((f[0] - (-0.5f64).exp()).abs() < 1e-15 && f[1] == 0.0);
    }

    #[test]
    fn periodic_kernel_is_odd_and_vanishes_at_half_period() {
        for dim in 1..=3 {
            let k = Kernel::new(KernelParams::default(), dim);
            let x = [0.7, -1.1, 0.3];
            let mut xd = [0.0; 3];
            xd[..dim].copy_from_slice(&x[..dim]);
            let f = k.periodic(xd);
            let g = k.periodic([-xd[0], -xd[1], -xd[2]]);
            for a in 0..3 {
                assert!((f[a] + g[a]).abs() < 1e-14);
            }
            let edge = k.periodic([-std::f64::consts::PI, 0.0, 0.0]);
            // the truncated image sum leaves exp(-(2 images + 1) pi) at the half period
            assert!(edge[0].abs() < 1e-6, "dim {dim}: {edge:?}");
        }
    }

    #[test]
    fn a_swarm_interacts_with_the_mean_field_strength() {
        let p = KernelParams {
            strength: 0.3,
            ..KernelParams::default()
        };
        let pairwise = InteractionMethod::Pairwise;
        // the reference swarm keeps its strength bit for bit
        assert_eq!(p.effective(100, pairwise), p);
        let big = p.effective(10_000, InteractionMethod::Auto);
        assert_eq!(big.strength, 0.3 * 0.01);
        assert_eq!(big.reference_agents, 10_000);
        // idempotent: an effective kernel is its own effective kernel
        assert_eq!(big.effective(10_000, pairwise), big);
        assert_eq!(p.effective(7, pairwise).strength, 0.3 * (100.0 / 7.0));
        // agents that do not interact: the controller models no interaction either
        assert_eq!(p.effective(100, InteractionMethod::None).strength, 0.0);
        // the mean field: n agents split between two places push a probe at the origin as
        // much whether n is 100 or 1000 (up to the probe's own share of N = n + 1)
        let probe = |n: usize| {
            let mut pos = vec![0.5; n / 2];
            pos.extend(std::iter::repeat_n(-1.0, n / 2));
            pos.push(0.0);
            let mut out = vec![0.0; pos.len()];
            Kernel::new(p.effective(n + 1, pairwise), 1).pairwise(&pos, &mut out);
            out[n] * (n + 1) as f64 / n as f64
        };
        let (a, b) = (probe(100), probe(1000));
        assert!(a.abs() > 0.1 && (a - b).abs() < 1e-12 * a.abs(), "{a} {b}");
    }

    #[test]
    fn morse_attracts_at_long_range() {
        let p = KernelParams {
            kind: KernelKind::Morse,
            repulsion_length: 0.2,
            attraction_length: 1.0,
            ..KernelParams::default()
        };
        let k = Kernel::new(p, 1);
        assert!(k.base([0.05, 0.0, 0.0])[0] > 0.0);
        assert!(k.base([1.5, 0.0, 0.0])[0] < 0.0);
    }

    #[test]
    fn parallel_and_serial_pairwise_agree() {
        let k = Kernel::new(KernelParams::default(), 2);
        let n = PAIRWISE_PARALLEL_MIN + 3;
        let pos: Vec<f64> = (0..2 * n).map(|i| wrap(i as f64 * 0.731)).collect();
        let mut a = vec![0.0; 2 * n];
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        pool.install(|| k.pairwise(&pos, &mut a));
        let pool1 = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let mut b = vec![0.0; 2 * n];
        pool1.install(|| k.pairwise(&pos, &mut b));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9);
        }
    }
}
