//! The simulated camera actor: observes the simulated robots' true poses (a shared
//! [`SimWorld`]: the station's own simulated robots and those whose pose streams it receives)
//! with configurable noise, latency and dropped frames, and emits the same [`Detection`]s the
//! OpenCV camera does.

use std::collections::VecDeque;
use std::time::Duration;

use actix::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::{Detection, Observe, SimWorld};
use crate::config::CameraConfig;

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

impl Handler<Observe> for SimCamera {
    type Result = MessageResult<Observe>;
    fn handle(&mut self, msg: Observe, _: &mut Context<Self>) -> Self::Result {
        let truth = self.world.snapshot_after(&msg.expect, self.wait);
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
