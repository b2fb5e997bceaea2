//! Pure robot-side control of the real robots: unicycle kinematics, reference tracking,
//! CBF safety filter and the per-tick [`RobotController`] that chains them
//! (tracking -> safety filter -> wheel saturation). No clock, no I/O: state and references
//! go in, commands come out.

pub mod arena;
pub mod cbf_qp;
pub mod error;
pub mod motor_fit;
pub mod qp_active_set;
pub mod references;
pub mod safety;
pub mod tracking;
pub mod unicycle;
pub mod wheel_odometry;

use nalgebra::Vector2;

pub use arena::Arena;
pub use cbf_qp::QpFailure;
pub use error::{RobotConfigError, SetupError, TickError};
pub use references::{ReferenceShape, ShapedRobot};
pub use safety::{FilterOutcome, SafetyConfig, SafetyFilter, SafetyResult, StopReason};
pub use tracking::{
    leash, point_b, track, tracking_error, TrackingConfig, TrackingErrorStats, TrackingGains,
};
pub use unicycle::{wrap_angle, BodyVelocity, DriveGeometry, Pose, Saturated, WheelSpeeds};

/// Configuration of the whole robot control chain.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerConfig {
    /// Tracker (gains, b, wheel geometry, leash).
    pub tracking: TrackingConfig,
    /// Safety filter (arena, distances, gamma, speed bound).
    pub safety: SafetyConfig,
}

impl ControllerConfig {
    /// Validates both parts.
    pub fn validate(&self) -> Result<(), RobotConfigError> {
        self.tracking.validate()?;
        self.safety.validate(self.tracking.b)
    }
}

/// A robot's reference point (moves with the swarm's velocity field like a virtual agent).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotReference {
    /// Position in arena coordinates (m).
    pub position: Vector2<f64>,
    /// Velocity (m/s).
    pub velocity: Vector2<f64>,
}

/// One robot's output of a tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotCommand {
    /// Body command after safety filter and wheel saturation.
    pub body: BodyVelocity,
    /// Wheel speeds to send (rad/s).
    pub wheels: WheelSpeeds,
    /// Wheel saturation factor in `[0, 1]` (1 = unsaturated).
    pub saturation_scale: f64,
    /// Tracker's point-B velocity before the safety filter (m/s).
    pub nominal_u_b: Vector2<f64>,
    /// Point-B velocity after the safety filter, before saturation (m/s).
    pub safe_u_b: Vector2<f64>,
    /// Distance from point B to the reference before leashing (m).
    pub tracking_error: f64,
    /// True if the reference was pulled back this tick (it was written back to the caller).
    pub leashed: bool,
    /// Why the robot was stopped, if it was.
    pub stop: Option<StopReason>,
}

/// Everything one tick produced, borrowed from the controller's buffers.
#[derive(Debug, Clone, Copy)]
pub struct RobotTickReport<'a> {
    /// One command per robot, in input order.
    pub commands: &'a [RobotCommand],
    /// How the safety QP went.
    pub outcome: FilterOutcome,
    /// Safety QP (active-set) iterations of this tick.
    pub qp_iterations: u32,
}

/// Per-tick controller for a fixed set of real robots.
#[derive(Debug)]
pub struct RobotController {
    cfg: ControllerConfig,
    filter: SafetyFilter,
    p_b: Vec<Vector2<f64>>,
    nominal: Vec<Vector2<f64>>,
    commands: Vec<RobotCommand>,
}

impl RobotController {
    /// Validates `cfg` and builds the buffers and the QP for `n` robots (allocates once).
    pub fn new(cfg: ControllerConfig, n: usize) -> Result<Self, SetupError> {
        cfg.tracking.validate()?;
        let filter = SafetyFilter::new(&cfg.safety, cfg.tracking.b, n)?;
        Ok(Self {
            cfg,
            filter,
            p_b: vec![Vector2::zeros(); n],
            nominal: vec![Vector2::zeros(); n],
            commands: vec![RobotCommand::default(); n],
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// Number of robots.
    pub fn robot_count(&self) -> usize {
        self.commands.len()
    }

    /// One tick. `poses`: measured axle poses (m, rad); `references`: the robots' reference
    /// points, leashed in place to within `leash_distance` of point B; `active[i] == false`
    /// stops robot `i` (lost or disconnected) while it stays an obstacle at its given pose.
    /// Does not allocate.
    pub fn step(
        &mut self,
        poses: &[Pose],
        references: &mut [RobotReference],
        active: &[bool],
    ) -> Result<RobotTickReport<'_>, TickError> {
        let n = self.robot_count();
        for (what, got) in [("poses", poses.len()), ("references", references.len())] {
            if got != n {
                return Err(TickError::CountMismatch {
                    what,
                    expected: n,
                    got,
                });
            }
        }
        let tc = &self.cfg.tracking;
        for i in 0..n {
            let (pose, r) = (&poses[i], &mut references[i]);
            if !pose.is_finite() {
                return Err(TickError::NonFinite {
                    what: "pose",
                    robot: i,
                });
            }
            let p_b = point_b(pose, tc.b);
            let error = (r.position - p_b).norm();
            let (leashed_ref, leashed) = leash(r.position, p_b, tc.leash_distance);
            r.position = leashed_ref;
            self.p_b[i] = p_b;
            self.nominal[i] = tracking::nominal_point_b_velocity(tc, pose, r.position, r.velocity);
            let c = &mut self.commands[i];
            c.tracking_error = error;
            c.leashed = leashed;
            c.nominal_u_b = self.nominal[i];
        }
        let res = self.filter.filter(&self.p_b, &self.nominal, active)?;
        for (i, c) in self.commands.iter_mut().enumerate() {
            c.safe_u_b = res.u[i];
            c.stop = res.stops[i];
            let body = tracking::body_from_point_b(poses[i].theta, tc.b, res.u[i]);
            let s = tc.drive.saturate(body);
            c.body = s.body;
            c.wheels = s.wheels;
            c.saturation_scale = s.scale;
        }
        Ok(RobotTickReport {
            commands: &self.commands,
            outcome: res.outcome,
            qp_iterations: res.iterations,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.05;

    fn starts() -> [Pose; 4] {
        [
            Pose::new(0.3, 0.3, 0.0),
            Pose::new(1.7, 0.3, 2.0),
            Pose::new(1.7, 1.7, -2.5),
            Pose::new(0.3, 1.7, 1.0),
        ]
    }

    /// Closed loop: references drift towards `target` like virtual agents; robots are exact
    /// unicycles. Checks axle-centre distances and the arena at every step.
    fn closed_loop(target: Vector2<f64>, seconds: f64) -> (RobotController, [Pose; 4]) {
        let cfg = ControllerConfig::default();
        let mut ctl = RobotController::new(cfg, 4).unwrap();
        let mut poses = starts();
        let mut refs = poses.map(|p| RobotReference {
            position: point_b(&p, cfg.tracking.b),
            velocity: Vector2::zeros(),
        });
        let min_d = cfg.safety.min_center_distance;
        let inner = cfg.safety.arena.shrunk(cfg.safety.arena_margin);
        let tol = 5e-3;
        let mut min_seen = f64::INFINITY;
        for step in 0..(seconds / DT) as usize {
            for r in refs.iter_mut() {
                let v = 0.5 * (target - r.position);
                r.velocity = if v.norm() > 0.3 {
                    v * (0.3 / v.norm())
                } else {
                    v
                };
            }
            let report = ctl.step(&poses, &mut refs, &[true; 4]).unwrap();
            assert_eq!(report.outcome, FilterOutcome::Solved, "step {step}");
            for (p, c) in poses.iter_mut().zip(report.commands) {
                assert!(c.wheels.max_abs() <= cfg.tracking.drive.max_wheel_speed + 1e-9);
                assert!(c.tracking_error <= cfg.tracking.leash_distance + 0.3 * DT + 1e-9);
                *p = p.integrate_exact(c.body, DT);
            }
            for r in refs.iter_mut() {
                r.position += r.velocity * DT;
            }
            for i in 0..4 {
                let c = poses[i].position();
                let h = inner.barriers(c);
                assert!(h.iter().all(|&v| v >= -tol), "robot {i} out at {step}: {c}");
                for (j, other) in poses.iter().enumerate().skip(i + 1) {
                    let d = (c - other.position()).norm();
                    min_seen = min_seen.min(d);
                    assert!(d >= min_d - tol, "robots {i},{j} at {d} m, step {step}");
                }
            }
        }
        println!("closest axle centres over the run: {min_seen:.4} m (limit {min_d} m)");
        (ctl, poses)
    }

    #[test]
    fn clustering_references_keep_robots_apart() {
        let target = Vector2::new(1.0, 1.0);
        let (ctl, poses) = closed_loop(target, 40.0);
        let d_b = ctl.filter.point_b_distance();
        for p in poses {
            assert!((p.position() - target).norm() < 1.5 * d_b, "ended at {p:?}");
        }
    }

    #[test]
    fn references_leaving_the_arena_do_not_take_robots_out() {
        closed_loop(Vector2::new(-1.0, 2.5), 30.0);
    }

    #[test]
    fn lone_robot_tracks_its_reference() {
        let mut ctl = RobotController::new(ControllerConfig::default(), 1).unwrap();
        let mut pose = [Pose::new(0.8, 1.0, 0.0)];
        let mut r = [RobotReference {
            position: Vector2::new(1.0, 1.2),
            velocity: Vector2::zeros(),
        }];
        let mut e = f64::INFINITY;
        for _ in 0..200 {
            let rep = ctl.step(&pose, &mut r, &[true]).unwrap();
            e = rep.commands[0].tracking_error;
            pose[0] = pose[0].integrate_exact(rep.commands[0].body, DT);
        }
        assert!(e < 1e-3, "error {e}");
    }

    #[test]
    fn far_reference_is_leashed_and_lost_robot_stops() {
        let cfg = ControllerConfig::default();
        let mut ctl = RobotController::new(cfg, 2).unwrap();
        let poses = [Pose::new(0.5, 0.5, 0.0), Pose::new(1.5, 1.5, 0.0)];
        let mut refs = [
            RobotReference {
                position: Vector2::new(1.5, 0.5),
                velocity: Vector2::zeros(),
            },
            RobotReference::default(),
        ];
        let rep = ctl.step(&poses, &mut refs, &[true, false]).unwrap();
        assert!(rep.commands[0].leashed);
        assert!((rep.commands[0].tracking_error - 0.95).abs() < 1e-12);
        let pb = point_b(&poses[0], cfg.tracking.b);
        assert!(((refs[0].position - pb).norm() - cfg.tracking.leash_distance).abs() < 1e-12);
        assert_eq!(rep.commands[1].stop, Some(StopReason::Inactive));
        assert_eq!(rep.commands[1].wheels, WheelSpeeds::ZERO);
        let e = ctl.step(&poses[..1], &mut refs, &[true, true]);
        assert!(matches!(
            e,
            Err(TickError::CountMismatch { what: "poses", .. })
        ));
    }
}
