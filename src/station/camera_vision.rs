//! Vision camera source (feature `vision`): the Camera actor's OpenCV implementation, emitting the same `Detection`s as the simulated tracker.
//!
//! * `synthetic`: every tick the simulated robots' true poses ([`SimWorld`]) are rendered by
//!   [`crate::vision::Renderer`] (station arena, centred at the origin, shifted by half the
//!   arena to the vision frame whose origin is a corner) and run through the real
//!   [`crate::vision::Pipeline`] (ArUco detection, undistortion, homography, parallax).
//! * `device` / `file` / `url`: [`crate::vision::Capture`] reads frames continuously; every
//!   frame is processed and the tick takes the newest result.
//!
//! Rendering, capture and detection run on a worker thread of their own; the actor only
//! forwards requests and waits, so the I/O actors are never blocked. No frame within
//! `camera.stall_timeout_ms` is a stall: it is reported (stderr and [`VisionCameraStats`]) and
//! `camera.stall_policy` applies (hold the tick until frames return, or carry on without
//! observations).

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actix::prelude::*;
use tokio::sync::oneshot;

use super::camera::{Capture, Detection, SimWorld, TruePose};
use super::StationError;
use crate::config::{CameraSource, Config, StallPolicy};
use crate::vision::pose::wrap_angle;
use crate::vision::{
    CaptureEvent, CaptureSource, CornerMarker, Intrinsics, Pipeline, RenderOptions, Renderer,
    RobotMarker, RobotPose, RobotTruth, SyntheticCamera, VisionConfig,
};

/// Errors of the vision camera source.
#[derive(Debug, thiserror::Error)]
pub enum VisionSourceError {
    #[error("camera.vision_config {path}: {reason}")]
    ConfigFile { path: String, reason: String },
    #[error("vision configuration: {0}")]
    Config(String),
    #[error("robot {0}: no free ArUco marker id in the dictionary")]
    NoMarker(u16),
    #[error("synthetic camera: {0}")]
    Synthetic(#[from] crate::vision::synthetic::SyntheticError),
    #[error(transparent)]
    Pipeline(#[from] crate::vision::PipelineError),
    #[error(transparent)]
    Calibration(#[from] crate::vision::CalibrationError),
    #[error(transparent)]
    Capture(#[from] crate::vision::CaptureError),
    #[error("camera {0}: ended before the first usable frame")]
    Ended(String),
    #[error("camera worker: {0}")]
    Worker(String),
}

impl From<VisionSourceError> for StationError {
    fn from(e: VisionSourceError) -> Self {
        match e {
            VisionSourceError::ConfigFile { .. } | VisionSourceError::Config(_) => {
                StationError::Config(e.to_string())
            }
            _ => StationError::Setup(e.to_string()),
        }
    }
}

/// Counters of the vision camera, shared with whoever holds a clone.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct VisionCameraStats {
    /// Frames processed.
    pub frames: u64,
    /// Frames whose processing failed (skipped).
    pub frame_errors: u64,
    /// Stalls reported.
    pub stalls: u64,
    /// Robots detected, summed over frames.
    pub detections: u64,
    /// Render + detection + pose time of the last frame, microseconds.
    pub last_frame_us: u64,
}

/// Shared handle on [`VisionCameraStats`].
#[derive(Debug, Clone, Default)]
pub struct StatsHandle(Arc<Mutex<VisionCameraStats>>);

impl StatsHandle {
    /// A copy of the counters.
    pub fn get(&self) -> VisionCameraStats {
        self.0.lock().map(|s| *s).unwrap_or_default()
    }
    fn update(&self, f: impl FnOnce(&mut VisionCameraStats)) {
        if let Ok(mut s) = self.0.lock() {
            f(&mut s);
        }
    }
}

/// Station arena (centred) to vision arena (corner origin) offset, metres.
fn half_arena(cfg: &Config) -> [f64; 2] {
    [cfg.arena.width_m / 2.0, cfg.arena.height_m / 2.0]
}

/// The vision configuration for the station: `camera.vision_config` if given, else the
/// defaults with corner markers 5 cm inside the configured arena's corners. Station robots
/// without a marker entry get the lowest free marker ids.
pub fn vision_config_for(cfg: &Config) -> Result<VisionConfig, VisionSourceError> {
    let mut v = match &cfg.camera.vision_config {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).map_err(|e| VisionSourceError::ConfigFile {
                    path: path.display().to_string(),
                    reason: e.to_string(),
                })?;
            VisionConfig::from_toml(&text).map_err(|reason| VisionSourceError::ConfigFile {
                path: path.display().to_string(),
                reason,
            })?
        }
        None => {
            let (w, h) = (cfg.arena.width_m, cfg.arena.height_m);
            let m = 0.05;
            VisionConfig {
                robots: Vec::new(),
                corners: [[m, m], [w - m, m], [w - m, h - m], [m, h - m]]
                    .into_iter()
                    .zip(40..)
                    .map(|(position_m, marker_id)| CornerMarker {
                        marker_id,
                        position_m,
                    })
                    .collect(),
                ..VisionConfig::default()
            }
        }
    };
    let (_, dict_size) = crate::vision::config::dictionary_id(&v.dictionary)
        .map_err(|e| VisionSourceError::Config(e.to_string()))?;
    let height = VisionConfig::default()
        .robots
        .first()
        .map(|r| r.height_m)
        .unwrap_or(0.1);
    let mut ids = cfg.robots.ids.clone();
    ids.sort_unstable();
    for id in ids {
        if v.robots.iter().any(|r| r.robot_id == u32::from(id)) {
            continue;
        }
        let used = |m: i32| {
            v.robots.iter().any(|r| r.marker_id == m) || v.corners.iter().any(|c| c.marker_id == m)
        };
        let marker_id = (0..dict_size)
            .find(|m| !used(*m))
            .ok_or(VisionSourceError::NoMarker(id))?;
        v.robots.push(RobotMarker {
            marker_id,
            robot_id: u32::from(id),
            offset_m: [0.0, 0.0],
            heading_offset_deg: 0.0,
            height_m: height,
        });
    }
    match cfg.camera.source {
        CameraSource::Device => v.source = CaptureSource::Device(cfg.camera.device),
        CameraSource::File => {
            v.source = CaptureSource::File(cfg.camera.path.clone().unwrap_or_default().into())
        }
        CameraSource::Url => {
            v.source = CaptureSource::Url(cfg.camera.path.clone().unwrap_or_default())
        }
        CameraSource::Simulated | CameraSource::Synthetic => {}
    }
    if cfg.camera.source == CameraSource::Synthetic {
        v.resolution = cfg.camera.synthetic_resolution;
    }
    v.stall_timeout_ms = cfg.camera.stall_timeout_ms;
    v.validate()
        .map_err(|e| VisionSourceError::Config(e.to_string()))?;
    Ok(v)
}

/// The synthetic camera for the station: 1 m (the configured camera height) above the arena
/// centre, focal length scaled so the arena fills the frame as the default 1600 x 1200 camera
/// does for the 2 m arena.
pub fn synthetic_camera_for(cfg: &Config, v: &VisionConfig) -> SyntheticCamera {
    let [w, h] = cfg.camera.synthetic_resolution;
    let half = half_arena(cfg);
    let base = SyntheticCamera::default();
    let focal_px = base.focal_px * (f64::from(w) / f64::from(base.width)) * v.camera_height_m
        / half[0].max(half[1]);
    SyntheticCamera {
        width: w,
        height: h,
        focal_px,
        position_m: [half[0], half[1], v.camera_height_m],
        ..base
    }
}

/// Vision poses (corner-origin arena) to station detections (centred arena).
fn to_detections(poses: &[RobotPose], half: [f64; 2], t: f64) -> Vec<Detection> {
    poses
        .iter()
        .filter_map(|p| {
            Some(Detection {
                robot_id: u16::try_from(p.robot_id).ok()?,
                x_m: p.x_m - half[0],
                y_m: p.y_m - half[1],
                theta: wrap_angle(p.heading_rad),
                t_capture: t,
            })
        })
        .collect()
}

/// One synthetic frame request.
#[derive(Debug)]
struct Job {
    t: f64,
    expect: BTreeMap<u16, u32>,
    reply: oneshot::Sender<Vec<Detection>>,
}

/// Renders and processes on the worker thread.
struct SyntheticWorker {
    world: SimWorld,
    wait: Duration,
    vcfg: VisionConfig,
    renderer: Renderer,
    pipeline: Pipeline,
    half: [f64; 2],
    noise: f64,
    frame: u64,
    stats: StatsHandle,
}

impl SyntheticWorker {
    fn new(
        cfg: &Config,
        vcfg: VisionConfig,
        world: SimWorld,
        wait: Duration,
        stats: StatsHandle,
    ) -> Result<Self, VisionSourceError> {
        let cam = synthetic_camera_for(cfg, &vcfg);
        let intrinsics = cam.intrinsics();
        let mut renderer = Renderer::new(cam, &vcfg.dictionary, cfg.seed)?;
        let empty = renderer.render_arena(&vcfg, &[], &RenderOptions::default())?;
        let pipeline = Pipeline::calibrate(&vcfg, intrinsics, &empty)?;
        pipeline.check_quality()?;
        Ok(Self {
            world,
            wait,
            vcfg,
            renderer,
            pipeline,
            half: half_arena(cfg),
            noise: cfg.camera.synthetic_noise,
            frame: 0,
            stats,
        })
    }

    fn truth(&self, expect: &BTreeMap<u16, u32>) -> BTreeMap<u16, TruePose> {
        let deadline = Instant::now() + self.wait;
        let mut truth = self.world.snapshot();
        while expect
            .iter()
            .any(|(id, s)| truth.get(id).is_some_and(|p| p.applied_seq < *s))
            && Instant::now() < deadline
        {
            std::thread::sleep(Duration::from_micros(100));
            truth = self.world.snapshot();
        }
        truth
    }

    fn observe(&mut self, t: f64, expect: &BTreeMap<u16, u32>) -> Vec<Detection> {
        let truth = self.truth(expect);
        let t0 = Instant::now();
        let robots: Vec<RobotTruth> = truth
            .iter()
            .filter(|(id, _)| {
                self.vcfg
                    .robots
                    .iter()
                    .any(|r| r.robot_id == u32::from(**id))
            })
            .map(|(id, p)| RobotTruth {
                robot_id: u32::from(*id),
                x_m: p.pose.x + self.half[0],
                y_m: p.pose.y + self.half[1],
                heading_rad: p.pose.theta,
            })
            .collect();
        let opts = RenderOptions {
            seed: self.frame,
            noise_sigma: self.noise,
            ..RenderOptions::default()
        };
        self.frame += 1;
        let out = self
            .renderer
            .render_arena(&self.vcfg, &robots, &opts)
            .map_err(VisionSourceError::from)
            .and_then(|img| self.pipeline.process(&img).map_err(VisionSourceError::from));
        let us = t0.elapsed().as_micros() as u64;
        match out {
            Ok(o) => {
                let d = to_detections(&o.poses, self.half, t);
                self.world.add_truth_errors(&truth, &d);
                let n = d.len() as u64;
                self.stats.update(|s| {
                    s.frames += 1;
                    s.detections += n;
                    s.last_frame_us = us;
                });
                d
            }
            Err(e) => {
                self.stats.update(|s| {
                    if s.frame_errors == 0 {
                        eprintln!("camera: synthetic frame skipped: {e}");
                    }
                    s.frame_errors += 1;
                });
                Vec::new()
            }
        }
    }
}

/// Newest result of a live capture.
#[derive(Debug, Default)]
struct Latest {
    detections: Vec<Detection>,
    at: Option<Instant>,
    ended: bool,
}

fn run_capture_worker(
    cfg: &Config,
    vcfg: VisionConfig,
    stats: StatsHandle,
    latest: Arc<Mutex<Latest>>,
    ready: mpsc::SyncSender<Result<(), VisionSourceError>>,
) {
    let half = half_arena(cfg);
    let setup = || -> Result<(crate::vision::Capture, Pipeline), VisionSourceError> {
        let intrinsics = Intrinsics::for_config(&vcfg)?;
        let mut cap = crate::vision::Capture::from_config(&vcfg)?;
        loop {
            match cap.next_event()? {
                CaptureEvent::Frame(f) => {
                    let p = Pipeline::calibrate(&vcfg, intrinsics, &f.image)?;
                    p.check_quality()?;
                    return Ok((cap, p));
                }
                CaptureEvent::EndOfStream => {
                    return Err(VisionSourceError::Ended(cap.name().to_string()))
                }
                CaptureEvent::Skipped(_) | CaptureEvent::Stalled { .. } => {}
            }
        }
    };
    let (mut cap, mut pipeline) = match setup() {
        Ok(x) => {
            let _ = ready.send(Ok(()));
            x
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    loop {
        match cap.next_event() {
            Ok(CaptureEvent::Frame(f)) => match pipeline.process_frame(&f) {
                Ok(o) => {
                    let d = to_detections(&o.poses, half, 0.0);
                    let n = d.len() as u64;
                    stats.update(|s| {
                        s.frames += 1;
                        s.detections += n;
                        s.last_frame_us = o.timings.total_us;
                    });
                    if let Ok(mut l) = latest.lock() {
                        l.detections = d;
                        l.at = Some(f.captured_at);
                    }
                }
                Err(_) => stats.update(|s| s.frame_errors += 1),
            },
            Ok(CaptureEvent::Skipped(_)) => stats.update(|s| s.frame_errors += 1),
            Ok(CaptureEvent::Stalled { .. }) => {}
            Ok(CaptureEvent::EndOfStream) | Err(_) => break,
        }
    }
    if let Ok(mut l) = latest.lock() {
        l.ended = true;
    }
}

#[derive(Debug)]
enum Mode {
    Synthetic(mpsc::Sender<Job>),
    Live(Arc<Mutex<Latest>>),
}

/// The vision Camera actor (answers [`Capture`] like the simulated tracker).
#[derive(Debug)]
pub struct VisionCamera {
    mode: Mode,
    /// Longest wait for a frame before it is a stall (lockstep wait included).
    stall: Duration,
    policy: StallPolicy,
    time_unit_s: f64,
    stats: StatsHandle,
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

fn report_stall(stats: &StatsHandle, stall: Duration, policy: StallPolicy) {
    stats.update(|s| s.stalls += 1);
    let what = match policy {
        StallPolicy::StopAndPause => {
            "holding the trial (robots get no commands) until frames return"
        }
        StallPolicy::ContinueVirtual => "continuing with virtual agents only",
    };
    eprintln!(
        "camera stalled: no frame within {} ms; {what}",
        stall.as_millis()
    );
}

impl Handler<Capture> for VisionCamera {
    type Result = ResponseFuture<Vec<Detection>>;

    fn handle(&mut self, msg: Capture, _: &mut Context<Self>) -> Self::Result {
        let (stall, policy, stats) = (self.stall, self.policy, self.stats.clone());
        match &self.mode {
            Mode::Synthetic(jobs) => {
                let (reply, mut rx) = oneshot::channel();
                let job = Job {
                    t: msg.t,
                    expect: msg.expect,
                    reply,
                };
                if jobs.send(job).is_err() {
                    return Box::pin(async { Vec::new() });
                }
                Box::pin(async move {
                    match tokio::time::timeout(stall, &mut rx).await {
                        Ok(r) => r.unwrap_or_default(),
                        Err(_) => {
                            report_stall(&stats, stall, policy);
                            match policy {
                                StallPolicy::ContinueVirtual => Vec::new(),
                                StallPolicy::StopAndPause => {
                                    let d = rx.await.unwrap_or_default();
                                    eprintln!("camera resumed");
                                    d
                                }
                            }
                        }
                    }
                })
            }
            Mode::Live(latest) => {
                let (latest, t, unit) = (latest.clone(), msg.t, self.time_unit_s);
                Box::pin(async move {
                    let mut reported = false;
                    loop {
                        let now = Instant::now();
                        let (fresh, ended) = match latest.lock() {
                            Ok(l) => (
                                l.at.filter(|at| now.saturating_duration_since(*at) <= stall)
                                    .map(|at| {
                                        let age = now.saturating_duration_since(at).as_secs_f64();
                                        let tc = t - age / unit.max(1e-9);
                                        l.detections
                                            .iter()
                                            .map(|d| Detection {
                                                t_capture: tc,
                                                ..*d
                                            })
                                            .collect::<Vec<_>>()
                                    }),
                                l.ended,
                            ),
                            Err(_) => (None, true),
                        };
                        if let Some(d) = fresh {
                            if reported {
                                eprintln!("camera resumed");
                            }
                            return d;
                        }
                        if !reported {
                            report_stall(&stats, stall, policy);
                            reported = true;
                        }
                        if policy == StallPolicy::ContinueVirtual || ended {
                            return Vec::new();
                        }
                        tokio::time::sleep(Duration::from_millis(10)).await;
                    }
                })
            }
        }
    }
}

/// Starts the vision camera for `cfg.camera.source` (`synthetic`, `device`, `file`, `url`):
/// builds the worker thread (renderer / capture, pipeline, arena calibration, quality gate)
/// and fails with a clear error when any of that fails. `wait` is the lockstep wait for the
/// simulated robots' motion; `time_unit_s` converts frame ages to nondimensional time.
pub fn start(
    cfg: &Config,
    world: SimWorld,
    wait: Duration,
    time_unit_s: f64,
) -> Result<(Addr<VisionCamera>, StatsHandle), StationError> {
    let vcfg = vision_config_for(cfg)?;
    let stats = StatsHandle::default();
    let stall_timeout = Duration::from_millis(cfg.camera.stall_timeout_ms);
    let (ready_tx, ready_rx) = mpsc::sync_channel(1);
    let spawn = |name: &str, f: Box<dyn FnOnce() + Send>| {
        std::thread::Builder::new()
            .name(name.into())
            .spawn(f)
            .map_err(|e| StationError::Setup(format!("camera worker: {e}")))
    };
    let (mode, stall) = match cfg.camera.source {
        CameraSource::Synthetic => {
            let (job_tx, job_rx) = mpsc::channel::<Job>();
            let (cfg2, st) = (cfg.clone(), stats.clone());
            spawn(
                "camera-synthetic",
                Box::new(move || {
                    let mut w = match SyntheticWorker::new(&cfg2, vcfg, world, wait, st) {
                        Ok(w) => {
                            let _ = ready_tx.send(Ok(()));
                            w
                        }
                        Err(e) => {
                            let _ = ready_tx.send(Err(e));
                            return;
                        }
                    };
                    while let Ok(job) = job_rx.recv() {
                        if job.reply.is_closed() {
                            continue; // the tick gave up on this frame (stall policy)
                        }
                        let d = w.observe(job.t, &job.expect);
                        let _ = job.reply.send(d);
                    }
                }),
            )?;
            (Mode::Synthetic(job_tx), wait + stall_timeout)
        }
        _ => {
            let latest = Arc::new(Mutex::new(Latest::default()));
            let (cfg2, st, l2) = (cfg.clone(), stats.clone(), latest.clone());
            spawn(
                "camera-capture",
                Box::new(move || run_capture_worker(&cfg2, vcfg, st, l2, ready_tx)),
            )?;
            (Mode::Live(latest), stall_timeout)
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
    };
    Ok((cam.start(), stats))
}
