//! Camera actor: the source of robot observations. Here a simulated tracker that observes the
//! simulated robots' true poses (a shared [`SimWorld`]) with configurable noise, latency and
//! dropped frames, and emits the same `Detection`s the OpenCV camera will.

use std::collections::{BTreeMap, VecDeque};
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

/// Ground truth shared by the simulated robots (writers) and the simulated camera (reader).
#[derive(Debug, Clone, Default)]
pub struct SimWorld(Arc<Mutex<BTreeMap<u16, TruePose>>>);

impl SimWorld {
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
