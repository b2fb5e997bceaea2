//! The camera: the source of robot observations, and the messages every camera source shares.
//!
//! This file owns the types all sources and their consumers share ([`Observe`], [`Detection`],
//! the simulated robots' ground truth [`SimWorld`]); the sources live beside it and only import
//! from here: [`sim::SimCamera`] (a simulated tracker with noise, latency and dropped frames),
//! [`poses::PoseCamera`] (the poses of authenticated pose streams as detections: motion
//! capture) and, with feature `vision`, [`vision::VisionCamera`] (OpenCV on synthetic, device,
//! file or url frames). [`source::start_camera`] picks one from `camera.source`.
//! [`pose_stream`] is the station's listener for pose streams (and `robot-sim`'s publisher):
//! it writes what it receives into the [`SimWorld`], so simulated robots in other processes
//! are observed as the station's own are. [`events`] carries stall and recovery events to the
//! trial; [`view`] holds the latest annotated frame for the API (drawn on its own thread by
//! `view_render`).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use actix::prelude::*;

use crate::robotics::Pose;

pub mod events;
pub mod pose_stream;
pub mod poses;
pub mod sim;
pub mod source;
pub mod view;
#[cfg(feature = "vision")]
mod view_render;
#[cfg(feature = "vision")]
pub mod vision;
#[cfg(feature = "vision")]
mod vision_config;
#[cfg(feature = "vision")]
mod vision_worker;

/// Ground truth of one simulated robot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TruePose {
    pub pose: Pose,
    /// Sequence of the last drive command whose motion is included in `pose`.
    pub applied_seq: u32,
}

/// Who writes a robot's entry of the [`SimWorld`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// A simulated robot in the station's process.
    Local,
    /// The pose stream of connection `conn`; its last pose arrived at `at`.
    Streamed { conn: u64, at: Instant },
}

/// One robot of the simulated world.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Entry {
    truth: TruePose,
    origin: Origin,
}

/// Ground truth shared by the simulated robots (writers: the station's own, and the pose
/// streams of robots simulated elsewhere) and the cameras that observe it, the camera's
/// accuracy against it (written by cameras that measure it), and a camera fault of the
/// simulated world (see [`SimWorld::set_camera_blocked`]).
#[derive(Debug, Clone, Default)]
pub struct SimWorld(
    Arc<Mutex<BTreeMap<u16, Entry>>>,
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
    /// Robot `id` simulated in this process is at `p`.
    pub fn set(&self, id: u16, p: TruePose) {
        self.put(id, p, Origin::Local);
    }

    /// Robot `id`'s pose stream `conn` received `p` now.
    pub fn set_streamed(&self, id: u16, p: TruePose, conn: u64) {
        let at = Instant::now();
        self.put(id, p, Origin::Streamed { conn, at });
    }

    fn put(&self, id: u16, truth: TruePose, origin: Origin) {
        if let Ok(mut m) = self.0.lock() {
            m.insert(id, Entry { truth, origin });
        }
    }

    /// Pose stream `conn` of robot `id` ended: the robot leaves the world (unless another
    /// writer has taken its entry over).
    pub fn remove_streamed(&self, id: u16, conn: u64) {
        if let Ok(mut m) = self.0.lock() {
            if m.get(&id)
                .is_some_and(|e| matches!(e.origin, Origin::Streamed { conn: c, .. } if c == conn))
            {
                m.remove(&id);
            }
        }
    }

    pub fn get(&self, id: u16) -> Option<TruePose> {
        self.0.lock().ok().and_then(|m| m.get(&id).map(|e| e.truth))
    }

    /// Every robot's truth, whoever simulates it.
    pub fn snapshot(&self) -> BTreeMap<u16, TruePose> {
        self.0
            .lock()
            .map(|m| m.iter().map(|(id, e)| (*id, e.truth)).collect())
            .unwrap_or_default()
    }

    /// The robots whose poses came by pose stream, each with when its last pose arrived.
    pub fn streamed(&self) -> BTreeMap<u16, (TruePose, Instant)> {
        self.0
            .lock()
            .map(|m| {
                m.iter()
                    .filter_map(|(id, e)| match e.origin {
                        Origin::Streamed { at, .. } => Some((*id, (e.truth, at))),
                        Origin::Local => None,
                    })
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Waits up to `wait` until every robot of `read()` named in `expect` shows the motion of
    /// its expected drive sequence (lockstep), then returns `read()`.
    pub fn read_after<T>(
        &self,
        expect: &BTreeMap<u16, u32>,
        wait: Duration,
        read: impl Fn(&Self) -> BTreeMap<u16, T>,
        applied: impl Fn(&T) -> u32,
    ) -> BTreeMap<u16, T> {
        let deadline = Instant::now() + wait;
        let mut truth = read(self);
        while expect
            .iter()
            .any(|(id, s)| truth.get(id).is_some_and(|p| applied(p) < *s))
            && Instant::now() < deadline
        {
            std::thread::sleep(Duration::from_micros(100));
            truth = read(self);
        }
        truth
    }

    /// [`SimWorld::snapshot`] once the expected drives show (see [`SimWorld::read_after`]).
    pub fn snapshot_after(
        &self,
        expect: &BTreeMap<u16, u32>,
        wait: Duration,
    ) -> BTreeMap<u16, TruePose> {
        self.read_after(expect, wait, Self::snapshot, |p| p.applied_seq)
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
pub struct Observe {
    pub seq: u64,
    pub t: f64,
    pub expect: BTreeMap<u16, u32>,
}
