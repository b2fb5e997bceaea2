//! Trial actor (supervisor): its messages, state and lifecycle (idle, starting, running,
//! stopped, failed) and the live parameters — a shell around owned parts: the pure
//! [`stepper`] (references, safety-filtered commands, rows), the per-tick wiring in `tick`,
//! the robot roster and link bookkeeping in `robots`, the camera's stall policy in `camera`
//! and the operator API's handlers in [`api`]. Fields are `pub(super)` so other `station`
//! files can add `Handler`s for `Trial`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use actix::prelude::*;
use tokio::sync::oneshot;

use super::camera::{Observe, SimWorld}; // camera source chosen by config
use super::clock::{Clock, StartClock, StopClock, TimeUp};
use super::controller::{Compute, ControlOutput, ControllerHandle};
use super::estimator::Estimator;
use super::recorder::{CloseRecording, RecordEvent, Recorder, RecordingFailed};
use super::swarm::{Dynamics, VirtualSwarm};
use super::{initial_robot_poses, LifecycleError};
use crate::config::{ClockMode, Config};
use crate::continuum::Grid;
use crate::robotics::RobotController;
use crate::units::ArenaMap;
use robots::{LinkEntry, Slot};

pub mod api;
mod camera;
/// The operator API's handlers and the per-tick frame.
mod fault_injection;
mod observed;
mod robots;
pub mod stepper;
mod tick;

mod status;

pub use camera::GetCameraView;
pub use status::{RobotStatus, TrialStatus};

/// Lifecycle of a trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Lifecycle {
    Idle,
    /// Waiting for the configured robots to connect.
    Starting,
    Running,
    Stopped,
    Failed,
}

/// Start the trial; its recording goes to `out_dir` (or under `station.data_root`).
#[derive(Debug, Clone, Message)]
#[rtype(result = "Result<PathBuf, LifecycleError>")]
pub struct BeginTrial {
    pub out_dir: Option<PathBuf>,
}

/// Stop the running trial (robots are commanded to stop).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct StopTrial;

/// Ask for the trial's status.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "TrialStatus")]
pub struct GetStatus;

/// Resolves when the trial has stopped or failed.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "TrialStatus")]
pub struct WaitFinished;

/// The trial supervisor.
#[derive(Debug)]
pub struct Trial {
    pub(super) cfg: Config,
    pub(super) arena: ArenaMap,
    pub(super) time_unit_s: f64,
    pub(super) state: Lifecycle,
    pub(super) clock: Addr<Clock>,
    pub(super) camera: Recipient<Observe>, // any camera source
    /// Detections to robot poses (pure; run inline at each tick).
    pub(super) estimator: Estimator,
    /// The controller thread (dropping it stops the thread).
    pub(super) controller: ControllerHandle,
    /// This tick's controller inputs, refilled in place every tick.
    pub(super) compute: Compute,
    /// This tick's drive commands, counted until written to the sockets.
    pub(super) writes: std::sync::Arc<super::link::WriteTally>,
    pub(super) swarm: Addr<VirtualSwarm>,
    pub(super) recorder: Option<Addr<Recorder>>,
    pub(super) links: BTreeMap<u16, LinkEntry>,
    pub(super) slots: Vec<Slot>,
    pub(super) n_virtual: usize,
    pub(super) positions: Vec<f64>,
    pub(super) tick: u64,
    pub(super) t: f64,
    pub(super) max_ticks: u64,
    pub(super) in_flight: Option<u64>,
    pub(super) ack_wait: Option<(BTreeSet<u16>, u32, oneshot::Sender<()>)>,
    pub(super) pending_ack: Option<oneshot::Receiver<()>>,
    pub(super) expect: BTreeMap<u16, u32>,
    pub(super) last: ControlOutput,
    pub(super) counters: Counters,
    pub(super) waiters: Vec<oneshot::Sender<TrialStatus>>,
    pub(super) out_dir: Option<PathBuf>,
    pub(super) error: Option<String>,
    pub(super) latencies: Vec<f64>,
    /// The stepper's per-robot inputs, refilled every tick.
    pub(super) robot_inputs: Vec<stepper::RobotIn>,
    /// Tracking -> CBF safety QP -> wheel saturation for the configured robots (slot order).
    pub(super) stepper: stepper::Stepper,
    /// operator-API state (api.rs)
    pub(super) api: api::ApiState,
    /// process-wide metrics (`/metrics`), shared lock-free with the API.
    pub(super) metrics: std::sync::Arc<crate::obs::StationMetrics>,
    /// The camera's annotated view, and whether the camera is stalled (camera.rs).
    pub(super) camera_view: super::camera::view::CameraView,
    pub(super) camera_stalled: bool,
    /// Whether the camera observes each robot, and the tick held for unobserved ones.
    pub(super) observed: observed::Watch,
    /// A fault injected by a test (faults.rs), applied to the next tick.
    pub(super) fault: Option<super::faults::Fault>,
    /// When the previous tick fired (missed-tick count, timings.csv interval).
    pub(super) last_fired: Option<Instant>,
    pub(super) recording_error: Option<String>,
    pub(super) interrupted: Option<String>,
    /// The robot whose motors are being calibrated (calibration.rs); no trial starts meanwhile.
    pub(super) calibrating: Option<u16>,
    /// Figures over the running trial for its summary (reset when a trial begins).
    pub(super) run: RunFigures,
}

/// What a trial's summary needs beyond its status: wall time, E and KL extremes, compute.
#[derive(Debug, Default)]
pub(super) struct RunFigures {
    pub(super) started: Option<Instant>,
    pub(super) extremes: crate::recording::Extremes,
    pub(super) compute_us: Vec<f64>,
    /// The trial ran its full time.
    pub(super) completed: bool,
}

/// Running totals over a trial.
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct Counters {
    pub(super) rx_errors: u64,
    pub(super) rejected_unknown: u64,
    pub(super) rejected_other: u64,
    pub(super) replaced: u64,
    pub(super) dropped_ticks: u64,
    /// Robot commands the safety QP changed.
    pub(super) safety_clamps: u64,
    /// Robot commands the safety layer replaced by a stop (QP fallback).
    pub(super) safety_stops: u64,
    /// Ticks on which the QP fell back to stopping robots.
    pub(super) qp_fallback_ticks: u64,
    pub(super) min_dist: f64,
    pub(super) outside: u64,
    pub(super) track_err_sum: f64,
    pub(super) track_err_n: u64,
    pub(super) ack_timeouts: u64,
    pub(super) camera_stalls: u64,
    pub(super) missed_ticks: u64,
}

impl Trial {
    /// Builds the actor tree for `cfg` inside the current actix system. The controller gets
    /// its own thread. `world` is the simulated robots' ground truth the camera observes.
    pub fn build(cfg: Config, world: SimWorld) -> Result<Addr<Trial>, LifecycleError> {
        let robot_cfg = cfg.validate_for_station()?;
        let robot_ctl = RobotController::new(robot_cfg, cfg.robots.ids.len())
            .map_err(|e| LifecycleError::Setup(e.to_string()))?;
        let controller = ControllerHandle::start(&cfg, cfg.agents.count)
            .map_err(|e| LifecycleError::Setup(e.to_string()))?;
        let arena = ArenaMap::new(&cfg.arena);
        let time_unit_s = 1.0 / (cfg.sim.dt * cfg.station.tick_hz);
        let grid = Grid::new(2, cfg.grid.mesh);
        let k = cfg.robots.ids.len();
        let n_virtual = cfg.agents.count - k;
        let mut positions: Vec<f64> = super::initial_virtual(&cfg, n_virtual);
        let poses = initial_robot_poses(&cfg);
        let mut slots = Vec::new();
        let mut ids = cfg.robots.ids.clone();
        ids.sort_unstable();
        for (i, id) in ids.iter().enumerate() {
            let p = poses.get(&{ *id }).copied().unwrap_or_default();
            let q = arena.to_core([p.x, p.y]);
            positions.extend_from_slice(&q);
            slots.push(Slot {
                id: *id,
                ref_index: n_virtual + i,
                estimate: None,
                tracking_error_m: 0.0,
                active: false,
                connects: 0,
                losses: 0,
                last_pose: p,
            });
        }
        let swarm = VirtualSwarm::new(
            positions.clone(),
            super::arena::core_kernel(&cfg.kernel),
            cfg.sim.interaction,
            grid,
            cfg.sim.dt,
            Dynamics::SingleIntegrator,
        )
        .start();
        let wait = if cfg.station.mode == ClockMode::Lockstep {
            Duration::from_millis(cfg.station.ack_timeout_ms)
        } else {
            Duration::ZERO
        };
        // simulated tracker or vision camera per camera.source
        let camera_view = super::camera::view::CameraView::for_config(&cfg);
        let (events, camera_events) = super::camera::events::channel();
        let hooks = super::camera::events::CameraHooks {
            events,
            view: camera_view.clone(),
        };
        let camera = super::camera::source::start_camera(&cfg, world, wait, time_unit_s, hooks)?;
        let estimator = Estimator::new(cfg.camera.clone(), time_unit_s);
        let max_ticks = cfg.ticks() as u64;
        let metrics = std::sync::Arc::new(crate::obs::StationMetrics::default());
        Ok(Trial::create(move |ctx| {
            ctx.add_stream(camera_events); // stalls and recoveries (camera.rs)
            let clock = Clock::new(
                cfg.station.mode,
                cfg.station.tick_hz,
                cfg.sim.dt,
                ctx.address().recipient(),
            )
            .with_realtime(cfg.station.realtime.clone())
            .with_metrics(metrics.clone()) // overruns into /metrics
            .with_time_up(ctx.address().recipient())
            .start();
            Trial {
                arena,
                time_unit_s,
                state: Lifecycle::Idle,
                clock,
                camera,
                estimator,
                controller,
                compute: Compute::default(),
                writes: Default::default(),
                swarm,
                recorder: None,
                links: BTreeMap::new(),
                slots,
                n_virtual,
                positions,
                tick: 0,
                t: 0.0,
                max_ticks,
                in_flight: None,
                ack_wait: None,
                pending_ack: None,
                expect: BTreeMap::new(),
                last: ControlOutput::default(),
                counters: Counters {
                    min_dist: f64::INFINITY,
                    ..Counters::default()
                },
                waiters: Vec::new(),
                out_dir: None,
                error: None,
                latencies: Vec::with_capacity((max_ticks as usize).min(1 << 20) + 1),
                robot_inputs: Vec::with_capacity(k),
                stepper: stepper::Stepper::new(robot_ctl),
                api: api::ApiState::default(),
                metrics,
                camera_view,
                camera_stalled: false,
                observed: observed::Watch::new(&cfg),
                fault: None,
                last_fired: None,
                recording_error: None,
                interrupted: None,
                calibrating: None,
                run: RunFigures::default(),
                cfg,
            }
        }))
    }

    pub(super) fn event(&self, kind: &str, detail: serde_json::Value, deterministic: bool) {
        if let Some(r) = &self.recorder {
            r.do_send(RecordEvent {
                tick: self.tick,
                kind: kind.into(),
                detail,
                deterministic,
            });
        }
    }

    pub(super) fn finish(&mut self, state: Lifecycle, ctx: &mut Context<Self>) {
        if matches!(self.state, Lifecycle::Stopped | Lifecycle::Failed) {
            return;
        }
        self.state = state;
        self.clock.do_send(StopClock);
        for l in self.links.values() {
            l.addr.stop();
        }
        let detail = serde_json::json!({"ebar_pct": self.last.ebar_pct, "error": self.error});
        if state == Lifecycle::Failed {
            self.metrics.trials_failed.inc();
            tracing::error!(trial = %self.cfg.name, tick = self.tick, error = ?self.error, "trial failed");
        } else {
            self.metrics.trials_stopped.inc();
            tracing::info!(trial = %self.cfg.name, tick = self.tick, ebar_pct = self.last.ebar_pct, "trial stopped");
        }
        self.event(
            if state == Lifecycle::Failed {
                "failed"
            } else {
                "stop"
            },
            detail,
            true,
        );
        if let Some(r) = self.recorder.take() {
            r.do_send(CloseRecording);
        }
        let st = self.status();
        if let Some(dir) = &self.out_dir {
            let _ = crate::recording::RecordingWriter::write_summary(dir, &self.summary_json());
        }
        self.api_finished(); // operator API: summary extras, plots
        for w in self.waiters.drain(..) {
            let _ = w.send(st.clone());
        }
        let _ = ctx;
    }

    pub(super) fn fail(&mut self, e: String, ctx: &mut Context<Self>) {
        self.error = Some(e);
        self.finish(Lifecycle::Failed, ctx);
    }
}

impl Actor for Trial {
    type Context = Context<Self>;
}

impl Trial {
    pub(super) fn all_connected(&self) -> bool {
        self.slots.iter().all(|s| self.links.contains_key(&s.id))
    }

    pub(super) fn begin(&mut self) {
        self.state = Lifecycle::Running;
        self.last_fired = None;
        self.run = RunFigures {
            started: Some(Instant::now()),
            ..RunFigures::default()
        };
        // tracks of the previous trial (its later times) would make the estimator predict
        // robots kilometres away at this trial's first ticks
        self.estimator = Estimator::new(self.cfg.camera.clone(), self.time_unit_s);
        self.observed = observed::Watch::new(&self.cfg);
        let ids: Vec<u16> = self.links.keys().copied().collect();
        self.metrics.trials_started.inc();
        tracing::info!(trial = %self.cfg.name, ticks = self.max_ticks, robots_connected = ?ids, "trial started");
        self.event("start", serde_json::json!({"name": self.cfg.name, "robots": self.slots.iter().map(|s| s.id).collect::<Vec<_>>(), "ticks": self.max_ticks}), true);
        self.event(
            "robots_at_start",
            serde_json::json!({"connected": ids}),
            false,
        );
        self.clock.do_send(StartClock {
            max_ticks: Some(self.max_ticks),
        });
    }
}

impl Handler<BeginTrial> for Trial {
    type Result = Result<PathBuf, LifecycleError>;
    fn handle(&mut self, msg: BeginTrial, ctx: &mut Context<Self>) -> Self::Result {
        if self.state != Lifecycle::Idle {
            return Err(LifecycleError::State(format!("trial is {:?}", self.state)));
        }
        if let Some(id) = self.calibrating {
            return Err(LifecycleError::State(format!(
                "the motors of robot {id} are being calibrated"
            )));
        }
        let dir = msg.out_dir.unwrap_or_else(|| {
            let stamp = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_millis())
                .unwrap_or(0);
            PathBuf::from(&self.cfg.station.data_root).join(format!("{}-{stamp}", self.cfg.name))
        });
        if self.cfg.recording.enabled {
            let rec = Recorder::create(
                dir.clone(),
                &self.cfg.to_toml(),
                self.cfg.recording.positions_every,
            )
            .map_err(|e| LifecycleError::Io {
                path: dir.clone(),
                reason: e.to_string(),
            })?
            .reporting_to(ctx.address().recipient());
            self.recorder = Some(rec.start());
        }
        self.out_dir = Some(dir.clone());
        self.state = Lifecycle::Starting;
        let deadline = Instant::now() + Duration::from_secs_f64(self.cfg.station.connect_timeout_s);
        ctx.run_interval(Duration::from_millis(10), move |act, ctx| {
            if act.state != Lifecycle::Starting {
                return;
            }
            if act.all_connected() || Instant::now() >= deadline {
                act.begin();
            }
            let _ = ctx;
        });
        Ok(dir)
    }
}

impl Handler<RecordingFailed> for Trial {
    type Result = ();
    fn handle(&mut self, m: RecordingFailed, _: &mut Context<Self>) {
        // the recorder reports its first failure once; the trial goes on without it
        if self.recording_error.is_none() {
            tracing::error!(error = %m.error, "station: recording failed, the trial goes on");
            self.recording_error = Some(m.error);
        }
    }
}

impl Handler<TimeUp> for Trial {
    type Result = ();
    fn handle(&mut self, m: TimeUp, ctx: &mut Context<Self>) {
        // the last periods were skipped: the trial's time is up all the same
        if self.state == Lifecycle::Running && self.in_flight.is_none() {
            self.t = m.periods as f64 * self.cfg.sim.dt;
            self.run.completed = true;
            self.finish(Lifecycle::Stopped, ctx);
        }
    }
}

impl Handler<StopTrial> for Trial {
    type Result = ();
    fn handle(&mut self, _: StopTrial, ctx: &mut Context<Self>) {
        self.finish(Lifecycle::Stopped, ctx);
    }
}

impl Handler<GetStatus> for Trial {
    type Result = MessageResult<GetStatus>;
    fn handle(&mut self, _: GetStatus, _: &mut Context<Self>) -> Self::Result {
        MessageResult(self.status())
    }
}

impl Handler<WaitFinished> for Trial {
    type Result = ResponseFuture<TrialStatus>;
    fn handle(&mut self, _: WaitFinished, _: &mut Context<Self>) -> Self::Result {
        let st = self.status();
        if matches!(self.state, Lifecycle::Stopped | Lifecycle::Failed) {
            return Box::pin(async move { st });
        }
        let (tx, rx) = oneshot::channel();
        self.waiters.push(tx);
        Box::pin(async move { rx.await.unwrap_or(st) })
    }
}
