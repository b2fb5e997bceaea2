//! `swarmlab bench`: time closed-loop control ticks for a swarm size, with a per-stage breakdown.

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::config::{validate_grid, ConfigError, MAX_AGENTS};
use crate::continuum::{
    ClosedLoop, ControlParams, DesiredSpec, InteractionMethod, KernelParams, LoopSetup, Mode,
    Sampling,
};
use crate::recording::Percentiles;

/// What to time.
#[derive(Debug, Clone)]
pub struct BenchArgs {
    pub dim: usize,
    pub mesh: usize,
    pub agents: usize,
    pub ticks: usize,
    pub interaction: InteractionMethod,
    pub threads: usize,
    pub bandwidth: f64,
    pub sampling: Sampling,
    /// Pace the ticks at this period (as the station does) instead of back to back.
    pub period_ms: Option<f64>,
    /// With a period: recompute the last tick this long before each deadline, then spin until
    /// it (the station's `station.realtime.warm_us`).
    pub warm_us: u64,
}

#[derive(Debug, Serialize)]
pub struct StagePercentiles {
    pub desired: Percentiles,
    pub density: Percentiles,
    pub field: Percentiles,
    pub sample: Percentiles,
    pub interaction: Percentiles,
}

/// The JSON report.
#[derive(Debug, Serialize)]
pub struct BenchReport {
    pub dim: usize,
    pub mesh: usize,
    pub agents: usize,
    pub threads: usize,
    pub ticks: usize,
    pub interaction: String,
    /// The pacing period (ms) when ticks were paced, and the warm-up before each deadline (us).
    pub period_ms: Option<f64>,
    pub warm_us: u64,
    /// How U was sampled (`control.sampling`, `auto` resolved: `linear` or `cubic`).
    pub sampling: Sampling,
    /// Whole tick: desired density, estimate, field, sampling, interaction, Euler step.
    pub tick_us: Percentiles,
    /// The controller alone (desired + estimate + field + sampling), without the interaction sum.
    pub control_us: Percentiles,
    /// Stages. With particle-mesh interaction the density's deposit is shared, `interaction`
    /// is the interaction field's transforms and `sample` the one gather of U and the
    /// interaction velocity.
    pub stages_us: StagePercentiles,
    /// Tick p50 per agent, in nanoseconds of wall time.
    pub ns_per_agent: f64,
    /// Tick p50 per agent times the threads: nanoseconds of core time per agent.
    pub core_ns_per_agent: f64,
    /// /proc/loadavg (1, 5, 15 minutes) when the run ended, where available.
    pub load_average: Option<[f64; 3]>,
    /// Real FFTs of M^d fields per control tick (tracking law, the target held).
    pub transforms_per_tick: usize,
    /// The mesh of the coarse grid div(rho V) is computed on, when one serves (docs/controller.md).
    pub product_mesh: Option<usize>,
    /// Real FFTs per control tick on that coarse grid.
    pub product_transforms_per_tick: usize,
    pub target_cpu: &'static str,
}

/// Validates the arguments.
pub fn validate(a: &BenchArgs) -> Result<(), ConfigError> {
    validate_grid("bench", a.dim, a.mesh).map_err(|e| match e {
        ConfigError::Invalid { key, reason } => ConfigError::Invalid {
            key: key.replace("bench.", "--"),
            reason,
        },
        o => o,
    })?;
    if a.agents == 0 || a.agents > MAX_AGENTS {
        return Err(ConfigError::invalid(
            "--agents",
            format!("must be in 1..={MAX_AGENTS}, got {}", a.agents),
        ));
    }
    if a.ticks == 0 || a.ticks > 1_000_000 {
        return Err(ConfigError::invalid(
            "--ticks",
            format!("must be in 1..=1000000, got {}", a.ticks),
        ));
    }
    if a.threads == 0 || a.threads > 256 {
        return Err(ConfigError::invalid(
            "--threads",
            format!("must be in 1..=256, got {}", a.threads),
        ));
    }
    if let Some(p) = a.period_ms {
        if !(p.is_finite() && p > 0.0 && p <= 10_000.0) {
            return Err(ConfigError::invalid(
                "--period-ms",
                format!("must be a number of milliseconds in (0, 10000], got {p}"),
            ));
        }
        if a.warm_us as f64 >= p * 1e3 {
            return Err(ConfigError::invalid(
                "--warm-us",
                format!(
                    "must be shorter than the period ({p} ms), got {} us",
                    a.warm_us
                ),
            ));
        }
    } else if a.warm_us > 0 {
        return Err(ConfigError::invalid(
            "--warm-us",
            "needs --period-ms (a warm-up precedes a paced tick's deadline)",
        ));
    }
    Ok(())
}

/// Runs the benchmark on a pool of `threads` threads.
pub fn run(a: &BenchArgs) -> Result<BenchReport, ConfigError> {
    validate(a)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads)
        .build()
        .map_err(|e| ConfigError::invalid("--threads", e.to_string()))?;
    Ok(pool.install(|| run_in_pool(a)))
}

fn run_in_pool(a: &BenchArgs) -> BenchReport {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(42);
    let pi = std::f64::consts::PI;
    let positions: Vec<f64> = (0..a.agents * a.dim)
        .map(|_| rng.gen_range(-pi..pi))
        .collect();
    let setup = LoopSetup {
        dim: a.dim,
        mesh: a.mesh,
        bandwidth: a.bandwidth,
        // the default kernel as a trial of this many agents runs it (mean-field strength)
        kernel: KernelParams::default().effective(a.agents, a.interaction),
        control: ControlParams {
            sampling: a.sampling,
            ..ControlParams::default()
        },
        dt: 0.01,
        interaction: a.interaction,
        desired: DesiredSpec {
            modes: vec![Mode {
                mean: vec![0.0; a.dim],
                kappa: vec![1.5; a.dim],
                weight: 1.0,
                trajectory: vec![],
            }],
        },
        positions,
    };
    let Ok(mut lp) = ClosedLoop::new(setup) else {
        unreachable!("the fixed desired density is valid")
    };
    for _ in 0..a.ticks.min(20) {
        lp.step();
    }
    let mut tick = Vec::with_capacity(a.ticks);
    let mut control = Vec::with_capacity(a.ticks);
    let mut st: [Vec<f64>; 5] = Default::default();
    let period = a.period_ms.map(|ms| Duration::from_secs_f64(ms / 1e3));
    let warm = Duration::from_micros(a.warm_us);
    let mut deadline = Instant::now();
    for _ in 0..a.ticks {
        if let Some(p) = period {
            deadline += p;
            pace(&mut lp, deadline, warm);
        }
        let t0 = Instant::now();
        let r = lp.step();
        tick.push(t0.elapsed().as_secs_f64() * 1e6);
        let s = r.stages;
        control.push(s.desired_us + s.density_us + s.field_us + s.sample_us);
        for (v, x) in st.iter_mut().zip([
            s.desired_us,
            s.density_us,
            s.field_us,
            s.sample_us,
            r.interaction_us,
        ]) {
            v.push(x);
        }
    }
    let [mut d, mut e, mut f, mut s, mut i] = st;
    let mesh_pm = lp.interaction_method() == InteractionMethod::Mesh;
    let sampling = lp.controller().sampling();
    let product_mesh = lp.controller().product_mesh();
    let tick_us = Percentiles::of(&mut tick);
    let ns_per_agent = tick_us.p50 * 1e3 / a.agents as f64;
    BenchReport {
        dim: a.dim,
        mesh: a.mesh,
        agents: a.agents,
        threads: a.threads,
        ticks: a.ticks,
        interaction: format!("{:?}", lp.interaction_method()).to_lowercase(),
        period_ms: a.period_ms,
        warm_us: a.warm_us,
        sampling,
        tick_us,
        ns_per_agent,
        core_ns_per_agent: ns_per_agent * a.threads as f64,
        load_average: load_average(),
        control_us: Percentiles::of(&mut control),
        stages_us: StagePercentiles {
            desired: Percentiles::of(&mut d),
            density: Percentiles::of(&mut e),
            field: Percentiles::of(&mut f),
            sample: Percentiles::of(&mut s),
            interaction: Percentiles::of(&mut i),
        },
        // estimate: 1 forward + 1 inverse; field: d inverse (V), 1 forward (q), d inverse (w);
        // particle-mesh interaction: 1 forward + d inverse on its own grid.
        // cubic sampling: 1 inverse for the spline coefficients of rho; particle-mesh on the
        // controller's grid shares the density's forward transform. With the coarse product
        // grid, V and q's forward leave the fine grid: rho and V back, the products forward.
        transforms_per_tick: if product_mesh.is_some() { 2 } else { 3 + a.dim }
            + a.dim
            + usize::from(sampling == Sampling::Cubic)
            + if mesh_pm { a.dim } else { 0 },
        product_mesh,
        product_transforms_per_tick: if product_mesh.is_some() {
            2 * a.dim + 1
        } else {
            0
        },
        target_cpu: if cfg!(target_feature = "avx2") {
            "avx2"
        } else {
            "baseline"
        },
    }
}

/// The 1, 5 and 15 minute load averages from /proc/loadavg (None where it does not exist).
/// Sleeps until `deadline` as the station's controller thread does. With a warm-up it wakes
/// `warm` early and recomputes the last tick again and again while one more recomputation ends
/// before the deadline, then spins until it: the host runs this code at full speed only after
/// a few milliseconds of it (one recomputation followed by a spin is not enough).
fn pace(lp: &mut ClosedLoop, deadline: Instant, warm: Duration) {
    if warm.is_zero() {
        crate::station::realtime::sleep_until(deadline);
        return;
    }
    if let Some(at) = deadline.checked_sub(warm) {
        crate::station::realtime::sleep_until(at);
    }
    crate::station::realtime::repeat_before(deadline, Duration::ZERO, || false, || lp.warm_up());
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

fn load_average() -> Option<[f64; 3]> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    let mut it = text.split_whitespace().map(|v| v.parse::<f64>().ok());
    Some([it.next()??, it.next()??, it.next()??])
}
