//! Vision camera source (feature `vision`): the Camera actor's OpenCV implementation, emitting
//! the same `Detection`s as the simulated tracker, with stall detection and the stall policy.
//!
//! * `synthetic`: every tick the simulated robots' true poses ([`SimWorld`]) are rendered and
//!   run through the real [`crate::vision::Pipeline`] on a worker thread
//!   (`vision_worker`).
//! * `device` / `file` / `url`: a capture worker reads frames continuously; the tick takes the
//!   newest result.
//!
//! A stall is a tick without a frame within `camera.stall_timeout_ms` (synthetic: since the
//! frame was requested; live: the newest frame is older than that). It is reported at once
//! (stderr, [`VisionCameraStats`], a [`CameraEvent::Stalled`] with the tick to the trial) and
//! `camera.stall_policy` applies: `stop_and_pause` parks the tick until frames return;
//! `continue_virtual` answers every tick at once with no detections (without queueing frames
//! behind the stuck one) until a frame arrives. Recovery is a [`CameraEvent::Recovered`].
//! The synthetic feed's wait is timed on the station's [`Clock`] (a test advances a manual
//! one); a live feed's frame ages are real time, as its capture thread stamps them.

use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actix::prelude::*;
use tokio::sync::oneshot;

use super::events::{CameraEvent, CameraEvents, CameraHooks};
use super::vision_worker::{
    run_capture_worker, run_synthetic_worker, Latest, RenderJob, SyntheticSetup,
};
use super::{Detection, Observe, SimWorld};
use crate::config::{CameraSource, Config, StallPolicy};
use crate::station::time::Clock;
use crate::station::LifecycleError;

pub use super::vision_config::{synthetic_camera_for, vision_config_for, VisionSourceError};
pub use super::vision_worker::{StatsHandle, VisionCameraStats};

/// Where the camera's detections come from: rendered on request, or the live worker's latest.
#[derive(Debug)]
enum CameraFeed {
    Synthetic(mpsc::Sender<RenderJob>),
    Live(Arc<Mutex<Latest>>),
}

/// An ongoing stall.
#[derive(Debug)]
struct Stall {
    since: Instant,
    /// `continue_virtual`, synthetic: the frame the worker is stuck on.
    pending: Option<oneshot::Receiver<Vec<Detection>>>,
}

/// The vision Camera actor (answers [`Observe`] like the simulated tracker).
#[derive(Debug)]
pub struct VisionCamera {
    mode: CameraFeed,
    /// Longest wait for a frame before it is a stall (lockstep wait included).
    stall: Duration,
    policy: StallPolicy,
    time_unit_s: f64,
    stats: StatsHandle,
    events: CameraEvents,
    stalled: Option<Stall>,
    /// The synthetic feed's stall watchdog runs on the station's clock; a live feed's frames
    /// are stamped by its capture thread in real time and judged against `Instant::now()`.
    clock: Clock,
}

impl VisionCamera {
    /// The counters.
    pub fn stats(&self) -> StatsHandle {
        self.stats.clone()
    }
}

impl Actor for VisionCamera {
    type Context = Context<Self>;
}

/// Reports a stall of tick `tick` that waited `waited` for its frame.
fn report_stall(
    stats: &StatsHandle,
    events: &CameraEvents,
    tick: u64,
    waited: Duration,
    policy: StallPolicy,
) {
    stats.update(|s| s.stalls += 1);
    events.send(CameraEvent::Stalled {
        tick,
        waited_ms: waited.as_secs_f64() * 1e3,
    });
    let what = match policy {
        StallPolicy::StopAndPause => "robots stopped, trial paused until frames return",
        StallPolicy::ContinueVirtual => "robots stopped, continuing with virtual agents only",
    };
    tracing::warn!(
        tick,
        waited_ms = waited.as_millis() as u64,
        "camera stalled: {what}"
    );
}

fn report_recovery(events: &CameraEvents, tick: u64, stalled: Duration) {
    events.send(CameraEvent::Recovered {
        tick,
        stalled_ms: stalled.as_secs_f64() * 1e3,
    });
    tracing::info!(
        tick,
        stalled_ms = stalled.as_millis() as u64,
        "camera resumed"
    );
}

/// The live capture's detections if its newest frame is fresh, re-timed to the frame's age.
fn fresh(
    latest: &Latest,
    now: Instant,
    stall: Duration,
    t: f64,
    unit: f64,
) -> Option<Vec<Detection>> {
    let at = latest
        .at
        .filter(|at| now.saturating_duration_since(*at) <= stall)?;
    let age = now.saturating_duration_since(at).as_secs_f64();
    let tc = t - age / unit.max(1e-9);
    Some(
        latest
            .detections
            .iter()
            .map(|d| Detection {
                t_capture: tc,
                ..*d
            })
            .collect(),
    )
}

/// What a capture came to.
enum Outcome {
    Frame(Vec<Detection>),
    /// `continue_virtual`: stalled, answered empty.
    Stalled(Stall),
}

impl VisionCamera {
    fn capture_synthetic(&mut self, msg: Observe) -> ResponseActFuture<Self, Vec<Detection>> {
        let CameraFeed::Synthetic(jobs) = &self.mode else {
            return Box::pin(fut::ready(Vec::new()));
        };
        if let Some(st) = self.stalled.as_mut() {
            // continue_virtual: nothing is queued behind the frame the worker is stuck on
            if let Some(rx) = st.pending.as_mut() {
                if let Err(oneshot::error::TryRecvError::Empty) = rx.try_recv() {
                    return Box::pin(fut::ready(Vec::new()));
                }
            }
            // it arrived (stale) or the worker is gone: frames are back
            let stalled = self.clock.now().saturating_duration_since(st.since);
            self.stalled = None;
            report_recovery(&self.events, msg.seq, stalled);
        }
        let (reply, mut rx) = oneshot::channel();
        let job = RenderJob {
            t: msg.t,
            expect: msg.expect,
            reply,
        };
        if jobs.send(job).is_err() {
            return Box::pin(fut::ready(Vec::new()));
        }
        let (stall, policy, stats, events, tick) = (
            self.stall,
            self.policy,
            self.stats.clone(),
            self.events.clone(),
            msg.seq,
        );
        let clock = self.clock.clone();
        let wait = async move {
            let t0 = clock.now();
            let stalled_for = |clock: &Clock| clock.now().saturating_duration_since(t0);
            match clock.timeout(stall, &mut rx).await {
                Ok(r) => Outcome::Frame(r.unwrap_or_default()),
                Err(_) => {
                    report_stall(&stats, &events, tick, stalled_for(&clock), policy);
                    match policy {
                        StallPolicy::ContinueVirtual => Outcome::Stalled(Stall {
                            since: t0,
                            pending: Some(rx),
                        }),
                        StallPolicy::StopAndPause => {
                            let d = rx.await.unwrap_or_default();
                            report_recovery(&events, tick, stalled_for(&clock));
                            Outcome::Frame(d)
                        }
                    }
                }
            }
        };
        Box::pin(wait.into_actor(self).map(|o, act, _| match o {
            Outcome::Frame(d) => d,
            Outcome::Stalled(st) => {
                act.stalled = Some(st);
                Vec::new()
            }
        }))
    }

    fn capture_live(&mut self, msg: Observe) -> ResponseActFuture<Self, Vec<Detection>> {
        let CameraFeed::Live(latest) = &self.mode else {
            return Box::pin(fut::ready(Vec::new()));
        };
        let (stall, unit, tick, t) = (self.stall, self.time_unit_s, msg.seq, msg.t);
        let now = Instant::now();
        let (got, ended, last_at) = match latest.lock() {
            Ok(l) => (fresh(&l, now, stall, t, unit), l.ended, l.at),
            Err(_) => (None, true, None),
        };
        if let Some(d) = got {
            if let Some(st) = self.stalled.take() {
                report_recovery(&self.events, tick, st.since.elapsed());
            }
            return Box::pin(fut::ready(d));
        }
        if self.stalled.is_none() {
            let since = last_at.unwrap_or(now);
            report_stall(
                &self.stats,
                &self.events,
                tick,
                now.saturating_duration_since(since),
                self.policy,
            );
            self.stalled = Some(Stall {
                since,
                pending: None,
            });
        }
        if self.policy == StallPolicy::ContinueVirtual || ended {
            return Box::pin(fut::ready(Vec::new()));
        }
        // stop_and_pause: park the tick until a fresh frame (or the end of the stream)
        let latest = latest.clone();
        let parked = async move {
            loop {
                tokio::time::sleep(Duration::from_millis(10)).await;
                let now = Instant::now();
                match latest.lock() {
                    Ok(l) => {
                        if let Some(d) = fresh(&l, now, stall, t, unit) {
                            return Some(d);
                        }
                        if l.ended {
                            return None;
                        }
                    }
                    Err(_) => return None,
                }
            }
        };
        Box::pin(parked.into_actor(self).map(move |d, act, _| match d {
            Some(d) => {
                if let Some(st) = act.stalled.take() {
                    report_recovery(&act.events, tick, st.since.elapsed());
                }
                d
            }
            None => Vec::new(),
        }))
    }
}

impl Handler<Observe> for VisionCamera {
    type Result = ResponseActFuture<Self, Vec<Detection>>;

    fn handle(&mut self, msg: Observe, _: &mut Context<Self>) -> Self::Result {
        match self.mode {
            CameraFeed::Synthetic(_) => self.capture_synthetic(msg),
            CameraFeed::Live(_) => self.capture_live(msg),
        }
    }
}

/// Starts the vision camera for `cfg.camera.source` (`synthetic`, `device`, `file`, `url`):
/// builds the worker thread (renderer / capture, pipeline, arena calibration, quality gate)
/// and fails with a clear error when any of that fails. `wait` is the lockstep wait for the
/// simulated robots' motion; `time_unit_s` converts frame ages to nondimensional time;
/// `hooks` take the stall events and the annotated view.
pub fn start(
    cfg: &Config,
    world: SimWorld,
    wait: Duration,
    time_unit_s: f64,
    hooks: CameraHooks,
) -> Result<(Addr<VisionCamera>, StatsHandle), LifecycleError> {
    let vcfg = vision_config_for(cfg)?;
    let stats = StatsHandle::default();
    let stall_timeout = Duration::from_millis(cfg.camera.stall_timeout_ms);
    let (ready_tx, ready_rx) = mpsc::sync_channel(1);
    let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
        std::thread::Builder::new()
            .name(name.into())
            .spawn(f)
            .map_err(|e| LifecycleError::Setup(format!("camera worker: {e}")))
    };
    let (cfg2, st, view) = (cfg.clone(), stats.clone(), hooks.view.clone());
    let (mode, stall) = match cfg.camera.source {
        CameraSource::Synthetic => {
            let (job_tx, job_rx) = mpsc::channel::<RenderJob>();
            let setup = SyntheticSetup {
                cfg: cfg2,
                vcfg,
                world,
                wait,
                stats: st,
                view,
            };
            spawn(
                "camera-synthetic",
                Box::new(move || run_synthetic_worker(setup, &job_rx, &ready_tx)),
            )?;
            (CameraFeed::Synthetic(job_tx), wait + stall_timeout)
        }
        _ => {
            let latest = Arc::new(Mutex::new(Latest::default()));
            let l2 = latest.clone();
            spawn(
                "camera-capture",
                Box::new(move || run_capture_worker(&cfg2, vcfg, st, &view, &l2, &ready_tx)),
            )?;
            (CameraFeed::Live(latest), stall_timeout)
        }
    };
    match ready_rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => return Err(e.into()),
        Err(_) => {
            return Err(VisionSourceError::Worker("exited during setup".into()).into());
        }
    }
    let cam = VisionCamera {
        mode,
        stall,
        policy: cfg.camera.stall_policy,
        time_unit_s,
        stats: stats.clone(),
        events: hooks.events,
        stalled: None,
        clock: hooks.clock,
    };
    Ok((cam.start(), stats))
}
