//! Controller actor: wraps the continuification core on its own arbiter (thread), so the heavy
//! compute never stalls the I/O actors. Each tick takes the density positions (virtual agents
//! and the robots' measured positions) and the sample positions (every agent, references
//! included) and returns the inputs and the tick's metrics measured over the arena.

use std::time::{Duration, Instant};

use actix::prelude::*;

use super::arena::{core_bandwidth, core_kernel, ArenaDesired};
use crate::config::{ClockMode, Config};
use crate::continuum::{ControlParams, Controller, DesiredSpec, ErrorTracker, Grid, Kernel};

/// Compute the inputs of one tick.
#[derive(Debug, Clone, Message)]
#[rtype(result = "ControlOutput")]
pub struct Compute {
    pub seq: u64,
    pub t: f64,
    /// Positions the density is estimated from (flat, stride 2, core units).
    pub density_positions: Vec<f64>,
    /// Positions the velocity field is sampled at.
    pub sample_positions: Vec<f64>,
}

/// Inputs and metrics of one tick.
#[derive(Debug, Clone, Default)]
pub struct ControlOutput {
    pub seq: u64,
    /// Inputs at the sample positions (core units per time unit).
    pub control: Vec<f64>,
    /// ||rho_d - rho||^2 over the arena.
    pub l2_error_sq: f64,
    /// E(t) over the arena, percent of the running maximum.
    pub ebar_pct: f64,
    /// KL divergence over the arena (the same nodes as the L2 error).
    pub kl: f64,
    pub compute_us: f64,
}

/// Replace the live control parameters (law, Kp, floor, speed limit) from the next tick on.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct SetControlParams(pub ControlParams);

/// Replace the desired density from the next tick on.
#[derive(Debug, Clone, Message)]
#[rtype(result = "Result<(), String>")]
pub struct SetDesiredSpec(pub DesiredSpec);

/// The controller actor.
#[derive(Debug)]
pub struct ControllerActor {
    grid: Grid,
    controller: Controller,
    desired: ArenaDesired,
    mask: Vec<bool>,
    tracker: ErrorTracker,
    total: f64,
    arena: crate::config::ArenaConfig,
    /// Real time: recompute the last tick this long after it (shortly before the next
    /// deadline) so that the grids and plans are in the caches when the tick comes.
    warm_after: Option<Duration>,
    /// The last tick's density positions (the warm-up recomputes them, bit for bit).
    last_density: Vec<f64>,
    warm: Option<SpawnHandle>,
}

impl ControllerActor {
    /// Plans the controller for `cfg` (2-D, mesh divisible by 4, validated).
    pub fn new(cfg: &Config) -> Result<Self, String> {
        let grid = Grid::new(2, cfg.grid.mesh);
        let total = cfg.agents.count as f64;
        let kernel = Kernel::new(core_kernel(&cfg.kernel), 2);
        let controller = Controller::new(grid, &kernel, core_bandwidth(cfg), cfg.control, total);
        let desired = ArenaDesired::new(&cfg.desired, grid, total, &cfg.arena)?;
        let period = Duration::from_secs_f64(1.0 / cfg.station.tick_hz);
        let warm = Duration::from_micros(cfg.station.realtime.warm_us);
        let warm_after = (cfg.station.mode == ClockMode::Realtime && !warm.is_zero())
            .then(|| period.saturating_sub(warm));
        Ok(Self {
            grid,
            controller,
            desired,
            mask: ArenaDesired::inner_mask(&grid),
            tracker: ErrorTracker::default(),
            total,
            arena: cfg.arena.clone(),
            warm_after,
            last_density: Vec::new(),
            warm: None,
        })
    }

    /// Recomputes the last tick's fields from the same inputs: the results are identical (the
    /// controller keeps no state between ticks beyond its fields), the caches warm.
    fn warm_up(&mut self) {
        self.warm = None;
        if self.last_density.is_empty() {
            return;
        }
        self.controller.estimate(&self.last_density);
        self.controller.compute();
    }
}

impl Actor for ControllerActor {
    type Context = Context<Self>;
}

impl Handler<Compute> for ControllerActor {
    type Result = MessageResult<Compute>;
    fn handle(&mut self, msg: Compute, ctx: &mut Context<Self>) -> Self::Result {
        let t0 = Instant::now();
        if let Some(h) = self.warm.take() {
            ctx.cancel_future(h);
        }
        {
            let (rd, rdt) = self.controller.desired_buffers();
            self.desired.evaluate(msg.t, rd, rdt);
        }
        self.controller.estimate(&msg.density_positions);
        self.controller.compute();
        let mut control = vec![0.0; msg.sample_positions.len()];
        self.controller.sample(&msg.sample_positions, &mut control);
        let l2: f64 = self
            .controller
            .rho_d()
            .iter()
            .zip(self.controller.rho())
            .zip(&self.mask)
            .filter(|(_, m)| **m)
            .map(|((a, b), _)| (a - b) * (a - b))
            .sum::<f64>()
            * self.grid.cell_volume();
        let ebar = self.tracker.update(l2);
        let compute_us = t0.elapsed().as_secs_f64() * 1e6;
        if let Some(after) = self.warm_after {
            if self.last_density.len() == msg.density_positions.len() {
                self.last_density.copy_from_slice(&msg.density_positions);
            } else {
                self.last_density = msg.density_positions.clone();
            }
            self.warm = Some(ctx.run_later(after, |act, _| act.warm_up()));
        }
        MessageResult(ControlOutput {
            seq: msg.seq,
            control,
            l2_error_sq: l2,
            ebar_pct: ebar,
            kl: self.controller.kl_where(|i| self.mask[i]),
            compute_us,
        })
    }
}

impl Handler<SetControlParams> for ControllerActor {
    type Result = ();
    fn handle(&mut self, msg: SetControlParams, _: &mut Context<Self>) {
        self.controller.set_params(msg.0);
    }
}

impl Handler<SetDesiredSpec> for ControllerActor {
    type Result = Result<(), String>;
    fn handle(&mut self, msg: SetDesiredSpec, _: &mut Context<Self>) -> Self::Result {
        self.desired = ArenaDesired::new(&msg.0, self.grid, self.total, &self.arena)?;
        Ok(())
    }
}

/// Starts the controller on a fresh arbiter (its own thread); returns its address and the arbiter.
pub fn start_controller(cfg: &Config) -> Result<(Addr<ControllerActor>, Arbiter), String> {
    let actor = ControllerActor::new(cfg)?;
    let arbiter = Arbiter::new();
    let rt = cfg.station.realtime.clone();
    arbiter.spawn_fn(move || {
        super::realtime::apply(&rt, super::realtime::Role::Controller);
    });
    let addr = ControllerActor::start_in_arbiter(&arbiter.handle(), move |_| actor);
    Ok((addr, arbiter))
}

/// Change the KDE bandwidth (core units) from the next tick on.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct SetBandwidth(pub f64);

impl Handler<SetBandwidth> for ControllerActor {
    type Result = ();
    fn handle(&mut self, msg: SetBandwidth, _: &mut Context<Self>) {
        self.controller.set_bandwidth(msg.0);
    }
}

/// The arena's part of the desired and estimated densities (the inner half of the extended
/// grid), block-averaged to `n` x `n`, row-major with axis 0 slowest.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "(Vec<f32>, Vec<f32>)")]
pub struct GetArenaDensity {
    pub n: usize,
}

impl Handler<GetArenaDensity> for ControllerActor {
    type Result = MessageResult<GetArenaDensity>;
    fn handle(&mut self, msg: GetArenaDensity, _: &mut Context<Self>) -> Self::Result {
        let m = self.grid.mesh();
        let n = msg.n.clamp(1, (m / 2).max(1));
        MessageResult((
            downsample_inner(m, self.controller.rho_d(), n),
            downsample_inner(m, self.controller.rho(), n),
        ))
    }
}

/// Block averages of the cells `[m/4, 3m/4)^2` of an `m` x `m` field onto `n` x `n`.
fn downsample_inner(m: usize, field: &[f64], n: usize) -> Vec<f32> {
    let (lo, side) = (m / 4, m / 2);
    let mut out = vec![0f32; n * n];
    let mut count = vec![0u32; n * n];
    for i in 0..side {
        let a = i * n / side;
        for j in 0..side {
            let b = j * n / side;
            if let Some(v) = field.get((lo + i) * m + lo + j) {
                out[a * n + b] += *v as f32;
                count[a * n + b] += 1;
            }
        }
    }
    for (o, c) in out.iter_mut().zip(count) {
        if c > 0 {
            *o /= c as f32;
        }
    }
    out
}
