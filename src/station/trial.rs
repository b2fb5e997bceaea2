//! Trial actor (supervisor): builds and wires the other actors, owns the lifecycle (idle,
//! running, stopped, failed), the live parameters and the robot roster, and runs the tick
//! pipeline: camera -> estimator -> controller -> tracking -> safety -> robot links ->
//! swarm -> recorder. Every actor stays reachable by `Addr` for the HTTP layer.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use actix::prelude::*;
use swarmlab_protocol::{Drive, Hello, RejectReason};
use tokio::sync::oneshot;

use super::arena::Arena;
use super::camera::{Capture, SimWorld}; // integ-vision: camera source chosen by config
use super::clock::{Clock, StartClock, StopClock, Tick, TickDone};
use super::controller::{
    start_controller, Compute, ControlOutput, ControllerActor, SetControlParams, SetDesiredSpec,
};
use super::estimator::{Detections, Estimator, RobotEstimate, TrackStatus};
use super::recorder::{
    CloseRecording, CommandRow, RecordEvent, RecordTelemetry, RecordTick, Recorder,
};
use super::robot_link::{
    LinkRejected, LinkRxError, Replaced, RobotConnected, RobotDisconnected, RobotLink,
    RobotTelemetry, SendDrive, SendStop,
};
use super::swarm::{Dynamics, Integrate, Leash, VirtualSwarm};
use super::tracking_glue::{safety_filter, saturate_wheels, track, Pose, WheelGeometry};
use super::{initial_robot_poses, StationError};
use crate::config::{ClockMode, Config};
use crate::continuum::{ControlParams, DesiredSpec, Grid};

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
    pub track: Option<TrackStatus>,
    pub pose: Option<Pose>,
    pub tracking_error_m: f64,
    pub rtt_us: Option<f64>,
    pub telemetry: u64,
    pub last_ack: u32,
    pub connects: u32,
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
    /// Drive commands clamped by the safety layer.
    pub safety_clamps: u64,
    pub min_robot_distance_m: f64,
    pub robot_ticks_outside_arena: u64,
    pub mean_tracking_error_m: f64,
    pub lockstep_ack_timeouts: u64,
    pub tick_latency_p99_us: f64,
    pub out_dir: Option<PathBuf>,
    pub error: Option<String>,
}

#[derive(Debug)]
struct LinkEntry {
    conn_id: u64,
    addr: Addr<RobotLink>,
    hello: Hello,
    rtt_us: Option<f64>,
    telemetry: u64,
    last_ack: u32,
}

#[derive(Debug, Clone)]
struct Slot {
    id: u16,
    ref_index: usize,
    estimate: Option<RobotEstimate>,
    tracking_error_m: f64,
    /// Robot is part of the swarm (connected and tracked); false: its reference is virtual.
    active: bool,
    connects: u32,
}

/// The trial supervisor.
#[derive(Debug)]
pub struct Trial {
    cfg: Config,
    arena: Arena,
    time_unit_s: f64,
    dt_s: f64,
    state: TrialState,
    clock: Addr<Clock>,
    camera: Recipient<Capture>, // integ-vision: any camera source
    estimator: Addr<Estimator>,
    controller: Addr<ControllerActor>,
    _controller_arbiter: Arbiter,
    swarm: Addr<VirtualSwarm>,
    recorder: Option<Addr<Recorder>>,
    links: BTreeMap<u16, LinkEntry>,
    slots: Vec<Slot>,
    n_virtual: usize,
    positions: Vec<f64>,
    tick: u64,
    t: f64,
    max_ticks: u64,
    in_flight: Option<u64>,
    ack_wait: Option<(BTreeSet<u16>, u32, oneshot::Sender<()>)>,
    pending_ack: Option<oneshot::Receiver<()>>,
    expect: BTreeMap<u16, u32>,
    last: ControlOutput,
    counters: Counters,
    waiters: Vec<oneshot::Sender<TrialStatus>>,
    out_dir: Option<PathBuf>,
    error: Option<String>,
    latencies: Vec<f64>,
}

#[derive(Debug, Default, Clone, Copy)]
struct Counters {
    rx_errors: u64,
    rejected_unknown: u64,
    rejected_other: u64,
    replaced: u64,
    dropped_ticks: u64,
    safety_clamps: u64,
    min_dist: f64,
    outside: u64,
    track_err_sum: f64,
    track_err_n: u64,
    ack_timeouts: u64,
}

impl Trial {
    /// Builds the actor tree for `cfg` inside the current actix system. The controller gets
    /// its own arbiter. `world` is the simulated robots' ground truth the camera observes.
    pub fn build(cfg: Config, world: SimWorld) -> Result<Addr<Trial>, StationError> {
        crate::config::station::validate_for_station(&cfg)?;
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
        let camera = super::camera::start_camera(&cfg, world, wait, time_unit_s)?;
        let estimator = Estimator::new(cfg.camera.clone(), time_unit_s).start();
        let max_ticks = cfg.ticks() as u64;
        Ok(Trial::create(move |ctx| {
            let clock = Clock::new(
                cfg.station.mode,
                cfg.station.tick_hz,
                cfg.sim.dt,
                ctx.address().recipient(),
            )
            .start();
            Trial {
                arena,
                time_unit_s,
                dt_s: 1.0 / cfg.station.tick_hz,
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
                cfg,
            }
        }))
    }

    fn event(&self, kind: &str, detail: serde_json::Value, deterministic: bool) {
        if let Some(r) = &self.recorder {
            r.do_send(RecordEvent {
                tick: self.tick,
                kind: kind.into(),
                detail,
                deterministic,
            });
        }
    }

    fn status(&self) -> TrialStatus {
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
                        track: s.estimate.map(|e| e.status),
                        pose: s.estimate.map(|e| e.pose),
                        tracking_error_m: s.tracking_error_m,
                        rtt_us: l.and_then(|l| l.rtt_us),
                        telemetry: l.map(|l| l.telemetry).unwrap_or(0),
                        last_ack: l.map(|l| l.last_ack).unwrap_or(0),
                        connects: s.connects,
                    }
                })
                .collect(),
            rx_errors: self.counters.rx_errors,
            rejected_unknown: self.counters.rejected_unknown,
            rejected_other: self.counters.rejected_other,
            replaced: self.counters.replaced,
            dropped_ticks: self.counters.dropped_ticks,
            safety_clamps: self.counters.safety_clamps,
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
            tick_latency_p99_us: p99,
            out_dir: self.out_dir.clone(),
            error: self.error.clone(),
        }
    }

    fn finish(&mut self, state: TrialState, ctx: &mut Context<Self>) {
        if matches!(self.state, TrialState::Stopped | TrialState::Failed) {
            return;
        }
        self.state = state;
        self.clock.do_send(StopClock);
        for l in self.links.values() {
            l.addr.do_send(SendStop);
        }
        let detail = serde_json::json!({"ebar_pct": self.last.ebar_pct, "error": self.error});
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
        for w in self.waiters.drain(..) {
            let _ = w.send(st.clone());
        }
        let _ = ctx;
    }

    fn fail(&mut self, e: String, ctx: &mut Context<Self>) {
        self.error = Some(e);
        self.finish(TrialState::Failed, ctx);
    }

    /// Stage 2: density and sample positions for the controller.
    fn plan_compute(&mut self, seq: u64, t: f64, estimates: Vec<RobotEstimate>) -> Compute {
        let by_id: BTreeMap<u16, RobotEstimate> =
            estimates.into_iter().map(|e| (e.robot_id, e)).collect();
        let mut density = self.positions[..2 * self.n_virtual].to_vec();
        for i in 0..self.slots.len() {
            let id = self.slots[i].id;
            let est = by_id.get(&id).copied();
            let was = self.slots[i].active;
            let connected = self.links.contains_key(&id);
            let active = connected && est.is_some_and(|e| e.status != TrackStatus::Lost);
            self.slots[i].estimate = est;
            self.slots[i].active = active;
            if was != active && self.state == TrialState::Running && seq > 0 {
                let kind = if active { "robot_found" } else { "robot_lost" };
                self.event(
                    kind,
                    serde_json::json!({"robot": id, "connected": connected}),
                    true,
                );
            }
            let r = self.slots[i].ref_index;
            match est.filter(|_| active) {
                Some(e) => density.extend_from_slice(&self.arena.to_core([e.pose.x, e.pose.y])),
                None => density.extend_from_slice(&self.positions[2 * r..2 * r + 2]),
            }
        }
        Compute {
            seq,
            t,
            density_positions: density,
            sample_positions: self.positions.clone(),
        }
    }

    /// Stage 3: robot commands, then the swarm step's message.
    fn drive_robots(
        &mut self,
        seq: u64,
        fired_at: Instant,
        out: &ControlOutput,
    ) -> (Integrate, Vec<CommandRow>, f64) {
        let geometry = |h: &Hello| WheelGeometry {
            wheel_radius_m: f64::from(h.wheel_radius_m),
            axle_length_m: f64::from(h.axle_length_m),
            max_wheel_speed_rad_s: f64::from(h.max_wheel_speed_rad_s)
                .min(self.cfg.robots.max_wheel_speed_rad_s),
        };
        let core_per_m = std::f64::consts::FRAC_PI_2 / (self.arena.width_m / 2.0);
        let mut poses = Vec::new();
        let mut cmds = Vec::new();
        let mut who = Vec::new();
        let mut leash = Vec::new();
        for s in self.slots.iter_mut() {
            let Some(e) = s.estimate.filter(|_| s.active) else {
                continue;
            };
            let r = s.ref_index;
            let ref_m = self
                .arena
                .to_m([self.positions[2 * r], self.positions[2 * r + 1]]);
            let u = [
                out.control.get(2 * r).copied().unwrap_or(0.0),
                out.control.get(2 * r + 1).copied().unwrap_or(0.0),
            ];
            let ref_vel = self.arena.vel_to_m_s(u, self.time_unit_s);
            let cmd = track(e.pose, ref_m, ref_vel, &self.cfg.tracking);
            let b = self.cfg.tracking.b_m;
            let bp = [
                e.pose.x + b * e.pose.theta.cos(),
                e.pose.y + b * e.pose.theta.sin(),
            ];
            s.tracking_error_m = ((bp[0] - ref_m[0]).powi(2) + (bp[1] - ref_m[1]).powi(2)).sqrt();
            self.counters.track_err_sum += s.tracking_error_m;
            self.counters.track_err_n += 1;
            let c = self.arena.to_core(bp);
            leash.push(Leash {
                index: r,
                centre: c,
                radius: self.cfg.tracking.leash_m * core_per_m,
            });
            poses.push(e.pose);
            cmds.push(cmd);
            who.push(s.id);
        }
        // safety: distances and arena, measured on the estimates
        for i in 0..poses.len() {
            if !self.arena.contains([poses[i].x, poses[i].y], 0.0) {
                self.counters.outside += 1;
            }
            for j in i + 1..poses.len() {
                let d =
                    ((poses[i].x - poses[j].x).powi(2) + (poses[i].y - poses[j].y).powi(2)).sqrt();
                self.counters.min_dist = self.counters.min_dist.min(d);
            }
        }
        let before = cmds.clone();
        let rep = safety_filter(&poses, &mut cmds, &self.arena, &self.cfg.safety, self.dt_s);
        self.counters.safety_clamps += rep.clamped as u64;
        let dseq = (seq + 1) as u32;
        let mut rows = Vec::new();
        let mut waiting = BTreeSet::new();
        for (k, id) in who.iter().enumerate() {
            let Some(link) = self.links.get(id) else {
                continue;
            };
            let (wheels, v, w) = saturate_wheels(cmds[k].0, cmds[k].1, &geometry(&link.hello));
            link.addr.do_send(SendDrive(Drive {
                seq: dseq,
                v_m_s: v as f32,
                omega_rad_s: w as f32,
                wheel_rad_s: [wheels[0] as f32, wheels[1] as f32],
            }));
            waiting.insert(*id);
            let err = self
                .slots
                .iter()
                .find(|s| s.id == *id)
                .map(|s| s.tracking_error_m)
                .unwrap_or(0.0);
            rows.push(CommandRow {
                robot_id: *id,
                v,
                omega: w,
                wheels,
                tracking_error_m: err,
                clamped: before[k] != cmds[k],
            });
        }
        // connected robots without an estimate are told to stop
        for s in &self.slots {
            if !s.active {
                if let Some(l) = self.links.get(&s.id) {
                    l.addr.do_send(SendStop);
                }
            }
        }
        let latency = fired_at.elapsed().as_secs_f64() * 1e6;
        self.latencies.push(latency);
        if self.cfg.station.mode == ClockMode::Lockstep && !waiting.is_empty() {
            let (tx, rx) = oneshot::channel();
            self.ack_wait = Some((waiting, dseq, tx));
            self.pending_ack = Some(rx);
        }
        (
            Integrate {
                seq,
                control: out.control.clone(),
                leash,
            },
            rows,
            latency,
        )
    }
}

impl Actor for Trial {
    type Context = Context<Self>;
}

impl Handler<Tick> for Trial {
    type Result = ();
    fn handle(&mut self, tick: Tick, ctx: &mut Context<Self>) {
        if self.state != TrialState::Running {
            self.clock.do_send(TickDone { seq: tick.seq });
            return;
        }
        if self.in_flight.is_some() {
            self.counters.dropped_ticks += 1;
            return;
        }
        self.in_flight = Some(tick.seq);
        self.tick = tick.seq;
        self.t = tick.t;
        let (seq, t, fired_at) = (tick.seq, tick.t, tick.fired_at);
        let camera = self.camera.clone();
        let estimator = self.estimator.clone();
        let expect = if self.cfg.station.mode == ClockMode::Lockstep {
            self.expect.clone()
        } else {
            BTreeMap::new()
        };
        let observe = async move {
            let items = camera.send(Capture { seq, t, expect }).await?;
            estimator.send(Detections { seq, t, items }).await
        };
        let fut = observe
            .into_actor(self)
            .then(move |res, act, _| {
                let controller = act.controller.clone();
                let msg = res.ok().map(|est| act.plan_compute(seq, t, est));
                async move {
                    match msg {
                        Some(m) => controller.send(m).await.map_err(|e| e.to_string()),
                        None => Err("camera or estimator unavailable".to_string()),
                    }
                }
                .into_actor(act)
            })
            .then(move |res, act, _| {
                let swarm = act.swarm.clone();
                let ack_timeout = Duration::from_millis(act.cfg.station.ack_timeout_ms);
                let planned = res.map(|out| {
                    let (integrate, rows, latency) = act.drive_robots(seq, fired_at, &out);
                    (out, integrate, rows, latency)
                });
                let ack = act.pending_ack.take();
                async move {
                    let (out, integrate, rows, latency) = planned?;
                    let positions = swarm.send(integrate).await.map_err(|e| e.to_string())?;
                    let acked = match ack {
                        Some(rx) => tokio::time::timeout(ack_timeout, rx)
                            .await
                            .map(|r| r.is_ok())
                            .unwrap_or(false),
                        None => true,
                    };
                    Ok::<_, String>((out, positions, rows, latency, acked))
                }
                .into_actor(act)
            })
            .map(move |res, act, ctx| {
                act.in_flight = None;
                act.ack_wait = None;
                match res {
                    Ok((out, positions, rows, latency, acked)) => {
                        if !acked {
                            act.counters.ack_timeouts += 1;
                        }
                        act.positions = positions;
                        act.record(seq, t, &out, rows, latency);
                        act.last = out;
                        if seq + 1 >= act.max_ticks {
                            act.tick = seq + 1;
                            act.finish(TrialState::Stopped, ctx);
                        }
                        act.clock.do_send(TickDone { seq });
                    }
                    Err(e) => act.fail(e, ctx),
                }
            });
        ctx.spawn(fut);
    }
}

impl Trial {
    fn record(
        &mut self,
        seq: u64,
        t: f64,
        out: &ControlOutput,
        commands: Vec<CommandRow>,
        latency_us: f64,
    ) {
        let Some(rec) = &self.recorder else { return };
        let mut positions = Vec::with_capacity(self.positions.len() / 2 + 2 * self.slots.len());
        if seq % self.cfg.recording.positions_every as u64 == 0 {
            for (i, p) in self
                .positions
                .chunks_exact(2)
                .enumerate()
                .take(self.n_virtual)
            {
                let m = self.arena.to_m([p[0], p[1]]);
                positions.push(("agent", i as u32, m[0], m[1]));
            }
            for s in &self.slots {
                let r = s.ref_index;
                let m = self
                    .arena
                    .to_m([self.positions[2 * r], self.positions[2 * r + 1]]);
                positions.push(("ref", u32::from(s.id), m[0], m[1]));
                if let Some(e) = s.estimate {
                    positions.push(("robot", u32::from(s.id), e.pose.x, e.pose.y));
                }
            }
        }
        let min_d = self.counters.min_dist;
        rec.do_send(RecordTick {
            seq,
            t,
            l2_error_sq: out.l2_error_sq,
            ebar_pct: out.ebar_pct,
            kl: out.kl,
            min_robot_distance_m: if min_d.is_finite() { min_d } else { -1.0 },
            positions,
            commands,
            compute_us: out.compute_us,
            latency_us,
        });
    }

    fn all_connected(&self) -> bool {
        self.slots.iter().all(|s| self.links.contains_key(&s.id))
    }

    fn begin(&mut self) {
        self.state = TrialState::Running;
        let ids: Vec<u16> = self.links.keys().copied().collect();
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
            })?;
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

impl Handler<RobotConnected> for Trial {
    type Result = ();
    fn handle(&mut self, m: RobotConnected, _: &mut Context<Self>) {
        if let Some(old) = self.links.remove(&m.robot_id) {
            old.addr.do_send(Replaced);
            self.counters.replaced += 1;
            eprintln!(
                "station: robot {} reconnected, connection {} replaces {}",
                m.robot_id, m.conn_id, old.conn_id
            );
            self.event(
                "robot_replaced",
                serde_json::json!({"robot": m.robot_id, "old": old.conn_id, "new": m.conn_id}),
                false,
            );
        }
        if let Some(s) = self.slots.iter_mut().find(|s| s.id == m.robot_id) {
            s.connects += 1;
        }
        self.event("robot_connected", serde_json::json!({"robot": m.robot_id, "conn": m.conn_id, "firmware": m.hello.firmware.as_str()}), false);
        self.links.insert(
            m.robot_id,
            LinkEntry {
                conn_id: m.conn_id,
                addr: m.link,
                hello: m.hello,
                rtt_us: None,
                telemetry: 0,
                last_ack: 0,
            },
        );
    }
}

impl Handler<RobotDisconnected> for Trial {
    type Result = ();
    fn handle(&mut self, m: RobotDisconnected, _: &mut Context<Self>) {
        if self
            .links
            .get(&m.robot_id)
            .is_some_and(|l| l.conn_id == m.conn_id)
        {
            self.links.remove(&m.robot_id);
            self.expect.remove(&m.robot_id);
            if let Some((set, _, _)) = self.ack_wait.as_mut() {
                set.remove(&m.robot_id);
                if set.is_empty() {
                    if let Some((_, _, tx)) = self.ack_wait.take() {
                        let _ = tx.send(());
                    }
                }
            }
            self.event(
                "robot_disconnected",
                serde_json::json!({"robot": m.robot_id, "conn": m.conn_id, "reason": m.reason}),
                false,
            );
        }
    }
}

impl Handler<RobotTelemetry> for Trial {
    type Result = ();
    fn handle(&mut self, m: RobotTelemetry, _: &mut Context<Self>) {
        let Some(l) = self
            .links
            .get_mut(&m.robot_id)
            .filter(|l| l.conn_id == m.conn_id)
        else {
            return;
        };
        l.telemetry += 1;
        l.last_ack = m.telemetry.ack_seq;
        l.rtt_us = m.rtt_us;
        if let Some(r) = &self.recorder {
            r.do_send(RecordTelemetry {
                tick: self.tick,
                robot_id: m.robot_id,
                telemetry: m.telemetry,
                rtt_us: m.rtt_us,
            });
        }
        let done = match self.ack_wait.as_mut() {
            Some((set, seq, _)) if m.telemetry.ack_seq >= *seq && set.contains(&m.robot_id) => {
                set.remove(&m.robot_id);
                self.expect.insert(m.robot_id, *seq);
                set.is_empty()
            }
            _ => false,
        };
        if done {
            if let Some((_, _, tx)) = self.ack_wait.take() {
                let _ = tx.send(());
            }
        }
    }
}

impl Handler<LinkRejected> for Trial {
    type Result = ();
    fn handle(&mut self, m: LinkRejected, _: &mut Context<Self>) {
        match m.reason {
            RejectReason::UnknownRobot => self.counters.rejected_unknown += 1,
            _ => self.counters.rejected_other += 1,
        }
        self.event(
            "robot_rejected",
            serde_json::json!({"robot": m.robot_id, "reason": format!("{:?}", m.reason)}),
            false,
        );
    }
}

impl Handler<LinkRxError> for Trial {
    type Result = ();
    fn handle(&mut self, m: LinkRxError, _: &mut Context<Self>) {
        self.counters.rx_errors += 1;
        if self.counters.rx_errors <= 20 {
            self.event(
                "rx_error",
                serde_json::json!({"robot": m.robot_id, "error": m.error}),
                false,
            );
        }
    }
}
