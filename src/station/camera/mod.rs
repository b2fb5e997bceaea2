//! The camera: the source of robot observations, and the messages every camera source shares.
//!
//! This file owns the types all sources and their consumers share ([`Observe`], [`Detection`],
//! the simulated robots' ground truth [`SimWorld`]); the sources live beside it and only import
//! from here: [`sim::SimCamera`] (a simulated tracker with noise, latency and dropped frames)
//! and, with feature `vision`, [`vision::VisionCamera`] (OpenCV on synthetic, device, file or
//! url frames). [`source::start_camera`] picks one from `camera.source`. [`events`] carries
//! stall and recovery events to the trial; [`view`] holds the latest annotated frame for the
//! API (drawn on its own thread by `view_render`).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use actix::prelude::*;

use crate::robotics::Pose;

pub mod events;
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
pub struct Observe {
    pub seq: u64,
    pub t: f64,
    pub expect: BTreeMap<u16, u32>,
}
