//! `camera.source = "poses"`: the camera is the pose streams (motion capture such as
//! OptiTrack or Vicon through a bridge, or `robot-sim`): each robot's newest received pose is
//! its detection, as measured, with no noise added. A pose is a detection once, in the first
//! frame after it arrived, and only while it is fresher than `camera.stall_timeout_ms`; its
//! capture time is the frame's time less the pose's age (real time).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use actix::prelude::*;

use super::{Detection, Observe, SimWorld, TruePose};

/// The pose-stream camera.
#[derive(Debug)]
pub struct PoseCamera {
    world: SimWorld,
    /// Lockstep: how long a frame waits for the expected drives to show.
    wait: Duration,
    /// Poses older than this are not detections.
    fresh: Duration,
    /// Seconds per nondimensional time unit (0: lockstep, capture time is the frame's).
    time_unit_s: f64,
    /// When the last pose taken as a detection arrived, per robot.
    taken: BTreeMap<u16, Instant>,
}

impl PoseCamera {
    /// `time_unit_s` converts a pose's age to nondimensional time (`None`: lockstep, where
    /// the wall clock does not pace the trial).
    pub fn new(world: SimWorld, wait: Duration, fresh: Duration, time_unit_s: Option<f64>) -> Self {
        Self {
            world,
            wait,
            fresh,
            time_unit_s: time_unit_s.unwrap_or(0.0),
            taken: BTreeMap::new(),
        }
    }

    /// The frame at time `t` of the poses in `streamed` (as of `now`).
    fn frame(
        &mut self,
        t: f64,
        now: Instant,
        streamed: &BTreeMap<u16, (TruePose, Instant)>,
    ) -> Vec<Detection> {
        let mut out = Vec::with_capacity(streamed.len());
        for (id, (p, at)) in streamed {
            let age = now.saturating_duration_since(*at);
            if age > self.fresh || self.taken.get(id) == Some(at) {
                continue;
            }
            self.taken.insert(*id, *at);
            let th = p.pose.theta;
            let lag = if self.time_unit_s > 0.0 {
                age.as_secs_f64() / self.time_unit_s
            } else {
                0.0
            };
            out.push(Detection {
                robot_id: *id,
                x_m: p.pose.x,
                y_m: p.pose.y,
                theta: th.sin().atan2(th.cos()),
                t_capture: t - lag,
            });
        }
        out
    }
}

impl Actor for PoseCamera {
    type Context = Context<Self>;
}

impl Handler<Observe> for PoseCamera {
    type Result = MessageResult<Observe>;
    fn handle(&mut self, msg: Observe, _: &mut Context<Self>) -> Self::Result {
        let streamed =
            self.world
                .read_after(&msg.expect, self.wait, SimWorld::streamed, |(p, _)| {
                    p.applied_seq
                });
        MessageResult(self.frame(msg.t, Instant::now(), &streamed))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robotics::Pose;

    fn truth(x: f64) -> TruePose {
        TruePose {
            pose: Pose {
                x,
                y: -x,
                theta: 4.0,
            },
            applied_seq: 0,
        }
    }

    #[test]
    fn each_fresh_pose_is_one_detection_as_received() {
        let mut cam = PoseCamera::new(
            SimWorld::default(),
            Duration::ZERO,
            Duration::from_millis(250),
            Some(0.5),
        );
        let t0 = Instant::now();
        let now = t0 + Duration::from_millis(100);
        let mut s = BTreeMap::from([(1, (truth(0.25), t0)), (2, (truth(0.5), now))]);
        let d = cam.frame(3.0, now, &s);
        assert_eq!(d.len(), 2);
        assert_eq!((d[0].robot_id, d[0].x_m, d[0].y_m), (1, 0.25, -0.25));
        assert!((d[0].theta - (4.0 - 2.0 * std::f64::consts::PI)).abs() < 1e-12);
        // 100 ms old at 0.5 s per time unit: captured 0.2 time units before the frame
        assert!((d[0].t_capture - 2.8).abs() < 1e-9, "{}", d[0].t_capture);
        assert_eq!(d[1].t_capture, 3.0);
        // the same poses again: no new detection
        assert!(cam.frame(3.1, now, &s).is_empty());
        // a new pose of robot 1 is; robot 2's pose has gone stale
        let later = now + Duration::from_millis(300);
        s.insert(1, (truth(0.3), later));
        let d = cam.frame(3.2, later, &s);
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].robot_id, 1);
    }
}
