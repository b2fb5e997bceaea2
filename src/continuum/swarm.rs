//! Agent dynamics on Omega: x_i' = sum_k f({x_i, x_k}) + u_i, forward Euler, with the
//! interaction sum computed directly (pairwise) or by particle-mesh (deposit, FFT, gather).

use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};

use super::axes::AxisPlans;
use super::density::{gather_tsc_all, tsc_transfer, Depositor};
use super::fft::Spectral;
use super::grid::{wrap, Grid};
use super::kernel::Kernel;
use super::pairwise::{PairwiseSum, DEFAULT_TOLERANCE};

/// Swarms at or above this size use particle-mesh interaction under `auto`.
pub const AUTO_MESH_MIN_AGENTS: usize = 2000;

/// Agents per parallel task in the per-agent loops (gathers, Euler step).
pub const AGENT_CHUNK: usize = 2048;

/// Swarms at or above this size run the per-agent loops on several threads.
pub const PARALLEL_AGENTS_MIN: usize = 8192;

/// Whether a per-agent loop over `n` agents should split across threads.
#[inline]
pub fn parallel_agents(n: usize) -> bool {
    n >= PARALLEL_AGENTS_MIN && super::threads::available() > 1
}

/// How the interaction sum is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum InteractionMethod {
    /// Pairwise below [`AUTO_MESH_MIN_AGENTS`] agents, particle-mesh above.
    #[default]
    Auto,
    /// Direct sum over all pairs and periodic images, O(N^2).
    Pairwise,
    /// Deposit, FFT convolution with the sampled kernel, gather; O(N + M^d log M).
    Mesh,
    /// No interaction (agents move with u only).
    None,
}

impl InteractionMethod {
    /// The concrete method for a swarm of `n` agents.
    pub fn resolve(self, n: usize) -> Self {
        match self {
            Self::Auto if n >= AUTO_MESH_MIN_AGENTS => Self::Mesh,
            Self::Auto => Self::Pairwise,
            other => other,
        }
    }
}

/// Computes sum_k f({x_i, x_k}) for every agent.
#[derive(Debug)]
pub struct Interaction {
    kernel: Kernel,
    method: InteractionMethod,
    mesh: Option<MeshInteraction>,
    pairwise: Option<PairwiseSum>,
}

#[derive(Debug)]
struct MeshInteraction {
    grid: Grid,
    spectral: Spectral,
    /// f_hat_a / S(k)^2 (TSC deposit and gather each smooth by S).
    influence: Vec<Vec<Complex64>>,
    counts: Vec<f64>,
    counts_hat: Vec<Complex64>,
    depositor: Depositor,
    work: Vec<Complex64>,
    field: Vec<Vec<f64>>,
    axes: AxisPlans,
}

impl Interaction {
    /// `grid` is the mesh used by the particle-mesh method (ignored for pairwise).
    pub fn new(kernel: Kernel, method: InteractionMethod, agents: usize, grid: Grid) -> Self {
        let method = method.resolve(agents);
        let mesh = (method == InteractionMethod::Mesh).then(|| {
            let mut spectral = Spectral::new(grid);
            let s = tsc_transfer(&spectral);
            let influence = kernel
                .sample_at_lags(&grid)
                .into_iter()
                .map(|f| {
                    let mut hat = spectral.make_spectrum();
                    spectral.forward(&f, &mut hat);
                    hat.iter_mut().zip(&s).for_each(|(c, s)| *c /= s * s);
                    hat
                })
                .collect();
            MeshInteraction {
                grid,
                counts: vec![0.0; grid.len()],
                counts_hat: spectral.make_spectrum(),
                depositor: Depositor::new(&grid),
                work: spectral.make_spectrum(),
                field: vec![vec![0.0; grid.len()]; grid.dim()],
                axes: AxisPlans::new(grid, grid.dim()),
                influence,
                spectral,
            }
        });
        let pairwise = (method == InteractionMethod::Pairwise)
            .then(|| PairwiseSum::new(&kernel, kernel.dim(), agents, DEFAULT_TOLERANCE));
        Self {
            kernel,
            method,
            mesh,
            pairwise,
        }
    }

    pub fn method(&self) -> InteractionMethod {
        self.method
    }

    pub fn kernel(&self) -> &Kernel {
        &self.kernel
    }

    /// Writes the interaction velocity of every agent into `out` (flat, stride d).
    pub fn compute(&mut self, positions: &[f64], out: &mut [f64]) {
        match (self.method, self.mesh.as_mut()) {
            (InteractionMethod::Mesh, Some(pm)) => {
                pm.deposit(positions);
                pm.fields();
                pm.gather(positions, out);
            }
            (InteractionMethod::None, _) => out.iter_mut().for_each(|v| *v = 0.0),
            _ => match self.pairwise.as_mut() {
                Some(p) => p.compute(positions, out),
                None => self.kernel.pairwise(positions, out),
            },
        }
    }

    /// Particle-mesh only: computes the interaction field on the mesh from the spectrum of
    /// TSC counts already deposited on the same grid (the density estimate's), so the agents
    /// are deposited once per tick. Returns false (and does nothing) for other methods or
    /// another grid; then use [`Self::compute`].
    pub fn mesh_fields_from(&mut self, grid: &Grid, counts_hat: &[Complex64]) -> bool {
        match (self.method, self.mesh.as_mut()) {
            (InteractionMethod::Mesh, Some(pm)) if pm.grid == *grid => {
                pm.counts_hat.copy_from_slice(counts_hat);
                pm.fields();
                true
            }
            _ => false,
        }
    }

    /// Particle-mesh only: gathers the field of the last [`Self::mesh_fields_from`] at
    /// `positions` into `out` (one thread; callers split the agents).
    pub fn gather_mesh(&self, positions: &[f64], out: &mut [f64]) {
        if let Some(pm) = &self.mesh {
            gather_tsc_all(&pm.grid, &pm.field, positions, out);
        }
    }
}

impl MeshInteraction {
    fn deposit(&mut self, positions: &[f64]) {
        self.depositor.run(&self.grid, positions, &mut self.counts);
        self.spectral.forward(&self.counts, &mut self.counts_hat);
    }

    /// field_a = IFFT(influence_a counts_hat).
    fn fields(&mut self) {
        let (influence, counts_hat) = (&self.influence, &self.counts_hat);
        let job = |a: usize, sp: &mut Spectral, work: &mut [Complex64], f: &mut [f64]| {
            work.iter_mut()
                .zip(&influence[a])
                .zip(counts_hat)
                .for_each(|((w, i), c)| *w = i * c);
            sp.inverse(work, f);
        };
        self.axes
            .run(&mut self.spectral, &mut self.work, &mut self.field, &job);
    }

    fn gather(&self, positions: &[f64], out: &mut [f64]) {
        let d = self.grid.dim();
        let (grid, field) = (&self.grid, &self.field);
        let run = |p: &[f64], o: &mut [f64]| gather_tsc_all(grid, field, p, o);
        if parallel_agents(positions.len() / d) {
            positions
                .par_chunks(AGENT_CHUNK * d)
                .zip(out.par_chunks_mut(AGENT_CHUNK * d))
                .for_each(|(p, o)| run(p, o));
        } else {
            run(positions, out);
        }
    }
}

/// What one Euler step did: its longest displacement of an agent and how many agents moved
/// further than a given length.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    /// max_i |dt (v_i + u_i)| (Euclidean, domain units).
    pub max: f64,
    /// Agents whose displacement exceeded the length given to [`euler_step`].
    pub beyond: usize,
}

impl StepStats {
    fn merge(self, o: StepStats) -> StepStats {
        StepStats {
            max: self.max.max(o.max),
            beyond: self.beyond + o.beyond,
        }
    }
}

/// Forward Euler step x <- wrap(x + dt (v + u)) of agents in `dim` dimensions. Returns the
/// step's longest displacement and the number of agents displaced further than `limit`, which
/// the stability watch compares with the controller's resolution.
pub fn euler_step(
    positions: &mut [f64],
    interaction: &[f64],
    control: &[f64],
    dt: f64,
    dim: usize,
    limit: f64,
) -> StepStats {
    let limit_sq = limit * limit;
    let run = |x: &mut [f64], v: &[f64], u: &[f64]| {
        let mut stats = StepStats::default();
        let agents = x
            .chunks_exact_mut(dim)
            .zip(v.chunks_exact(dim))
            .zip(u.chunks_exact(dim));
        for ((x, v), u) in agents {
            let mut sq = 0.0;
            for ((x, v), u) in x.iter_mut().zip(v).zip(u) {
                let s = dt * (v + u);
                sq += s * s;
                *x = wrap(*x + s);
            }
            stats.max = stats.max.max(sq);
            stats.beyond += usize::from(sq > limit_sq);
        }
        stats
    };
    // split by coordinates, as cheap per element as the gathers are per agent
    let mut stats = if parallel_agents(positions.len()) {
        // whole agents per chunk
        let chunk = 4 * AGENT_CHUNK * dim;
        positions
            .par_chunks_mut(chunk)
            .zip(interaction.par_chunks(chunk))
            .zip(control.par_chunks(chunk))
            .map(|((x, v), u)| run(x, v, u))
            .reduce(StepStats::default, StepStats::merge)
    } else {
        run(positions, interaction, control)
    };
    stats.max = stats.max.sqrt();
    stats
}

/// Agents on a regular lattice filling Omega (uniform initial density): the smallest
/// n^d lattice holding `count` agents, filled in row-major order, cell-centred.
pub fn lattice(count: usize, dim: usize) -> Vec<f64> {
    let per = (count as f64).powf(1.0 / dim as f64).ceil().max(1.0) as usize;
    let per = if per.pow(dim as u32) < count {
        per + 1
    } else {
        per
    };
    let h = super::grid::PERIOD / per as f64;
    let mut out = Vec::with_capacity(count * dim);
    for i in 0..count {
        let mut rest = i;
        let mut coords = [0usize; 3];
        for a in (0..dim).rev() {
            coords[a] = rest % per;
            rest /= per;
        }
        for c in coords.iter().take(dim) {
            out.push(-std::f64::consts::PI + (*c as f64 + 0.5) * h);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::continuum::kernel::KernelParams;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn clustered(n: usize, d: usize, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let g = Normal::new(0.0, 0.8).unwrap();
        (0..n * d)
            .map(|i| wrap(g.sample(&mut rng) + if i % d == 0 { 0.5 } else { -0.3 }))
            .collect()
    }

    fn compare(dim: usize, mesh: usize, n: usize, tol: f64) {
        let grid = Grid::new(dim, mesh);
        let kernel = Kernel::new(KernelParams::default(), dim);
        let pos = clustered(n, dim, 11);
        let mut direct = vec![0.0; n * dim];
        let mut pm = vec![0.0; n * dim];
        Interaction::new(kernel.clone(), InteractionMethod::Pairwise, n, grid)
            .compute(&pos, &mut direct);
        Interaction::new(kernel, InteractionMethod::Mesh, n, grid).compute(&pos, &mut pm);
        let num: f64 = direct.iter().zip(&pm).map(|(a, b)| (a - b).powi(2)).sum();
        let den: f64 = direct.iter().map(|a| a * a).sum();
        let rel = (num / den).sqrt();
        assert!(rel < tol, "dim {dim}: relative L2 difference {rel}");
    }

    #[test]
    fn pairwise_and_particle_mesh_agree() {
        compare(1, 512, 300, 0.02);
        compare(2, 128, 1000, 0.03);
        compare(3, 32, 500, 0.08);
    }

    #[test]
    fn lattice_is_uniform_and_inside_omega() {
        let p = lattice(100, 2);
        assert_eq!(p.len(), 200);
        assert!(p
            .iter()
            .all(|x| (-std::f64::consts::PI..std::f64::consts::PI).contains(x)));
        let mean: f64 = p.iter().sum::<f64>() / 200.0;
        assert!(mean.abs() < 1e-12);
        assert_eq!(lattice(27, 3).len(), 81);
    }

    #[test]
    fn auto_switches_to_mesh_for_large_swarms() {
        assert_eq!(
            InteractionMethod::Auto.resolve(100),
            InteractionMethod::Pairwise
        );
        assert_eq!(
            InteractionMethod::Auto.resolve(100_000),
            InteractionMethod::Mesh
        );
    }
}
