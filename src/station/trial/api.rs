//! Operator-API side of the [`Supervisor`]: preparing a new trial for a new
//! configuration, live changes applied at a tick boundary and acknowledged with that tick,
//! stop / e-stop / stop-one-robot / resume-one-robot, the status snapshot with the live
//! parameters and desired density, the scratch state a live change is checked against
//! (`station::live_check`), and the latest-wins per-tick frame.
//!
//! A child module of `trial`, so the handlers see the supervisor's state without widening its
//! fields; `frames` builds the per-tick frame, `prepare` readies a new trial, `interventions`
//! pauses and resumes. The tick calls the hooks [`Supervisor::api_tick_boundary`] and
//! [`Supervisor::api_publish`]; the trial's end calls [`Supervisor::api_finished`]. Holds and
//! the e-stop latch live in the supervisor's `safety::Latches`, which outlive the trial.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Instant;

use actix::prelude::*;
use tokio::sync::{oneshot, watch};

use super::{Lifecycle, StopTrial, Supervisor, TrialStatus};
use crate::config::params::LiveParams;
use crate::config::Config;
use crate::continuum::{Desired, DesiredSpec};
use crate::model::{
    Applied, DensityGrid, EstopReport, EstopState, Frame, StationError, TrialStopped,
};
use crate::recording::Event;
use crate::station::arena::core_bandwidth;
use crate::station::clock::GetClockStats;
use crate::station::live_check::LiveChange;
use crate::station::recorder::CloseRecording;

mod frames;
mod interventions;
mod prepare;
pub use interventions::{ApiPause, GetScratch, ResumeRobot};

/// Side of the downsampled density grid in frames.
pub const DENSITY_SIDE: usize = 50;
/// A density grid is refreshed every this many ticks.
pub const DENSITY_EVERY: u64 = 10;

type Reply = oneshot::Sender<Result<Applied, StationError>>;

/// A checked live change waiting for the next tick boundary, and who to answer.
#[derive(Debug)]
struct Pending {
    change: LiveChange,
    reply: Reply,
}

/// What the operator API keeps of one trial (part of its [`Run`](super::run::Run)).
#[derive(Debug, Default)]
pub struct ApiState {
    id: Option<String>,
    pending: Vec<Pending>,
    desired: Option<Desired>,
    /// The running desired specification (shared with every frame until it changes).
    desired_spec: Option<Arc<DesiredSpec>>,
    density: Option<Arc<DensityGrid>>,
    density_seq: u64,
    density_busy: bool,
    last_frame: Option<Instant>,
    rate_hz: f64,
    /// Paused: the tick the clock is waiting on (answered on resume or stop).
    paused: bool,
    parked_tick: Option<crate::station::clock::Tick>,
    series: (Vec<f64>, Vec<f64>, Vec<f64>),
}

impl ApiState {
    /// The API's state of trial `id` with `cfg`: its desired density, and its E/KL history
    /// reserved (one entry a tick, capped) so the tick does not reallocate it.
    pub(super) fn for_trial(cfg: &Config, id: Option<String>) -> Result<Self, StationError> {
        let desired = Desired::new(&cfg.desired, 2, cfg.agents.count as f64)
            .map_err(|e| StationError::invalid(e.field.clone(), e.message.clone()))?;
        let cap = cfg.ticks().min(1 << 20) + 1;
        Ok(ApiState {
            id,
            desired: Some(desired),
            desired_spec: Some(Arc::new(cfg.desired.clone())),
            series: (
                Vec::with_capacity(cap),
                Vec::with_capacity(cap),
                Vec::with_capacity(cap),
            ),
            ..ApiState::default()
        })
    }
}

/// Hand the supervisor the sender it publishes one [`Frame`] per tick into.
#[derive(Debug, Message)]
#[rtype(result = "()")]
pub struct InstallFrames(pub watch::Sender<Arc<Frame>>);

/// Prepare a new trial `id` with `cfg` on the idle supervisor: a new [`Run`](super::run::Run)
/// (its own controller and swarm; the same robots, clock and camera). Refused while a trial
/// is live, a calibration runs or the e-stop is latched. Follow with `BeginTrial`.
#[derive(Debug, Message)]
#[rtype(result = "Result<(), StationError>")]
pub struct PrepareTrial {
    pub id: String,
    pub cfg: Box<Config>,
}

/// Apply a live change, checked by `live_check::check`, at the next tick boundary (at once
/// while paused); answered with that tick.
#[derive(Debug, Clone, Message)]
#[rtype(result = "Result<Applied, StationError>")]
pub struct ApplyLiveChange(pub LiveChange);

/// Stop every robot at once and end the running trial, if any; `peer` sent it.
#[derive(Debug, Clone, Message)]
#[rtype(result = "EstopReport")]
pub struct Estop {
    pub peer: Option<String>,
}

/// Stop one robot for the rest of the trial (its reference goes on as a virtual agent).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<(), StationError>")]
pub struct StopRobot(pub u16);

/// Ask for the [`ApiSnapshot`]: the trial status (what `GetStatus` answers) with the operator
/// API's extras (tick rates, battery, holds, the e-stop latch, live parameters).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "ApiSnapshot")]
pub struct GetApiSnapshot;

/// The trial status plus what only the API needs.
#[derive(Debug, Clone)]
pub struct ApiSnapshot {
    pub status: TrialStatus,
    pub id: Option<String>,
    pub tick_rate_hz: f64,
    pub target_rate_hz: f64,
    pub overruns: u64,
    pub battery: BTreeMap<u16, f64>,
    pub held: BTreeSet<u16>,
    /// The e-stop latch.
    pub estop: EstopState,
    pub params: LiveParams,
    pub desired: Option<Arc<DesiredSpec>>,
    /// The running grid's nodes per axis (the bandwidth's range depends on it).
    pub mesh: usize,
    pub paused: bool,
}

fn ended() -> StationError {
    StationError::Conflict("no trial is running".into())
}

impl Supervisor {
    /// Hook at the start of tick `seq`: applies the queued live changes before the tick's
    /// compute is sent (the controller's mailbox keeps the order) and acknowledges them.
    pub(in crate::station) fn api_tick_boundary(&mut self, seq: u64, t: f64) {
        for Pending { change, reply } in std::mem::take(&mut self.run.api.pending) {
            let answer = self.apply_live(change).map(|event| {
                self.event(event);
                Applied { tick: seq, t }
            });
            let _ = reply.send(answer);
        }
    }

    /// Applies one checked change to the running configuration ([`LiveChange::apply_to`]),
    /// the controller and the frames' desired density; returns its event.
    fn apply_live(&mut self, change: LiveChange) -> Result<Event, StationError> {
        if let LiveChange::Desired(spec) = &change {
            // checked on a scratch copy before it was queued: this does not fail
            self.run
                .controller
                .set_desired(spec)
                .map_err(|e| StationError::invalid("desired", e.to_string()))?;
            self.run.api.desired = Desired::new(spec, 2, self.cfg.agents.count as f64).ok();
            self.run.api.desired_spec = Some(Arc::new(spec.clone()));
        }
        change.apply_to(&mut self.cfg);
        Ok(match change {
            LiveChange::Params(patch) => {
                self.run.controller.set_params(self.cfg.control);
                if patch.bandwidth.is_some() {
                    self.run.controller.set_bandwidth(core_bandwidth(&self.cfg));
                }
                let c = self.cfg.control;
                Event::SetParams {
                    patch,
                    kp: c.kp,
                    law: c.law,
                    speed_limit: c.speed_limit,
                    bandwidth: self.cfg.density.bandwidth,
                }
            }
            LiveChange::Desired(desired) => Event::SetDesired { desired },
        })
    }
}

impl Handler<InstallFrames> for Supervisor {
    type Result = ();
    fn handle(&mut self, m: InstallFrames, _: &mut Context<Self>) {
        self.frames = Some(m.0);
    }
}

impl Supervisor {
    /// A paused trial has no tick boundary coming: its changes apply at once.
    fn apply_if_paused(&mut self) {
        if self.run.api.paused {
            self.api_tick_boundary(self.run.tick, self.run.t);
        }
    }
}

impl Handler<ApplyLiveChange> for Supervisor {
    type Result = ResponseFuture<Result<Applied, StationError>>;
    fn handle(&mut self, m: ApplyLiveChange, _: &mut Context<Self>) -> Self::Result {
        let r = if self.run.live() {
            let (tx, rx) = oneshot::channel();
            self.run.api.pending.push(Pending {
                change: m.0,
                reply: tx,
            });
            self.apply_if_paused();
            Ok(rx)
        } else {
            Err(ended())
        };
        Box::pin(async move { r?.await.unwrap_or_else(|_| Err(ended())) })
    }
}

impl Supervisor {
    /// Ends the live trial in `end` (stopped, e-stopped, interrupted); `reason` is what the
    /// caller is told. Resolves once its recorder has closed its files.
    pub(in crate::station) fn api_stop(
        &mut self,
        end: Lifecycle,
        reason: &str,
        ctx: &mut Context<Self>,
    ) -> std::pin::Pin<Box<dyn std::future::Future<Output = TrialStopped>>> {
        self.release_parked();
        let rec = self.run.recorder.clone();
        self.finish(end, ctx);
        let stopped = TrialStopped {
            id: self.run.api.id.clone().unwrap_or_default(),
            tick: self.run.tick,
            reason: reason.to_string(),
        };
        Box::pin(async move {
            // a barrier: answered (or dropped) only after the recorder handled its close
            if let Some(r) = rec {
                let _ = r.send(CloseRecording).await;
            }
            stopped
        })
    }
}

impl Handler<StopTrial> for Supervisor {
    type Result = ResponseFuture<Result<TrialStopped, StationError>>;
    fn handle(&mut self, m: StopTrial, ctx: &mut Context<Self>) -> Self::Result {
        let that_one = m.id.is_none() || self.run.api.id == m.id;
        if !self.run.live() || !that_one {
            let e = match m.id {
                Some(id) => StationError::Conflict(format!("trial {id} is not running")),
                None => ended(),
            };
            return Box::pin(async move { Err(e) });
        }
        let done = self.api_stop(Lifecycle::Stopped, &m.reason, ctx);
        Box::pin(async move { Ok(done.await) })
    }
}

impl Handler<Estop> for Supervisor {
    type Result = ResponseFuture<EstopReport>;
    fn handle(&mut self, m: Estop, ctx: &mut Context<Self>) -> Self::Result {
        // every robot first, in one go, before anything else happens
        for l in self.links.values() {
            l.addr.stop();
        }
        let robots_stopped = self.links.len();
        let now_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis() as u64)
            .unwrap_or(0);
        let ids: Vec<u16> = self.slots.iter().map(|s| s.id).collect();
        self.latches.latch(ids, now_ms, m.peer.clone());
        tracing::warn!(peer = ?m.peer, robots_stopped, "emergency stop: every robot held, the latch set");
        if !self.run.live() {
            return Box::pin(async move {
                EstopReport {
                    robots_stopped,
                    trial_stopped: None,
                    latched: true,
                }
            });
        }
        self.event(Event::Estop { robots_stopped });
        // who sent it is not part of the repeatable record: links.jsonl
        self.event(Event::EstopSender { peer: m.peer });
        let done = self.api_stop(Lifecycle::Estopped, "estop", ctx);
        Box::pin(async move {
            EstopReport {
                robots_stopped,
                trial_stopped: Some(done.await.id),
                latched: true,
            }
        })
    }
}

/// Reset the e-stop latch (held robots stay held until each is resumed).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<EstopState, StationError>")]
pub struct ResetEstop;

impl Handler<ResetEstop> for Supervisor {
    type Result = Result<EstopState, StationError>;
    fn handle(&mut self, _: ResetEstop, _: &mut Context<Self>) -> Self::Result {
        let r = self.latches.reset()?;
        self.event(Event::EstopReset {});
        Ok(r)
    }
}

impl Handler<StopRobot> for Supervisor {
    type Result = Result<(), StationError>;
    fn handle(&mut self, m: StopRobot, _: &mut Context<Self>) -> Self::Result {
        if !self.slots.iter().any(|s| s.id == m.0) {
            return Err(StationError::NotFound {
                what: "robot",
                id: m.0.to_string(),
            });
        }
        if let Some(l) = self.links.get(&m.0) {
            l.addr.stop();
        }
        if self.latches.hold(m.0) {
            tracing::info!(
                robot = m.0,
                "robot held: it receives only stop until resumed"
            );
            self.event(Event::RobotStopped { robot: m.0 });
        }
        Ok(())
    }
}

impl Handler<GetApiSnapshot> for Supervisor {
    type Result = ResponseActFuture<Self, ApiSnapshot>;
    fn handle(&mut self, _: GetApiSnapshot, _: &mut Context<Self>) -> Self::Result {
        let clock = self.clock.clone();
        Box::pin(
            async move { clock.send(GetClockStats).await.unwrap_or_default() }
                .into_actor(self)
                .map(|stats, act, _| ApiSnapshot {
                    status: act.status(),
                    id: act.run.api.id.clone(),
                    tick_rate_hz: if act.run.state == Lifecycle::Running && !act.run.api.paused {
                        act.run.api.rate_hz
                    } else {
                        0.0
                    },
                    target_rate_hz: act.cfg.station.tick_hz,
                    overruns: stats.overruns,
                    battery: act.battery.clone(),
                    held: act.latches.held_ids().clone(),
                    estop: act.latches.estop().clone(),
                    params: LiveParams::of(&act.cfg),
                    desired: act.run.api.desired_spec.clone(),
                    mesh: act.cfg.grid.mesh,
                    paused: act.run.api.paused,
                }),
        )
    }
}
