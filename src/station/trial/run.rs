//! One trial's state: everything that lives exactly as long as one trial (its lifecycle, tick
//! and time, controller thread, virtual swarm and positions, counters, recorder, queued live
//! changes, errors and the figures of its summary). [`Run::new`] builds it whole when a trial
//! is prepared; nothing of a previous trial is carried over or reset field by field. What
//! outlives a trial (robot links, holds, the e-stop latch, calibration, camera, clock) stays
//! on the [`Supervisor`](super::Supervisor).

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::Instant;

use actix::prelude::*;
use tokio::sync::oneshot;

use super::api::ApiState;
use super::robots::RobotSlot;
use super::{Lifecycle, TrialStatus};
use crate::config::Config;
use crate::continuum::Grid;
use crate::model::StationError;
use crate::station::arena::core_kernel;
use crate::station::controller::{Compute, ControlOutput, ControllerHandle};
use crate::station::recorder::Recorder;
use crate::station::swarm::{Dynamics, References, VirtualSwarm};
use crate::units::ArenaMap;

/// Robots waiting for the acknowledgement of command `seq`, and who to tell when all did.
pub(super) type AckWait = (BTreeSet<u16>, u32, oneshot::Sender<()>);

/// The state of one trial, from its preparation to its summary.
#[derive(Debug)]
pub(in crate::station) struct Run {
    pub(in crate::station) state: Lifecycle,
    pub(in crate::station) tick: u64,
    pub(in crate::station) t: f64,
    pub(in crate::station) max_ticks: u64,
    /// The controller thread (dropping it stops the thread).
    pub(in crate::station) controller: ControllerHandle,
    /// This tick's controller inputs, refilled in place every tick.
    pub(in crate::station) compute: Compute,
    pub(in crate::station) swarm: Addr<VirtualSwarm>,
    /// Virtual agents, then one reference per configured robot (core units, x y pairs).
    pub(in crate::station) positions: Vec<f64>,
    pub(in crate::station) n_virtual: usize,
    pub(in crate::station) in_flight: Option<u64>,
    pub(in crate::station) ack_wait: Option<AckWait>,
    pub(in crate::station) pending_ack: Option<oneshot::Receiver<()>>,
    /// Lockstep: the command each robot acknowledged last (the camera waits for its motion).
    pub(in crate::station) expect: BTreeMap<u16, u32>,
    pub(in crate::station) last: ControlOutput,
    pub(in crate::station) counters: Counters,
    pub(in crate::station) waiters: Vec<oneshot::Sender<TrialStatus>>,
    pub(in crate::station) recorder: Option<Addr<Recorder>>,
    pub(in crate::station) out_dir: Option<PathBuf>,
    pub(in crate::station) error: Option<String>,
    /// This trial's first failed recording write (the trial went on without its recording).
    pub(in crate::station) recording_error: Option<String>,
    /// The signal that interrupted this trial, if one did.
    pub(in crate::station) interrupted: Option<String>,
    pub(in crate::station) latencies: Vec<f64>,
    /// Where the tick in flight is on its critical path.
    pub(in crate::station) stages: StageMarks,
    /// When the previous tick fired (missed-tick count, timings.csv interval).
    pub(in crate::station) last_fired: Option<Instant>,
    pub(in crate::station) figures: RunFigures,
    /// What the operator API keeps of this trial (queued changes, frames' extras).
    pub(in crate::station) api: ApiState,
    /// Whether the camera observes each robot, and the tick parked for unobserved ones.
    pub(in crate::station) observed: super::observed::Watch,
    /// A fault a test injected, applied to the next tick.
    #[cfg(feature = "fault-injection")]
    pub(in crate::station) fault: Option<crate::station::faults::Fault>,
}

/// When the tick in flight passed each stage of its critical path, from the clock's firing
/// to its commands handed to the links: traced per tick as offsets from the deadline
/// (`swarmlab::latency` at trace level), to tell where a tick's latency goes.
#[derive(Debug, Default, Clone, Copy)]
pub(in crate::station) struct StageMarks {
    pub(in crate::station) fired: Option<Instant>,
    pub(in crate::station) observed: Option<Instant>,
    pub(in crate::station) computed: Option<Instant>,
    pub(in crate::station) queued: Option<Instant>,
}

/// What a trial's summary needs beyond its status: wall time, E and KL extremes, compute.
#[derive(Debug, Default)]
pub(in crate::station) struct RunFigures {
    pub(in crate::station) started: Option<Instant>,
    pub(in crate::station) extremes: crate::recording::Extremes,
    pub(in crate::station) compute_us: Vec<f64>,
}

/// Running totals over a trial.
#[derive(Debug, Clone, Copy)]
pub(in crate::station) struct Counters {
    pub(in crate::station) rx_errors: u64,
    pub(in crate::station) rejected_unknown: u64,
    pub(in crate::station) rejected_other: u64,
    pub(in crate::station) replaced: u64,
    pub(in crate::station) dropped_ticks: u64,
    /// Robot commands the safety QP changed.
    pub(in crate::station) safety_clamps: u64,
    /// Robot commands the safety layer replaced by a stop (QP fallback).
    pub(in crate::station) safety_stops: u64,
    /// Ticks on which the QP fell back to stopping robots.
    pub(in crate::station) qp_fallback_ticks: u64,
    /// Closest pair of robots so far, m (infinite until two robots were tracked).
    pub(in crate::station) min_dist: f64,
    pub(in crate::station) outside: u64,
    pub(in crate::station) track_err_sum: f64,
    pub(in crate::station) track_err_n: u64,
    pub(in crate::station) ack_timeouts: u64,
    pub(in crate::station) camera_stalls: u64,
    pub(in crate::station) missed_ticks: u64,
}

impl Default for Counters {
    fn default() -> Self {
        Self {
            rx_errors: 0,
            rejected_unknown: 0,
            rejected_other: 0,
            replaced: 0,
            dropped_ticks: 0,
            safety_clamps: 0,
            safety_stops: 0,
            qp_fallback_ticks: 0,
            min_dist: f64::INFINITY,
            outside: 0,
            track_err_sum: 0.0,
            track_err_n: 0,
            ack_timeouts: 0,
            camera_stalls: 0,
            missed_ticks: 0,
        }
    }
}

impl Run {
    /// A new trial for `cfg` (its own controller thread and virtual swarm): the virtual agents
    /// at their initial positions and each robot's reference where the robot is (its estimate,
    /// else its configured initial pose). `id` names the trial for the operator API.
    pub(in crate::station) fn new(
        cfg: &Config,
        arena: &ArenaMap,
        slots: &mut [RobotSlot],
        id: Option<String>,
    ) -> Result<Self, StationError> {
        let k = slots.len();
        // the stability guard, as at every trial start (the virtual swarm is not watched)
        if let Err(e) = cfg.check_stability() {
            return Err(match e {
                crate::config::ConfigError::Invalid { key, reason } => {
                    StationError::invalid(key, reason)
                }
                other => StationError::invalid("config", other.to_string()),
            });
        }
        if cfg.agents.count <= k {
            return Err(StationError::invalid(
                "agents.count",
                format!("needs more agents than the station's {k} robots"),
            ));
        }
        let api = ApiState::for_trial(cfg, id)?;
        let controller = ControllerHandle::start(cfg, cfg.agents.count)
            .map_err(|e| StationError::invalid("desired", e.to_string()))?;
        let n_virtual = cfg.agents.count - k;
        let mut positions = crate::station::initial_virtual(cfg, n_virtual);
        let poses = crate::station::initial_robot_poses(cfg);
        for (i, slot) in slots.iter_mut().enumerate() {
            let p = slot
                .estimate
                .map(|e| e.pose)
                .or_else(|| poses.get(&slot.id).copied())
                .unwrap_or_default();
            positions.extend_from_slice(&arena.to_core([p.x, p.y]));
            slot.ref_index = n_virtual + i;
            slot.tracking_error_m = None;
            slot.active = false;
            slot.reference_m = None;
            slot.figures = super::figures::FigureTally::new(cfg.sim.dt);
        }
        let swarm = VirtualSwarm::new(
            positions.clone(),
            core_kernel(cfg),
            cfg.sim.interaction,
            Grid::new(2, cfg.grid.mesh),
            cfg.sim.dt,
            Dynamics::SingleIntegrator,
        )
        .with_references(References {
            shape: crate::config::robot_control::reference_shape(cfg),
            map: *arena,
            step_s: 1.0 / cfg.station.tick_hz,
        })
        .start();
        let max_ticks = cfg.ticks() as u64;
        // one entry a tick: reserved here so the tick does not reallocate (capped)
        let cap = (max_ticks as usize).min(1 << 20) + 1;
        Ok(Run {
            state: Lifecycle::Idle,
            tick: 0,
            t: 0.0,
            max_ticks,
            controller,
            compute: Compute::default(),
            swarm,
            positions,
            n_virtual,
            in_flight: None,
            ack_wait: None,
            pending_ack: None,
            expect: BTreeMap::new(),
            last: ControlOutput::default(),
            counters: Counters::default(),
            waiters: Vec::new(),
            recorder: None,
            out_dir: None,
            error: None,
            recording_error: None,
            interrupted: None,
            latencies: Vec::with_capacity(cap),
            stages: StageMarks::default(),
            last_fired: None,
            figures: RunFigures::default(),
            api,
            observed: super::observed::Watch::new(cfg),
            #[cfg(feature = "fault-injection")]
            fault: None,
        })
    }

    /// Starting or running: the trial takes live changes and drives robots.
    pub(in crate::station) fn live(&self) -> bool {
        matches!(self.state, Lifecycle::Starting | Lifecycle::Running)
    }

    /// The trial has ended (completed, stopped, e-stopped, failed or interrupted).
    pub(in crate::station) fn ended(&self) -> bool {
        self.state.is_end()
    }
}
