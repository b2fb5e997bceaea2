//! The headless trial runner behind `swarmlab trial run` and the default `cargo run`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use serde::Serialize;

use super::plots;
use super::record::Recording;
use crate::config::{AgentInit, Config};
use crate::continuum::swarm::lattice;
use crate::continuum::{ClosedLoop, LoopSetup};

/// Failures of a trial run after its configuration was accepted.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    #[error("cannot write the recording in {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Desired(#[from] crate::continuum::desired::DesiredError),
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
}

impl Percentiles {
    pub fn of(samples: &mut [f64]) -> Self {
        samples.sort_by(f64::total_cmp);
        let q = |p: f64| {
            if samples.is_empty() {
                0.0
            } else {
                samples[((samples.len() - 1) as f64 * p).round() as usize]
            }
        };
        Self {
            p50: q(0.5),
            p99: q(0.99),
        }
    }
}

/// The summary.json of a trial.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub name: String,
    pub final_ebar_pct: f64,
    pub min_ebar_pct: f64,
    pub final_l2_error_sq: f64,
    pub final_kl: f64,
    pub max_kl: f64,
    pub ticks: u64,
    pub sim_time: f64,
    pub wall_time_s: f64,
    pub tick_compute_us: Percentiles,
    pub agents: usize,
    pub interaction: String,
    pub law: String,
    pub kp: f64,
}

/// Options of a headless run that are not part of the trial's configuration.
#[derive(Debug, Clone, Copy, Default)]
pub struct HeadlessOptions {
    /// Draw a progress bar (only on a terminal).
    pub progress: bool,
}

/// Initial positions for a configuration.
pub fn initial_positions(cfg: &Config) -> Vec<f64> {
    let (n, d) = (cfg.agents.count, cfg.grid.dim);
    match cfg.agents.init {
        AgentInit::Lattice => lattice(n, d),
        AgentInit::Random => {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed);
            let pi = std::f64::consts::PI;
            (0..n * d).map(|_| rng.gen_range(-pi..pi)).collect()
        }
    }
}

/// The closed-loop setup a configuration describes.
pub fn setup_from_config(cfg: &Config) -> LoopSetup {
    LoopSetup {
        dim: cfg.grid.dim,
        mesh: cfg.grid.mesh,
        bandwidth: cfg.density.bandwidth,
        kernel: cfg.kernel,
        control: cfg.control,
        dt: cfg.sim.dt,
        interaction: cfg.sim.interaction,
        desired: cfg.desired.clone(),
        positions: initial_positions(cfg),
    }
}

/// Runs the trial to its end, writing the recording into `out`.
pub fn run_headless(
    cfg: &Config,
    out: &Path,
    opts: HeadlessOptions,
) -> Result<Summary, TrialError> {
    let io = |source| TrialError::Io {
        path: out.to_path_buf(),
        source,
    };
    let mut lp = ClosedLoop::new(setup_from_config(cfg))?;
    std::fs::create_dir_all(out).map_err(io)?;
    std::fs::write(out.join("config.toml"), cfg.to_toml()).map_err(io)?;
    let mut rec = Recording::create(out, cfg.grid.dim, cfg.output.positions_every).map_err(io)?;
    let ticks = cfg.ticks() as u64;
    let bar = opts.progress.then(|| {
        let b = indicatif::ProgressBar::new(ticks);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{msg:>24} [{bar:40}] {pos}/{len} ticks, eta {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_message(cfg.name.clone());
        b
    });
    let start = Instant::now();
    let mut tick_us = Vec::with_capacity(ticks as usize);
    let (mut t_series, mut e_series, mut kl_series) = (Vec::new(), Vec::new(), Vec::new());
    let mut min_ebar = f64::INFINITY;
    let mut max_kl: f64 = 0.0;
    let mut last = None;
    let mut before = lp.positions().to_vec();
    for _ in 0..ticks {
        before.copy_from_slice(lp.positions());
        let t0 = Instant::now();
        let r = lp.step();
        let us = t0.elapsed().as_secs_f64() * 1e6;
        tick_us.push(us);
        rec.tick(&r, us, &before).map_err(io)?;
        min_ebar = min_ebar.min(r.metrics.ebar_pct);
        max_kl = max_kl.max(r.metrics.kl);
        t_series.push(r.t);
        e_series.push(r.metrics.ebar_pct);
        kl_series.push(r.metrics.kl);
        last = Some(r);
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    rec.positions_row(lp.tick(), lp.time(), lp.positions())
        .map_err(io)?;
    rec.flush().map_err(io)?;
    let wall = start.elapsed().as_secs_f64();
    let m = last.map(|r| r.metrics).unwrap_or_default();
    let summary = Summary {
        name: cfg.name.clone(),
        final_ebar_pct: m.ebar_pct,
        min_ebar_pct: if min_ebar.is_finite() { min_ebar } else { 0.0 },
        final_l2_error_sq: m.l2_error_sq,
        final_kl: m.kl,
        max_kl,
        ticks,
        sim_time: lp.time(),
        wall_time_s: wall,
        tick_compute_us: Percentiles::of(&mut tick_us),
        agents: cfg.agents.count,
        interaction: format!("{:?}", lp.interaction_method()).to_lowercase(),
        law: cfg.control.law.to_string(),
        kp: cfg.control.kp,
    };
    let json = serde_json::to_string_pretty(&summary).unwrap_or_default();
    std::fs::write(out.join("summary.json"), json).map_err(io)?;
    if cfg.output.plots {
        let _ = plots::series(
            &out.join("ebar.png"),
            "percentage error E(t)",
            "E (%)",
            &t_series,
            &e_series,
        );
        let _ = plots::series(
            &out.join("kl.png"),
            "KL divergence",
            "D_KL",
            &t_series,
            &kl_series,
        );
        if cfg.grid.dim == 2 {
            let _ = plots::positions_over_density(
                &out.join("positions.png"),
                &lp.grid(),
                lp.controller().rho_d(),
                lp.positions(),
            );
        }
    }
    Ok(summary)
}
