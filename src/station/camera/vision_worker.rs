//! The vision camera's worker threads (feature `vision`): the synthetic worker renders the
//! simulated arena on request and runs it through the pipeline; the capture worker reads a
//! device / file / url continuously and keeps the newest result. Both offer frames to the
//! camera view ([`ViewFeeder`]) after the tick has its detections, so drawing and encoding
//! never delay the control path.

use std::collections::BTreeMap;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::oneshot;

use super::view::CameraView;
use super::view_render::{ViewFeeder, ViewJob};
use super::vision_config::{half_arena, synthetic_camera_for, to_detections, VisionSourceError};
use super::{Detection, SimWorld};
use crate::config::Config;
use crate::vision::{
    CaptureEvent, FrameOutput, Intrinsics, Pipeline, RenderOptions, Renderer, RobotTruth,
    VisionConfig,
};

/// One synthetic frame request.
#[derive(Debug)]
pub(super) struct RenderJob {
    pub(super) t: f64,
    pub(super) expect: BTreeMap<u16, u32>,
    pub(super) reply: oneshot::Sender<Vec<Detection>>,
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
    view: Option<ViewFeeder>,
}

fn view_job(image: opencv::core::Mat, o: &FrameOutput) -> ViewJob {
    ViewJob {
        image,
        detections: o.detections.clone(),
        poses: o.poses.clone(),
    }
}

impl SyntheticWorker {
    fn new(
        cfg: &Config,
        vcfg: VisionConfig,
        world: SimWorld,
        wait: Duration,
        stats: StatsHandle,
        view: &CameraView,
    ) -> Result<Self, VisionSourceError> {
        let cam = synthetic_camera_for(cfg, &vcfg);
        let intrinsics = cam.intrinsics();
        let mut renderer = Renderer::new(cam, &vcfg.dictionary, cfg.seed)?;
        let empty = renderer.render_arena(&vcfg, &[], &RenderOptions::default())?;
        let pipeline = Pipeline::calibrate(&vcfg, intrinsics, &empty)?;
        pipeline.check_quality()?;
        let view = ViewFeeder::start(view, pipeline.view_geometry(), vcfg.jpeg_quality);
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
            view,
        })
    }

    /// The detections of a frame of the arena at time `t`, and the frame for the view if one
    /// is due.
    fn observe(
        &mut self,
        t: f64,
        expect: &BTreeMap<u16, u32>,
    ) -> (Vec<Detection>, Option<ViewJob>) {
        let truth = self.world.snapshot_after(expect, self.wait);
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
            .and_then(|img| {
                let o = self.pipeline.process(&img)?;
                Ok((img, o))
            });
        let us = t0.elapsed().as_micros() as u64;
        match out {
            Ok((img, o)) => {
                let d = to_detections(&o.poses, self.half, t);
                self.world.add_truth_errors(&truth, &d);
                let n = d.len() as u64;
                self.stats.update(|s| {
                    s.frames += 1;
                    s.detections += n;
                    s.last_frame_us = us;
                });
                let due = self.view.as_mut().is_some_and(ViewFeeder::due);
                (d, due.then(|| view_job(img, &o)))
            }
            Err(e) => {
                self.stats.update(|s| {
                    if s.frame_errors == 0 {
                        tracing::warn!(error = %e, "camera: synthetic frame skipped");
                    }
                    s.frame_errors += 1;
                });
                (Vec::new(), None)
            }
        }
    }
}

/// What the synthetic worker is built from.
#[derive(Debug)]
pub(super) struct SyntheticSetup {
    pub(super) cfg: Config,
    pub(super) vcfg: VisionConfig,
    pub(super) world: SimWorld,
    /// Lockstep wait for the simulated robots' motion.
    pub(super) wait: Duration,
    pub(super) stats: StatsHandle,
    pub(super) view: CameraView,
}

/// The synthetic worker's thread body: answers `jobs` until the camera actor goes. While the
/// simulated world blocks the camera ([`SimWorld::set_camera_blocked`]) a request is held
/// unanswered, as a camera that delivers nothing.
pub(super) fn run_synthetic_worker(
    s: SyntheticSetup,
    jobs: &mpsc::Receiver<RenderJob>,
    ready: &mpsc::SyncSender<Result<(), VisionSourceError>>,
) {
    let mut w = match SyntheticWorker::new(&s.cfg, s.vcfg, s.world, s.wait, s.stats, &s.view) {
        Ok(w) => {
            let _ = ready.send(Ok(()));
            w
        }
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    while let Ok(job) = jobs.recv() {
        while w.world.camera_blocked() && !job.reply.is_closed() {
            std::thread::sleep(Duration::from_millis(2));
        }
        if job.reply.is_closed() {
            continue; // the tick gave up on this frame (stall policy)
        }
        let (d, frame) = w.observe(job.t, &job.expect);
        let _ = job.reply.send(d);
        if let (Some(v), Some(f)) = (&w.view, frame) {
            v.offer(f);
        }
    }
}

/// Newest result of a live capture.
#[derive(Debug, Default)]
pub(super) struct Latest {
    pub(super) detections: Vec<Detection>,
    pub(super) at: Option<Instant>,
    pub(super) ended: bool,
}

/// The capture worker's thread body: reads frames until the stream ends or fails.
pub(super) fn run_capture_worker(
    cfg: &Config,
    vcfg: VisionConfig,
    stats: StatsHandle,
    view: &CameraView,
    latest: &Mutex<Latest>,
    ready: &mpsc::SyncSender<Result<(), VisionSourceError>>,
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
    let mut feeder = ViewFeeder::start(view, pipeline.view_geometry(), vcfg.jpeg_quality);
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
                    if let Some(v) = feeder.as_mut() {
                        if v.due() {
                            v.offer(view_job(f.image, &o));
                        }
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
    pub(super) fn update(&self, f: impl FnOnce(&mut VisionCameraStats)) {
        if let Ok(mut s) = self.0.lock() {
            f(&mut s);
        }
    }
}
