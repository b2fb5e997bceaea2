//! Trial actor (supervisor): its messages, state and lifecycle (idle, starting, running,
//! stopped, failed) and the live parameters. The per-tick pipeline is in `trial_tick`, the
//! robot roster and link bookkeeping in `trial_robots`; every actor stays reachable by `Addr`
//! and the fields are `pub(super)` so other `station` files can add `Handler`s for `Trial`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use actix::prelude::*;
use tokio::sync::oneshot;

use super::arena::Arena;
use super::camera::{Capture, SimWorld}; // integ-vision: camera source chosen by config
use super::clock::{Clock, StartClock, StopClock};
use super::controller::{
    start_controller, ControlOutput, ControllerActor, SetControlParams, SetDesiredSpec,
};
use super::estimator::{Estimator, TrackStatus};
use super::recorder::{CloseRecording, RecordEvent, Recorder, RecordingFailed};
use super::robot_link::SendStop;
use super::swarm::{Dynamics, VirtualSwarm};
use super::trial_robots::{LinkEntry, Slot};
use super::{initial_robot_poses, StationError};
use crate::config::{ClockMode, Config};
use crate::continuum::{ControlParams, DesiredSpec, Grid};
use crate::robotics::{Pose, RobotController};

// operator-API hooks (issue 6): handlers and the per-tick frame live in trial_api.rs
#[path = "trial_api.rs"]
pub mod api;

/// Lifecycle of a trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialState {
    Idle,
    /// Waiting for the configured robots to connect.
    Starting,
    Running,
    Stopped,
    Failed,
}

/// Start the trial; its recording goes to `out_dir` (or under `station.data_root`).
#[derive(Debug, Clone, Message)]
#[rtype(result = "Result<PathBuf, StationError>")]
pub struct StartTrial {
    pub out_dir: Option<PathBuf>,
}

/// Stop the running trial (robots are commanded to stop).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct StopTrial;

/// Change the live control parameters; they apply from the next tick (logged with it).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<(), StationError>")]
pub struct SetParams(pub ControlParams);

/// Change the desired density; applies from the next tick (logged with it).
#[derive(Debug, Clone, Message)]
#[rtype(result = "Result<(), StationError>")]
pub struct SetDesired(pub DesiredSpec);

/// Ask for the trial's status.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "TrialStatus")]
pub struct GetStatus;

/// Resolves when the trial has stopped or failed.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "TrialStatus")]
pub struct WaitFinished;

/// Per-robot status.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RobotStatus {
    pub robot_id: u16,
    pub connected: bool,
    pub conn_id: Option<u64>,
    /// Firmware version from the robot's `hello`, while connected.
    pub firmware: Option<String>,
    pub track: Option<TrackStatus>,
    pub pose: Option<Pose>,
    pub tracking_error_m: f64,
    pub rtt_us: Option<f64>,
    pub telemetry: u64,
    pub last_ack: u32,
    pub connects: u32,
    /// Times the robot left the swarm (disconnected or lost; its reference went virtual).
    pub losses: u32,
}

/// Status of the trial (also its summary when it finished).
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrialStatus {
    pub name: String,
    pub state: TrialState,
    pub tick: u64,
    pub t: f64,
    pub ebar_pct: f64,
    pub l2_error_sq: f64,
    pub kl: f64,
    pub robots: Vec<RobotStatus>,
    /// Lines from robots rejected (malformed, oversized, out of order).
    pub rx_errors: u64,
    pub rejected_unknown: u64,
    pub rejected_other: u64,
    pub replaced: u64,
    /// Ticks the pipeline skipped because the previous one was still in flight.
    pub dropped_ticks: u64,
    /// Drive commands changed by the safety QP.
    pub safety_clamps: u64,
    /// Drive commands replaced by a stop because the safety QP fell back (infeasible/failed).
    pub safety_stops: u64,
    /// Ticks on which the safety QP fell back to stopping robots.
    pub qp_fallback_ticks: u64,
    pub min_robot_distance_m: f64,
    pub robot_ticks_outside_arena: u64,
    pub mean_tracking_error_m: f64,
    pub lockstep_ack_timeouts: u64,
    /// Camera stalls during the trial, and whether one is going on.
    pub camera_stalls: u64,
    pub camera_stalled: bool,
    pub tick_latency_p99_us: f64,
    /// Real time: periods without a tick (a tick fired over half a period late or skipped).
    pub missed_ticks: u64,
    pub out_dir: Option<PathBuf>,
    pub error: Option<String>,
    /// The first recording write that failed (the trial went on without a recording).
    pub recording_error: Option<String>,
    /// The signal that interrupted the trial (SIGINT, SIGTERM), if one did.
    pub interrupted: Option<String>,
}

/// The trial supervisor.
#[derive(Debug)]
pub struct Trial {
    pub(super) cfg: Config,
    pub(super) arena: Arena,
    pub(super) time_unit_s: f64,
    pub(super) state: TrialState,
    pub(super) clock: Addr<Clock>,
    pub(super) camera: Recipient<Capture>, // integ-vision: any camera source
    pub(super) estimator: Addr<Estimator>,
    pub(super) controller: Addr<ControllerActor>,
    pub(super) _controller_arbiter: Arbiter,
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
    /// Tracking -> CBF safety QP -> wheel saturation for the configured robots (slot order).
    pub(super) robot_ctl: RobotController,
    /// operator-API state (trial_api.rs)
    pub(super) api: api::ApiState,
    /// h1: process-wide metrics (`/metrics`), shared lock-free with the API.
    pub(super) metrics: std::sync::Arc<crate::obs::StationMetrics>,
    /// The camera's annotated view, and whether the camera is stalled (trial_camera.rs).
    pub(super) camera_view: super::camera_view::CameraView,
    pub(super) camera_stalled: bool,
    /// A fault injected by a test (faults.rs), applied to the next tick.
    pub(super) fault: Option<super::faults::Fault>,
    /// When the previous tick fired (missed-tick count, timings.csv interval).
    pub(super) last_fired: Option<Instant>,
    pub(super) recording_error: Option<String>,
    pub(super) interrupted: Option<String>,
    /// The robot whose motors are being calibrated (calibration.rs); no trial starts meanwhile.
    pub(super) calibrating: Option<u16>,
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
    /// its own arbiter. `world` is the simulated robots' ground truth the camera observes.
    pub fn build(cfg: Config, world: SimWorld) -> Result<Addr<Trial>, StationError> {
        crate::config::station::validate_for_station(&cfg)?;
        let robot_cfg = crate::config::station::controller_config(&cfg)?;
        let robot_ctl = RobotController::new(robot_cfg, cfg.robots.ids.len())
            .map_err(|e| StationError::Setup(e.to_string()))?;
        let (controller, arbiter) = start_controller(&cfg).map_err(StationError::Setup)?;
        let arena = Arena::new(&cfg.arena);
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
        // integ-vision: simulated tracker or vision camera per camera.source
        let camera_view = super::camera_view::CameraView::for_config(&cfg);
        let (events, camera_events) = super::camera_events::channel();
        let hooks = super::camera_events::CameraHooks {
            events,
            view: camera_view.clone(),
        };
        let camera = super::camera::source::start_camera(&cfg, world, wait, time_unit_s, hooks)?;
        let estimator = Estimator::new(cfg.camera.clone(), time_unit_s).start();
        let max_ticks = cfg.ticks() as u64;
        let metrics = std::sync::Arc::new(crate::obs::StationMetrics::default()); // h1
        Ok(Trial::create(move |ctx| {
            ctx.add_stream(camera_events); // stalls and recoveries (trial_camera.rs)
            let clock = Clock::new(
                cfg.station.mode,
                cfg.station.tick_hz,
                cfg.sim.dt,
                ctx.address().recipient(),
            )
            .with_metrics(metrics.clone()) // h1: overruns into /metrics
            .start();
            Trial {
                arena,
                time_unit_s,
                state: TrialState::Idle,
                clock,
                camera,
                estimator,
                controller,
                _controller_arbiter: arbiter,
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
                latencies: Vec::new(),
                robot_ctl,
                api: api::ApiState::default(),
                metrics,
                camera_view,
                camera_stalled: false,
                fault: None,
                last_fired: None,
                recording_error: None,
                interrupted: None,
                calibrating: None,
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

    pub(super) fn status(&self) -> TrialStatus {
        let mut lat = self.latencies.clone();
        lat.sort_by(f64::total_cmp);
        let p99 = if lat.is_empty() {
            0.0
        } else {
            lat[((lat.len() - 1) as f64 * 0.99).round() as usize]
        };
        TrialStatus {
            name: self.cfg.name.clone(),
            state: self.state,
            tick: self.tick,
            t: self.t,
            ebar_pct: self.last.ebar_pct,
            l2_error_sq: self.last.l2_error_sq,
            kl: self.last.kl,
            robots: self
                .slots
                .iter()
                .map(|s| {
                    let l = self.links.get(&s.id);
                    RobotStatus {
                        robot_id: s.id,
                        connected: l.is_some(),
                        conn_id: l.map(|l| l.conn_id),
                        firmware: l.map(|l| l.hello.firmware.as_str().to_string()),
                        track: s.estimate.map(|e| e.status),
                        pose: s.estimate.map(|e| e.pose),
                        tracking_error_m: s.tracking_error_m,
                        rtt_us: l.and_then(|l| l.rtt_us),
                        telemetry: l.map(|l| l.telemetry).unwrap_or(0),
                        last_ack: l.map(|l| l.last_ack).unwrap_or(0),
                        connects: s.connects,
                        losses: s.losses,
                    }
                })
                .collect(),
            rx_errors: self.counters.rx_errors,
            rejected_unknown: self.counters.rejected_unknown,
            rejected_other: self.counters.rejected_other,
            replaced: self.counters.replaced,
            dropped_ticks: self.counters.dropped_ticks,
            safety_clamps: self.counters.safety_clamps,
            safety_stops: self.counters.safety_stops,
            qp_fallback_ticks: self.counters.qp_fallback_ticks,
            min_robot_distance_m: if self.counters.min_dist.is_finite() {
                self.counters.min_dist
            } else {
                0.0
            },
            robot_ticks_outside_arena: self.counters.outside,
            mean_tracking_error_m: if self.counters.track_err_n > 0 {
                self.counters.track_err_sum / self.counters.track_err_n as f64
            } else {
                0.0
            },
            lockstep_ack_timeouts: self.counters.ack_timeouts,
            camera_stalls: self.counters.camera_stalls,
            camera_stalled: self.camera_stalled,
            tick_latency_p99_us: p99,
            missed_ticks: self.counters.missed_ticks,
            out_dir: self.out_dir.clone(),
            error: self.error.clone(),
            recording_error: self.recording_error.clone(),
            interrupted: self.interrupted.clone(),
        }
    }

    pub(super) fn finish(&mut self, state: TrialState, ctx: &mut Context<Self>) {
        if matches!(self.state, TrialState::Stopped | TrialState::Failed) {
            return;
        }
        self.state = state;
        self.clock.do_send(StopClock);
        for l in self.links.values() {
            l.addr.do_send(SendStop);
        }
        let detail = serde_json::json!({"ebar_pct": self.last.ebar_pct, "error": self.error});
        if state == TrialState::Failed {
            self.metrics.trials_failed.inc(); // h1
            tracing::error!(trial = %self.cfg.name, tick = self.tick, error = ?self.error, "trial failed");
        } else {
            self.metrics.trials_stopped.inc(); // h1
            tracing::info!(trial = %self.cfg.name, tick = self.tick, ebar_pct = self.last.ebar_pct, "trial stopped");
        }
        self.event(
            if state == TrialState::Failed {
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
            let _ = std::fs::write(
                dir.join("summary.json"),
                serde_json::to_string_pretty(&st).unwrap_or_default(),
            );
        }
        self.api_finished(); // trial_api hook: summary extras, plots
        for w in self.waiters.drain(..) {
            let _ = w.send(st.clone());
        }
        let _ = ctx;
    }

    pub(super) fn fail(&mut self, e: String, ctx: &mut Context<Self>) {
        self.error = Some(e);
        self.finish(TrialState::Failed, ctx);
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
        self.state = TrialState::Running;
        self.last_fired = None;
        let ids: Vec<u16> = self.links.keys().copied().collect();
        self.metrics.trials_started.inc(); // h1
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

impl Handler<StartTrial> for Trial {
    type Result = Result<PathBuf, StationError>;
    fn handle(&mut self, msg: StartTrial, ctx: &mut Context<Self>) -> Self::Result {
        if self.state != TrialState::Idle {
            return Err(StationError::State(format!("trial is {:?}", self.state)));
        }
        if let Some(id) = self.calibrating {
            return Err(StationError::State(format!(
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
            .map_err(|e| StationError::Io {
                path: dir.clone(),
                reason: e.to_string(),
            })?
            .reporting_to(ctx.address().recipient());
            self.recorder = Some(rec.start());
        }
        self.out_dir = Some(dir.clone());
        self.state = TrialState::Starting;
        let deadline = Instant::now() + Duration::from_secs_f64(self.cfg.station.connect_timeout_s);
        ctx.run_interval(Duration::from_millis(10), move |act, ctx| {
            if act.state != TrialState::Starting {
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

impl Handler<StopTrial> for Trial {
    type Result = ();
    fn handle(&mut self, _: StopTrial, ctx: &mut Context<Self>) {
        self.finish(TrialState::Stopped, ctx);
    }
}

impl Handler<SetParams> for Trial {
    type Result = Result<(), StationError>;
    fn handle(&mut self, msg: SetParams, _: &mut Context<Self>) -> Self::Result {
        crate::config::validate_control("control", &msg.0)?;
        self.cfg.control = msg.0;
        self.controller.do_send(SetControlParams(msg.0));
        let at = if self.in_flight.is_some() {
            self.tick + 1
        } else {
            self.tick
        };
        if let Some(r) = &self.recorder {
            r.do_send(RecordEvent {
                tick: at,
                kind: "set_params".into(),
                detail: serde_json::to_value(msg.0).unwrap_or_default(),
                deterministic: true,
            });
        }
        Ok(())
    }
}

impl Handler<SetDesired> for Trial {
    type Result = ResponseActFuture<Self, Result<(), StationError>>;
    fn handle(&mut self, msg: SetDesired, _: &mut Context<Self>) -> Self::Result {
        let controller = self.controller.clone();
        let spec = msg.0.clone();
        Box::pin(
            async move { controller.send(SetDesiredSpec(spec)).await }
                .into_actor(self)
                .map(move |res, act, _| {
                    match res {
                        Ok(Ok(())) => {}
                        Ok(Err(e)) => return Err(StationError::Invalid(e)),
                        Err(e) => return Err(StationError::Mailbox(e.to_string())),
                    }
                    act.cfg.desired = msg.0.clone();
                    let at = if act.in_flight.is_some() {
                        act.tick + 1
                    } else {
                        act.tick
                    };
                    if let Some(r) = &act.recorder {
                        r.do_send(RecordEvent {
                            tick: at,
                            kind: "set_desired".into(),
                            detail: serde_json::to_value(&msg.0).unwrap_or_default(),
                            deterministic: true,
                        });
                    }
                    Ok(())
                }),
        )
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
        if matches!(self.state, TrialState::Stopped | TrialState::Failed) {
            return Box::pin(async move { st });
        }
        let (tx, rx) = oneshot::channel();
        self.waiters.push(tx);
        Box::pin(async move { rx.await.unwrap_or(st) })
    }
}
