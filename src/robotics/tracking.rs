//! Reference tracking for one unicycle: input/output feedback linearization of a point B ahead
//! of the wheel axle (Siciliano et al., *Robotics*, Sec. 11.6), the reference leash, and the
//! tracking-error metric.
//!
//! With `p_B = p + b (cos theta, sin theta)` the unicycle gives `p_B' = T(theta) [v; omega]`,
//! `T = [[cos, -b sin], [sin, b cos]]`, invertible for `b != 0`. Choosing
//! `u_B = v_ref + K (p_ref - p_B)` and `[v; omega] = T^-1 u_B` makes the error
//! `e = p_ref - p_B` obey `e' = -K e` while the wheels are not saturated.

use nalgebra::Vector2;

use super::error::{non_negative, positive, RobotConfigError};
use super::unicycle::{BodyVelocity, DriveGeometry, Pose, Saturated};

/// Proportional gains of the point-B tracker (1/s), one per arena axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingGains {
    /// Gain on the x error (1/s).
    pub k1: f64,
    /// Gain on the y error (1/s).
    pub k2: f64,
}

impl Default for TrackingGains {
    fn default() -> Self {
        Self { k1: 2.0, k2: 2.0 }
    }
}

/// Tracker configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingConfig {
    /// Feedback gains.
    pub gains: TrackingGains,
    /// Distance of the controlled point B ahead of the axle centre (m). Default 0.05.
    pub b: f64,
    /// Wheel geometry and limits.
    pub drive: DriveGeometry,
    /// Largest allowed distance between the reference and point B before the reference is
    /// pulled back (m). Default 0.25. `f64::INFINITY` disables the leash.
    pub leash_distance: f64,
}

impl Default for TrackingConfig {
    fn default() -> Self {
        Self {
            gains: TrackingGains::default(),
            b: 0.05,
            drive: DriveGeometry::default(),
            leash_distance: 0.25,
        }
    }
}

impl TrackingConfig {
    /// Checks gains, `b`, the drive geometry and the leash distance.
    pub fn validate(&self) -> Result<(), RobotConfigError> {
        positive("gains.k1", self.gains.k1)?;
        positive("gains.k2", self.gains.k2)?;
        positive("b", self.b)?;
        self.drive.validate()?;
        if self.leash_distance != f64::INFINITY {
            non_negative("leash_distance", self.leash_distance)?;
        }
        Ok(())
    }
}

/// Position of the point `b` ahead of the axle centre.
pub fn point_b(pose: &Pose, b: f64) -> Vector2<f64> {
    pose.position() + b * pose.heading()
}

/// Axle-centre position of the robot whose point B is at `p_b`.
pub fn axle_from_point_b(p_b: Vector2<f64>, theta: f64, b: f64) -> Vector2<f64> {
    p_b - b * Vector2::new(theta.cos(), theta.sin())
}

/// Velocity of point B produced by a body command: `T(theta) [v; omega]`.
pub fn point_b_velocity(theta: f64, b: f64, cmd: BodyVelocity) -> Vector2<f64> {
    let (s, c) = theta.sin_cos();
    Vector2::new(c * cmd.v - b * s * cmd.omega, s * cmd.v + b * c * cmd.omega)
}

/// Body command that moves point B with velocity `u_b`: `T(theta)^-1 u_b`.
pub fn body_from_point_b(theta: f64, b: f64, u_b: Vector2<f64>) -> BodyVelocity {
    let (s, c) = theta.sin_cos();
    BodyVelocity {
        v: c * u_b.x + s * u_b.y,
        omega: (-s * u_b.x + c * u_b.y) / b,
    }
}

/// Nominal point-B velocity `u_B = v_ref + K (p_ref - p_B)` (m/s).
pub fn nominal_point_b_velocity(
    cfg: &TrackingConfig,
    pose: &Pose,
    p_ref: Vector2<f64>,
    v_ref: Vector2<f64>,
) -> Vector2<f64> {
    let e = p_ref - point_b(pose, cfg.b);
    v_ref + Vector2::new(cfg.gains.k1 * e.x, cfg.gains.k2 * e.y)
}

/// One tracker evaluation, before any safety filtering.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingOutput {
    /// Nominal point-B velocity (m/s).
    pub u_b: Vector2<f64>,
    /// Body command and wheel speeds after curvature-keeping saturation.
    pub command: Saturated,
    /// Distance from point B to the reference (m).
    pub error: f64,
}

/// Full tracker without safety filter: feedback linearization then wheel saturation.
pub fn track(
    cfg: &TrackingConfig,
    pose: &Pose,
    p_ref: Vector2<f64>,
    v_ref: Vector2<f64>,
) -> TrackingOutput {
    let u_b = nominal_point_b_velocity(cfg, pose, p_ref, v_ref);
    let cmd = body_from_point_b(pose.theta, cfg.b, u_b);
    TrackingOutput {
        u_b,
        command: cfg.drive.saturate(cmd),
        error: tracking_error(pose, cfg.b, p_ref),
    }
}

/// Tracking error: distance from point B to the reference (m).
pub fn tracking_error(pose: &Pose, b: f64, p_ref: Vector2<f64>) -> f64 {
    (p_ref - point_b(pose, b)).norm()
}

/// Pulls `p_ref` onto the disc of radius `max_distance` around `anchor` (the measured point B).
/// Returns the possibly moved reference and whether it was moved.
pub fn leash(p_ref: Vector2<f64>, anchor: Vector2<f64>, max_distance: f64) -> (Vector2<f64>, bool) {
    let d = p_ref - anchor;
    let n = d.norm();
    if n <= max_distance || !n.is_finite() {
        (p_ref, false)
    } else {
        (anchor + d * (max_distance / n), true)
    }
}

/// Running statistics of one robot's tracking error (no allocation).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrackingErrorStats {
    /// Samples seen.
    pub count: u64,
    /// Sum of errors (m).
    pub sum: f64,
    /// Sum of squared errors (m^2).
    pub sum_sq: f64,
    /// Largest error seen (m).
    pub max: f64,
}

impl TrackingErrorStats {
    /// Adds one sample (m).
    pub fn push(&mut self, e: f64) {
        self.count += 1;
        self.sum += e;
        self.sum_sq += e * e;
        self.max = self.max.max(e);
    }

    /// Mean error (m), 0 before any sample.
    pub fn mean(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum / self.count as f64
        }
    }

    /// Root-mean-square error (m), 0 before any sample.
    pub fn rms(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            (self.sum_sq / self.count as f64).sqrt()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT: f64 = 0.05;

    /// Simulates the tracker on an exact unicycle for `t_end` seconds against `reference(t)`
    /// (position, velocity) and returns the largest point-B and axle errors after `t_settle`.
    fn simulate(
        cfg: &TrackingConfig,
        start: Pose,
        reference: impl Fn(f64) -> (Vector2<f64>, Vector2<f64>),
        t_end: f64,
        t_settle: f64,
    ) -> (f64, f64) {
        let mut pose = start;
        let (mut max_b, mut max_axle) = (0.0f64, 0.0f64);
        let steps = (t_end / DT).round() as usize;
        for k in 0..=steps {
            let t = k as f64 * DT;
            let (p, v) = reference(t);
            if t >= t_settle {
                max_b = max_b.max(tracking_error(&pose, cfg.b, p));
                max_axle = max_axle.max((p - pose.position()).norm());
            }
            let out = track(cfg, &pose, p, v);
            pose = pose.integrate_exact(out.command.body, DT);
        }
        (max_b, max_axle)
    }

    #[test]
    fn tracks_a_circle() {
        let cfg = TrackingConfig::default();
        cfg.validate().unwrap();
        // Radius 0.5 m around (1, 1) at 0.2 m/s; robot starts off the circle, facing away.
        let (r, w) = (0.5, 0.4);
        let circle = |t: f64| {
            let a = w * t;
            (
                Vector2::new(1.0 + r * a.cos(), 1.0 + r * a.sin()),
                Vector2::new(-r * w * a.sin(), r * w * a.cos()),
            )
        };
        let (eb, ea) = simulate(&cfg, Pose::new(1.2, 0.9, 3.0), circle, 30.0, 10.0);
        assert!(eb < 0.01, "point-B steady-state error {eb}");
        assert!(ea < cfg.b + 0.01, "axle steady-state error {ea}");
    }

    #[test]
    fn tracks_a_straight_line() {
        let cfg = TrackingConfig::default();
        let v = Vector2::new(0.05, 0.03);
        let line = |t: f64| (Vector2::new(0.2, 0.3) + v * t, v);
        let (eb, ea) = simulate(&cfg, Pose::new(0.4, 0.2, -1.0), line, 30.0, 10.0);
        assert!(eb < 1e-3, "point-B steady-state error {eb}");
        assert!(ea < cfg.b + 0.01, "axle steady-state error {ea}");
    }

    #[test]
    fn fast_reference_saturates_but_error_stays_bounded_with_leash() {
        // A reference faster than the robot: without a leash the error grows without bound.
        let cfg = TrackingConfig::default();
        let v = Vector2::new(1.0, 0.0);
        let mut pose = Pose::new(0.0, 0.0, 0.0);
        let mut p_ref = point_b(&pose, cfg.b);
        for _ in 0..200 {
            p_ref += v * DT;
            let (r, _) = leash(p_ref, point_b(&pose, cfg.b), cfg.leash_distance);
            p_ref = r;
            let out = track(&cfg, &pose, p_ref, v);
            assert!(out.command.wheels.max_abs() <= cfg.drive.max_wheel_speed + 1e-9);
            pose = pose.integrate_exact(out.command.body, DT);
        }
        assert!(tracking_error(&pose, cfg.b, p_ref) <= cfg.leash_distance + v.norm() * DT);
    }

    #[test]
    fn leash_pulls_back_only_when_too_far() {
        let a = Vector2::new(1.0, 1.0);
        let (r, moved) = leash(Vector2::new(1.1, 1.0), a, 0.25);
        assert!(!moved && (r - Vector2::new(1.1, 1.0)).norm() < 1e-12);
        let (r, moved) = leash(Vector2::new(2.0, 1.0), a, 0.25);
        assert!(moved && (r - Vector2::new(1.25, 1.0)).norm() < 1e-12);
    }

    #[test]
    fn config_validation() {
        let d = TrackingConfig::default();
        let c = TrackingConfig { b: 0.0, ..d };
        assert!(c.validate().is_err());
        let mut c = d;
        c.gains.k2 = f64::NAN;
        assert!(c.validate().is_err());
        let c = TrackingConfig {
            leash_distance: f64::INFINITY,
            ..d
        };
        assert!(c.validate().is_ok());
    }

    #[test]
    fn error_stats() {
        let mut s = TrackingErrorStats::default();
        assert_eq!(s.mean(), 0.0);
        s.push(3.0);
        s.push(4.0);
        assert!((s.mean() - 3.5).abs() < 1e-12);
        assert!((s.rms() - (12.5f64).sqrt()).abs() < 1e-12);
        assert_eq!(s.max, 4.0);
    }

    proptest! {
        #[test]
        fn t_inverse_inverts_t(th in -7.0f64..7.0, b in 0.01f64..0.2, ux in -1.0f64..1.0, uy in -1.0f64..1.0) {
            let u = Vector2::new(ux, uy);
            let back = point_b_velocity(th, b, body_from_point_b(th, b, u));
            prop_assert!((back - u).norm() < 1e-9);
        }

        #[test]
        fn leash_never_exceeds_the_distance(px in -5.0f64..5.0, py in -5.0f64..5.0, d in 0.0f64..1.0) {
            let anchor = Vector2::new(0.3, -0.7);
            let (r, _) = leash(Vector2::new(px, py), anchor, d);
            prop_assert!((r - anchor).norm() <= d + 1e-12);
        }

        #[test]
        fn point_b_round_trip(x in -2.0f64..2.0, y in -2.0f64..2.0, th in -7.0f64..7.0) {
            let pose = Pose::new(x, y, th);
            let back = axle_from_point_b(point_b(&pose, 0.05), th, 0.05);
            prop_assert!((back - pose.position()).norm() < 1e-12);
        }
    }
}
