//! Unicycle kinematics of one differential-drive robot: pose, drive geometry, (v, omega) <->
//! wheel speeds, curvature-keeping wheel saturation, integration over dt and heading wrapping.
//!
//! Units: metres, seconds, radians; wheel speeds in rad/s; `v` in m/s; `omega` in rad/s.
//! Heading `theta` is measured counter-clockwise from the arena's +x axis.

use std::f64::consts::{PI, TAU};

use nalgebra::Vector2;

use super::error::{positive, RobotConfigError};

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    let w = (a + PI).rem_euclid(TAU) - PI;
    // rem_euclid maps onto [-pi, pi); move the -pi end to +pi.
    if w <= -PI {
        w + TAU
    } else {
        w
    }
}

/// Smallest signed difference `a - b`, wrapped to `(-pi, pi]`.
pub fn angle_diff(a: f64, b: f64) -> f64 {
    wrap_angle(a - b)
}

/// Unwraps a wrapped heading measurement against the previous unwrapped heading: returns the
/// angle equal to `wrapped` modulo 2 pi that is closest to `previous`.
pub fn unwrap_angle(previous: f64, wrapped: f64) -> f64 {
    previous + angle_diff(wrapped, previous)
}

/// Pose of the wheel-axle centre in arena coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Pose {
    /// x of the axle centre (m).
    pub x: f64,
    /// y of the axle centre (m).
    pub y: f64,
    /// Heading (rad), not necessarily wrapped.
    pub theta: f64,
}

impl Pose {
    /// A pose from its components.
    pub const fn new(x: f64, y: f64, theta: f64) -> Self {
        Self { x, y, theta }
    }

    /// Axle-centre position (m).
    pub fn position(&self) -> Vector2<f64> {
        Vector2::new(self.x, self.y)
    }

    /// Unit heading vector `(cos theta, sin theta)`.
    pub fn heading(&self) -> Vector2<f64> {
        Vector2::new(self.theta.cos(), self.theta.sin())
    }

    /// The same pose with its heading wrapped to `(-pi, pi]`.
    pub fn wrapped(&self) -> Self {
        Self {
            theta: wrap_angle(self.theta),
            ..*self
        }
    }

    /// True if every component is finite.
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }

    /// Exact integration of the unicycle with constant `(v, omega)` held over `dt` (zero-order
    /// hold). Uses the `sinc` form so it is exact and smooth through `omega = 0`.
    pub fn integrate_exact(&self, cmd: BodyVelocity, dt: f64) -> Self {
        let dth = cmd.omega * dt;
        let mid = self.theta + 0.5 * dth;
        let chord = cmd.v * dt * sinc(0.5 * dth);
        Self {
            x: self.x + chord * mid.cos(),
            y: self.y + chord * mid.sin(),
            theta: self.theta + dth,
        }
    }

    /// Classic RK4 step of the unicycle with constant `(v, omega)` over `dt` (for cross-checks
    /// and for callers that later want state-dependent inputs).
    pub fn integrate_rk4(&self, cmd: BodyVelocity, dt: f64) -> Self {
        let f = |th: f64| (cmd.v * th.cos(), cmd.v * th.sin(), cmd.omega);
        let k1 = f(self.theta);
        let k2 = f(self.theta + 0.5 * dt * k1.2);
        let k3 = f(self.theta + 0.5 * dt * k2.2);
        let k4 = f(self.theta + dt * k3.2);
        let c = dt / 6.0;
        Self {
            x: self.x + c * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0),
            y: self.y + c * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1),
            theta: self.theta + c * (k1.2 + 2.0 * k2.2 + 2.0 * k3.2 + k4.2),
        }
    }
}

/// `sin(x) / x`, with a Taylor series near zero.
fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        1.0 - x * x / 6.0
    } else {
        x.sin() / x
    }
}

/// Body-frame velocity command of a unicycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodyVelocity {
    /// Forward speed of the axle centre (m/s).
    pub v: f64,
    /// Turn rate (rad/s, counter-clockwise positive).
    pub omega: f64,
}

impl BodyVelocity {
    /// A command from its components.
    pub const fn new(v: f64, omega: f64) -> Self {
        Self { v, omega }
    }

    /// The zero command.
    pub const ZERO: Self = Self { v: 0.0, omega: 0.0 };
}

/// Wheel angular speeds (rad/s), positive driving the robot forward.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelSpeeds {
    /// Left wheel (rad/s).
    pub left: f64,
    /// Right wheel (rad/s).
    pub right: f64,
}

impl WheelSpeeds {
    /// Wheel speeds from their components.
    pub const fn new(left: f64, right: f64) -> Self {
        Self { left, right }
    }

    /// Both wheels stopped.
    pub const ZERO: Self = Self {
        left: 0.0,
        right: 0.0,
    };

    /// Largest absolute wheel speed (rad/s).
    pub fn max_abs(&self) -> f64 {
        self.left.abs().max(self.right.abs())
    }
}

/// A command after wheel-level saturation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Saturated {
    /// Body command implied by the saturated wheel speeds.
    pub body: BodyVelocity,
    /// Saturated wheel speeds (rad/s).
    pub wheels: WheelSpeeds,
    /// Factor in `(0, 1]` applied to both wheels (1 when nothing saturated).
    pub scale: f64,
}

/// Differential-drive geometry and limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveGeometry {
    /// Wheel radius (m). Default 0.028 (56 mm wheels).
    pub wheel_radius: f64,
    /// Distance between the two wheel contact points (m). Default 0.10.
    pub axle_length: f64,
    /// Largest wheel speed either wheel may be commanded (rad/s). Default 14.
    pub max_wheel_speed: f64,
}

impl Default for DriveGeometry {
    fn default() -> Self {
        Self {
            wheel_radius: 0.028,
            axle_length: 0.10,
            max_wheel_speed: 14.0,
        }
    }
}

impl DriveGeometry {
    /// Checks that every field is finite and positive.
    pub fn validate(&self) -> Result<(), RobotConfigError> {
        positive("wheel_radius", self.wheel_radius)?;
        positive("axle_length", self.axle_length)?;
        positive("max_wheel_speed", self.max_wheel_speed)
    }

    /// Top forward speed with both wheels at the limit (m/s).
    pub fn max_linear_speed(&self) -> f64 {
        self.wheel_radius * self.max_wheel_speed
    }

    /// Largest speed of a point `b` ahead of the axle that is reachable in every direction:
    /// the radius of the disc inscribed in the wheel-limit diamond
    /// `|v| + |omega| L / 2 <= r w_max` mapped to `(v, b omega)` (m/s).
    pub fn max_point_speed(&self, b: f64) -> f64 {
        let ratio = self.axle_length / (2.0 * b);
        self.max_linear_speed() / (1.0 + ratio * ratio).sqrt()
    }

    /// Wheel speeds that realise `cmd` (no saturation).
    pub fn to_wheels(&self, cmd: BodyVelocity) -> WheelSpeeds {
        let half = 0.5 * self.axle_length * cmd.omega;
        WheelSpeeds {
            left: (cmd.v - half) / self.wheel_radius,
            right: (cmd.v + half) / self.wheel_radius,
        }
    }

    /// Body command produced by the given wheel speeds.
    pub fn to_body(&self, w: WheelSpeeds) -> BodyVelocity {
        BodyVelocity {
            v: 0.5 * self.wheel_radius * (w.right + w.left),
            omega: self.wheel_radius * (w.right - w.left) / self.axle_length,
        }
    }

    /// Scales both wheels by the same factor so neither exceeds `max_wheel_speed`; the ratio of
    /// the wheel speeds, hence the curvature `omega / v`, is unchanged. Non-finite input stops.
    pub fn saturate_wheels(&self, w: WheelSpeeds) -> (WheelSpeeds, f64) {
        if !(w.left.is_finite() && w.right.is_finite()) {
            return (WheelSpeeds::ZERO, 0.0);
        }
        let m = w.max_abs();
        if m <= self.max_wheel_speed {
            (w, 1.0)
        } else {
            let s = self.max_wheel_speed / m;
            (WheelSpeeds::new(w.left * s, w.right * s), s)
        }
    }

    /// `to_wheels`, then curvature-keeping saturation, then back to the body command.
    pub fn saturate(&self, cmd: BodyVelocity) -> Saturated {
        let (wheels, scale) = self.saturate_wheels(self.to_wheels(cmd));
        Saturated {
            body: self.to_body(wheels),
            wheels,
            scale,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const EPS: f64 = 1e-9;

    #[test]
    fn wrap_angle_fixed_points() {
        assert!((wrap_angle(PI) - PI).abs() < EPS);
        assert!((wrap_angle(-PI) - PI).abs() < EPS);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < EPS);
        assert!(wrap_angle(TAU).abs() < EPS);
        assert!((wrap_angle(-0.5) + 0.5).abs() < EPS);
    }

    #[test]
    fn straight_and_pure_rotation_integrate_exactly() {
        let p = Pose::new(1.0, 2.0, 0.0).integrate_exact(BodyVelocity::new(0.3, 0.0), 2.0);
        assert!((p.x - 1.6).abs() < EPS && (p.y - 2.0).abs() < EPS && p.theta.abs() < EPS);
        let q = Pose::new(1.0, 2.0, 0.5).integrate_exact(BodyVelocity::new(0.0, 1.0), 0.25);
        assert!((q.x - 1.0).abs() < EPS && (q.y - 2.0).abs() < EPS);
        assert!((q.theta - 0.75).abs() < EPS);
    }

    #[test]
    fn exact_integration_closes_a_circle() {
        // v = 0.2, omega = 0.4: radius 0.5, period 2 pi / 0.4.
        let cmd = BodyVelocity::new(0.2, 0.4);
        let steps = 1000;
        let dt = TAU / 0.4 / steps as f64;
        let mut p = Pose::new(0.0, 0.0, 0.0);
        for _ in 0..steps {
            p = p.integrate_exact(cmd, dt);
        }
        assert!(p.x.abs() < 1e-9 && p.y.abs() < 1e-9);
        assert!((wrap_angle(p.theta)).abs() < 1e-9);
    }

    #[test]
    fn defaults_give_the_papers_top_speed() {
        let g = DriveGeometry::default();
        g.validate().unwrap();
        assert!((g.max_linear_speed() - 0.392).abs() < 1e-12);
        assert!(g.max_point_speed(0.05) < g.max_linear_speed());
    }

    #[test]
    fn invalid_geometry_is_rejected() {
        let g = DriveGeometry {
            wheel_radius: 0.0,
            ..DriveGeometry::default()
        };
        assert!(matches!(
            g.validate(),
            Err(RobotConfigError::NotPositive {
                name: "wheel_radius",
                ..
            })
        ));
    }

    #[test]
    fn saturation_of_non_finite_stops() {
        let g = DriveGeometry::default();
        let s = g.saturate(BodyVelocity::new(f64::NAN, 0.0));
        assert_eq!(s.wheels, WheelSpeeds::ZERO);
        assert_eq!(s.scale, 0.0);
    }

    proptest! {
        #[test]
        fn wrap_angle_is_in_range_and_congruent(a in -1e4f64..1e4) {
            let w = wrap_angle(a);
            prop_assert!(w > -PI && w <= PI);
            let k = (a - w) / TAU;
            prop_assert!((k - k.round()).abs() < 1e-7);
        }

        #[test]
        fn angle_diff_is_antisymmetric_mod_2pi(a in -10.0f64..10.0, b in -10.0f64..10.0) {
            let d1 = angle_diff(a, b);
            let d2 = angle_diff(b, a);
            prop_assert!(wrap_angle(d1 + d2).abs() < 1e-9);
            prop_assert!(d1.abs() <= PI);
        }

        #[test]
        fn unwrap_follows_continuous_heading(start in -5.0f64..5.0, steps in prop::collection::vec(-3.0f64..3.0, 1..50)) {
            // Heading changes smaller than pi between samples are recovered exactly.
            let mut truth = start;
            let mut unwrapped = start;
            for d in steps {
                truth += d;
                unwrapped = unwrap_angle(unwrapped, wrap_angle(truth));
                prop_assert!((unwrapped - truth).abs() < 1e-8);
            }
        }

        #[test]
        fn wheels_body_round_trip(v in -1.0f64..1.0, w in -20.0f64..20.0) {
            let g = DriveGeometry::default();
            let b = g.to_body(g.to_wheels(BodyVelocity::new(v, w)));
            prop_assert!((b.v - v).abs() < 1e-9 && (b.omega - w).abs() < 1e-9);
        }

        #[test]
        fn saturation_keeps_curvature(v in -3.0f64..3.0, w in -60.0f64..60.0,
                                       r in 0.01f64..0.05, l in 0.05f64..0.2, wmax in 1.0f64..30.0) {
            let g = DriveGeometry { wheel_radius: r, axle_length: l, max_wheel_speed: wmax };
            let cmd = BodyVelocity::new(v, w);
            let s = g.saturate(cmd);
            prop_assert!(s.wheels.max_abs() <= wmax * (1.0 + 1e-12));
            prop_assert!(s.scale > 0.0 && s.scale <= 1.0);
            // Same direction in (v, omega) space: cross product zero, dot product >= 0.
            let cross = s.body.v * cmd.omega - s.body.omega * cmd.v;
            prop_assert!(cross.abs() <= 1e-9 * (1.0 + v.abs() + w.abs()).powi(2));
            prop_assert!(s.body.v * cmd.v + s.body.omega * cmd.omega >= -1e-12);
            prop_assert!((s.body.v - s.scale * v).abs() < 1e-9);
            prop_assert!((s.body.omega - s.scale * w).abs() < 1e-9);
            // Unsaturated commands pass through unchanged.
            if g.to_wheels(cmd).max_abs() <= wmax {
                prop_assert_eq!(s.scale, 1.0);
            }
        }

        #[test]
        fn rk4_matches_exact_integration(v in -0.5f64..0.5, w in -10.0f64..10.0, th in -4.0f64..4.0) {
            let p = Pose::new(0.3, -0.2, th);
            let cmd = BodyVelocity::new(v, w);
            let a = p.integrate_exact(cmd, 0.05);
            let b = p.integrate_rk4(cmd, 0.05);
            prop_assert!((a.x - b.x).abs() < 1e-6 && (a.y - b.y).abs() < 1e-6);
            prop_assert!((a.theta - b.theta).abs() < 1e-12);
        }
    }
}
