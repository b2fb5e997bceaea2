//! Camera actor: the source of robot observations. Here a simulated tracker that observes the
//! simulated robots' true poses (a shared [`SimWorld`]) with configurable noise, latency and
//! dropped frames, and emits the same `Detection`s the OpenCV camera will.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actix::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::config::CameraConfig;
use crate::robotics::Pose;

/// Ground truth of one simulated robot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TruePose {
    pub pose: Pose,
    /// Sequence of the last drive command whose motion is included in `pose`.
    pub applied_seq: u32,
}

/// Ground truth shared by the simulated robots (writers) and the simulated camera (reader),
/// the camera's accuracy against it (written by cameras that measure it), and a camera
/// fault of the simulated world (see [`SimWorld::set_camera_blocked`]).
#[derive(Debug, Clone, Default)]
pub struct SimWorld(
    Arc<Mutex<BTreeMap<u16, TruePose>>>,
    Arc<Mutex<TruthErrors>>,
    Arc<AtomicBool>,
);

/// A camera source's detections compared with the truth it observed, summed over frames
/// (the synthetic vision camera fills this in; the simulated tracker does not).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct TruthErrors {
    pub frames: u64,
    /// Robots in view of the truth, summed over frames.
    pub robots_truth: u64,
    /// Robots detected, summed over frames.
    pub robots_seen: u64,
    /// Sum of squared position errors, m^2.
    pub pos_sq_sum_m2: f64,
    pub pos_max_m: f64,
    /// Sum of squared heading errors, rad^2.
    pub heading_sq_sum_rad2: f64,
    pub heading_max_rad: f64,
}

impl TruthErrors {
    /// RMS position error, metres (0 before any detection).
    pub fn pos_rms_m(&self) -> f64 {
        (self.pos_sq_sum_m2 / self.robots_seen.max(1) as f64).sqrt()
    }
    /// RMS heading error, radians.
    pub fn heading_rms_rad(&self) -> f64 {
        (self.heading_sq_sum_rad2 / self.robots_seen.max(1) as f64).sqrt()
    }
}

impl SimWorld {
    /// A fault of the simulated world: while blocked, the synthetic camera delivers no frames
    /// (as an unplugged camera), so the station's stall detection and policy apply.
    pub fn set_camera_blocked(&self, blocked: bool) {
        self.2.store(blocked, Ordering::Relaxed);
    }
    pub fn camera_blocked(&self) -> bool {
        self.2.load(Ordering::Relaxed)
    }
    pub fn set(&self, id: u16, p: TruePose) {
        if let Ok(mut m) = self.0.lock() {
            m.insert(id, p);
        }
    }
    pub fn get(&self, id: u16) -> Option<TruePose> {
        self.0.lock().ok().and_then(|m| m.get(&id).copied())
    }
    pub fn snapshot(&self) -> BTreeMap<u16, TruePose> {
        self.0.lock().map(|m| m.clone()).unwrap_or_default()
    }
    /// The camera's accuracy so far.
    pub fn truth_errors(&self) -> TruthErrors {
        self.1.lock().map(|e| *e).unwrap_or_default()
    }
    /// Adds one frame: the truth it showed and what was detected.
    pub fn add_truth_errors(&self, truth: &BTreeMap<u16, TruePose>, seen: &[Detection]) {
        let Ok(mut e) = self.1.lock() else {
            return;
        };
        e.frames += 1;
        e.robots_truth += truth.len() as u64;
        for d in seen {
            let Some(p) = truth.get(&d.robot_id) else {
                continue;
            };
            let dp = (d.x_m - p.pose.x).hypot(d.y_m - p.pose.y);
            let dth = (d.theta - p.pose.theta)
                .sin()
                .atan2((d.theta - p.pose.theta).cos());
            e.robots_seen += 1;
            e.pos_sq_sum_m2 += dp * dp;
            e.pos_max_m = e.pos_max_m.max(dp);
            e.heading_sq_sum_rad2 += dth * dth;
            e.heading_max_rad = e.heading_max_rad.max(dth.abs());
        }
    }
}

/// One robot seen in a frame, arena coordinates (metres, radians in (-pi, pi]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Detection {
    pub robot_id: u16,
    pub x_m: f64,
    pub y_m: f64,
    pub theta: f64,
    /// Nondimensional time at which the frame was captured.
    pub t_capture: f64,
}

/// Take the frame of tick `seq`. `expect` lists, per robot, the drive sequence whose motion
/// must be visible (lockstep: the camera waits briefly until the simulation applied it).
#[derive(Debug, Clone, Message)]
#[rtype(result = "Vec<Detection>")]
pub struct Capture {
    pub seq: u64,
    pub t: f64,
    pub expect: BTreeMap<u16, u32>,
}

/// The simulated camera.
#[derive(Debug)]
pub struct SimCamera {
    world: SimWorld,
    cfg: CameraConfig,
    rng: ChaCha8Rng,
    delayed: VecDeque<Vec<Detection>>,
    wait: Duration,
}

impl SimCamera {
    pub fn new(world: SimWorld, cfg: CameraConfig, seed: u64, wait: Duration) -> Self {
        Self {
            world,
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x00ca_3e5a),
            delayed: VecDeque::new(),
            wait,
        }
    }
}

impl Actor for SimCamera {
    type Context = Context<Self>;
}

impl Handler<Capture> for SimCamera {
    type Result = MessageResult<Capture>;
    fn handle(&mut self, msg: Capture, _: &mut Context<Self>) -> Self::Result {
        let deadline = Instant::now() + self.wait;
        let mut truth = self.world.snapshot();
        while msg
            .expect
            .iter()
            .any(|(id, s)| truth.get(id).is_some_and(|p| p.applied_seq < *s))
            && Instant::now() < deadline
        {
            std::thread::sleep(Duration::from_micros(100));
            truth = self.world.snapshot();
        }
        let pos = Normal::new(0.0, self.cfg.noise_m.max(1e-300)).ok();
        let rot = Normal::new(0.0, self.cfg.noise_rad.max(1e-300)).ok();
        let mut frame = Vec::new();
        for (id, p) in truth {
            // draw every random number whether or not the robot is dropped, for determinism
            let drop = self.rng.gen::<f64>() < self.cfg.drop_prob;
            let nx = pos.map(|d| d.sample(&mut self.rng)).unwrap_or(0.0);
            let ny = pos.map(|d| d.sample(&mut self.rng)).unwrap_or(0.0);
            let nt = rot.map(|d| d.sample(&mut self.rng)).unwrap_or(0.0);
            if drop {
                continue;
            }
            let theta = (p.pose.theta + nt).sin().atan2((p.pose.theta + nt).cos());
            frame.push(Detection {
                robot_id: id,
                x_m: p.pose.x + nx,
                y_m: p.pose.y + ny,
                theta,
                t_capture: msg.t,
            });
        }
        self.delayed.push_back(frame);
        if self.delayed.len() > self.cfg.latency_ticks {
            MessageResult(self.delayed.pop_front().unwrap_or_default())
        } else {
            MessageResult(Vec::new())
        }
    }
}

/// Starts the configured camera source: the simulated tracker, or (feature `vision`) the
/// synthetic / device / file / url camera of [`super::camera_vision`]. Without the feature a
/// vision source is a configuration error naming the fix.
/// `hooks` take the vision camera's stall events and annotated view.
pub fn start_camera(
    cfg: &crate::config::Config,
    world: SimWorld,
    wait: Duration,
    time_unit_s: f64,
    hooks: super::camera_events::CameraHooks,
) -> Result<Recipient<Capture>, super::StationError> {
    use crate::config::CameraSource;
    match cfg.camera.source {
        CameraSource::Simulated => {
            let _ = (time_unit_s, hooks);
            Ok(SimCamera::new(world, cfg.camera.clone(), cfg.seed, wait)
                .start()
                .recipient())
        }
        #[cfg(feature = "vision")]
        _ => super::camera_vision::start(cfg, world, wait, time_unit_s, hooks)
            .map(|(addr, _stats)| addr.recipient()),
        #[cfg(not(feature = "vision"))]
        other => Err(super::StationError::Config(format!(
            "camera.source = \"{}\" needs swarmlab built with `--features vision` \
             (system OpenCV: scripts/install-vision-deps.sh); this binary has only the \
             simulated camera",
            other.as_str()
        ))),
    }
}
