//! Estimator actor: detections to robot poses in arena coordinates. Per robot an alpha-beta
//! filter on position, heading unwrapping, a velocity estimate, prediction over dropped
//! frames up to a timeout, after which the robot is reported lost (and found again later).

use std::collections::BTreeMap;
use std::f64::consts::PI;

use actix::prelude::*;

use super::camera::Detection;
use crate::config::CameraConfig;
use crate::robotics::Pose;

/// A frame's detections for tick `seq` at time `t`.
#[derive(Debug, Clone, Message)]
#[rtype(result = "Vec<RobotEstimate>")]
pub struct Detections {
    pub seq: u64,
    pub t: f64,
    pub items: Vec<Detection>,
}

/// Track status of a robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackStatus {
    /// Seen this frame.
    Tracked,
    /// Not seen, predicted from the last estimate.
    Predicted,
    /// Unseen for longer than the timeout.
    Lost,
}

/// Estimated state of one robot.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RobotEstimate {
    pub robot_id: u16,
    /// Pose with unwrapped heading.
    pub pose: Pose,
    /// Velocity estimate, m/s.
    pub vel: [f64; 2],
    pub status: TrackStatus,
}

#[derive(Debug, Clone, Copy)]
struct Track {
    pose: Pose,
    vel: [f64; 2],
    last_t: f64,
    seen_t: f64,
    lost: bool,
}

/// The estimator.
#[derive(Debug)]
pub struct Estimator {
    cfg: CameraConfig,
    /// Seconds per nondimensional time unit.
    time_unit_s: f64,
    tracks: BTreeMap<u16, Track>,
}

impl Estimator {
    pub fn new(cfg: CameraConfig, time_unit_s: f64) -> Self {
        Self {
            cfg,
            time_unit_s,
            tracks: BTreeMap::new(),
        }
    }

    /// Pure update (also used by tests).
    pub fn update(&mut self, t: f64, items: &[Detection]) -> Vec<RobotEstimate> {
        let seen: BTreeMap<u16, &Detection> = items.iter().map(|d| (d.robot_id, d)).collect();
        for (id, d) in &seen {
            // a capture older than the track (time restarted) starts the track afresh
            if self
                .tracks
                .get(id)
                .is_some_and(|tr| d.t_capture < tr.last_t)
            {
                self.tracks.remove(id);
            }
            match self.tracks.get_mut(id) {
                None => {
                    self.tracks.insert(
                        *id,
                        Track {
                            pose: Pose {
                                x: d.x_m,
                                y: d.y_m,
                                theta: d.theta,
                            },
                            vel: [0.0; 2],
                            last_t: d.t_capture,
                            seen_t: d.t_capture,
                            lost: false,
                        },
                    );
                }
                Some(tr) => {
                    let dt = ((d.t_capture - tr.last_t) * self.time_unit_s).max(1e-9);
                    let px = tr.pose.x + tr.vel[0] * dt;
                    let py = tr.pose.y + tr.vel[1] * dt;
                    let (rx, ry) = (d.x_m - px, d.y_m - py);
                    let (a, b) = (self.cfg.alpha, self.cfg.beta);
                    tr.pose.x = px + a * rx;
                    tr.pose.y = py + a * ry;
                    tr.vel[0] += b * rx / dt;
                    tr.vel[1] += b * ry / dt;
                    // unwrap: move the measured heading to the branch nearest the estimate
                    let mut dth = d.theta - tr.pose.theta;
                    dth -= 2.0 * PI * (dth / (2.0 * PI)).round();
                    tr.pose.theta += a * dth;
                    tr.last_t = d.t_capture;
                    tr.seen_t = d.t_capture;
                    if tr.lost {
                        tr.lost = false;
                        tr.vel = [0.0; 2];
                        tr.pose = Pose {
                            x: d.x_m,
                            y: d.y_m,
                            theta: tr.pose.theta,
                        };
                    }
                }
            }
        }
        let mut out = Vec::with_capacity(self.tracks.len());
        for (id, tr) in self.tracks.iter_mut() {
            let status = if seen.contains_key(id) {
                TrackStatus::Tracked
            } else if (t - tr.seen_t) * self.time_unit_s > self.cfg.lost_timeout_s {
                tr.lost = true;
                TrackStatus::Lost
            } else {
                let dt = (t - tr.last_t) * self.time_unit_s;
                tr.pose.x += tr.vel[0] * dt;
                tr.pose.y += tr.vel[1] * dt;
                tr.last_t = t;
                TrackStatus::Predicted
            };
            out.push(RobotEstimate {
                robot_id: *id,
                pose: tr.pose,
                vel: tr.vel,
                status,
            });
        }
        out
    }
}

impl Actor for Estimator {
    type Context = Context<Self>;
}

impl Handler<Detections> for Estimator {
    type Result = MessageResult<Detections>;
    fn handle(&mut self, msg: Detections, _: &mut Context<Self>) -> Self::Result {
        MessageResult(self.update(msg.t, &msg.items))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unwraps_heading_predicts_then_loses() {
        let cfg = CameraConfig {
            alpha: 1.0,
            beta: 0.5,
            lost_timeout_s: 0.2,
            ..CameraConfig::default()
        };
        let mut e = Estimator::new(cfg, 5.0);
        let det = |t: f64, x: f64, th: f64| Detection {
            robot_id: 1,
            x_m: x,
            y_m: 0.0,
            theta: th,
            t_capture: t,
        };
        e.update(0.0, &[det(0.0, 0.0, 3.1)]);
        let r = e.update(0.01, &[det(0.01, 0.005, -3.1)]);
        assert!(r[0].pose.theta > 3.1, "{:?}", r[0].pose);
        let r = e.update(0.02, &[]);
        assert_eq!(r[0].status, TrackStatus::Predicted);
        let r = e.update(0.2, &[]);
        assert_eq!(r[0].status, TrackStatus::Lost);
        let r = e.update(0.21, &[det(0.21, 0.3, 0.0)]);
        assert_eq!(r[0].status, TrackStatus::Tracked);
    }

    #[test]
    fn time_restarting_at_zero_starts_the_track_afresh() {
        let mut e = Estimator::new(CameraConfig::default(), 5.0);
        let det = |t: f64, x: f64| Detection {
            robot_id: 1,
            x_m: x,
            y_m: 0.0,
            theta: 0.0,
            t_capture: t,
        };
        for k in 0..50 {
            e.update(10.0 + k as f64 * 0.01, &[det(10.0 + k as f64 * 0.01, 0.5)]);
        }
        // the next trial: t from 0, the robot where the last one left it
        let r = e.update(0.0, &[det(0.0, 0.3)]);
        assert_eq!(r[0].pose.x, 0.3);
        let r = e.update(0.01, &[det(0.01, 0.3)]);
        assert!((r[0].pose.x - 0.3).abs() < 1e-6, "{:?}", r[0]);
        assert!(r[0].vel[0].abs() < 1e-6, "{:?}", r[0]);
    }
}
