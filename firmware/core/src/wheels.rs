//! Differential-drive kinematics, curvature-keeping saturation, per-wheel calibration and the
//! FS90R servo pulse/duty mapping.
//!
//! Wheel arrays are `[left, right]`; positive speeds drive the robot forward. The servo's
//! mounting direction is a calibration detail (`inverted`), not a sign convention.

use swarmlab_protocol::WheelTrim;

/// Absolute value without libm (keeps the crate free of float intrinsics).
fn fabs(x: f32) -> f32 {
    if x < 0.0 {
        -x
    } else {
        x
    }
}

/// Robot geometry and limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Wheel radius, metres (28 mm on the paper's 56 mm wheels).
    pub wheel_radius_m: f32,
    /// Distance between the wheels' contact points, metres.
    pub axle_length_m: f32,
    /// Maximum wheel angular speed, rad/s (FS90R: about 14 rad/s unloaded).
    pub max_wheel_speed_rad_s: f32,
}

impl Default for Geometry {
    fn default() -> Self {
        Self {
            wheel_radius_m: 0.028,
            axle_length_m: 0.085,
            max_wheel_speed_rad_s: 14.0,
        }
    }
}

impl Geometry {
    /// Wheel angular speeds `[left, right]` (rad/s) for a linear speed `v` (m/s) and an
    /// angular speed `omega` (rad/s), without saturation.
    pub fn twist_to_wheels(&self, v_m_s: f32, omega_rad_s: f32) -> [f32; 2] {
        let half = 0.5 * self.axle_length_m * omega_rad_s;
        [
            (v_m_s - half) / self.wheel_radius_m,
            (v_m_s + half) / self.wheel_radius_m,
        ]
    }

    /// Linear and angular speed `(v, omega)` produced by wheel speeds `[left, right]`.
    pub fn wheels_to_twist(&self, wheels: [f32; 2]) -> (f32, f32) {
        let [l, r] = wheels;
        let v = 0.5 * self.wheel_radius_m * (l + r);
        let omega = self.wheel_radius_m * (r - l) / self.axle_length_m;
        (v, omega)
    }

    /// Saturated wheel speeds for (v, omega): see [`saturate`].
    pub fn drive(&self, v_m_s: f32, omega_rad_s: f32) -> [f32; 2] {
        saturate(
            self.twist_to_wheels(v_m_s, omega_rad_s),
            self.max_wheel_speed_rad_s,
        )
    }
}

/// Scales both wheel speeds by the same factor so neither exceeds `max` in magnitude; the
/// ratio of the two (the path's curvature) is kept. Non-finite input gives `[0, 0]`.
pub fn saturate(wheels: [f32; 2], max: f32) -> [f32; 2] {
    let [l, r] = wheels;
    if !l.is_finite() || !r.is_finite() || !max.is_finite() || max <= 0.0 {
        return [0.0, 0.0];
    }
    let m = fabs(l).max(fabs(r));
    if m <= max {
        return wheels;
    }
    let k = max / m;
    [l * k, r * k]
}

/// Calibration of one wheel's servo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelCalibration {
    /// Offset of the actual stop pulse from the nominal one, microseconds.
    pub trim_us: f32,
    /// Multiplier on the nominal pulse-per-speed slope.
    pub gain: f32,
    /// Half-width of the servo's dead band around stop, microseconds: any non-zero command
    /// is pushed past it so small speeds still move the wheel.
    pub deadband_us: f32,
    /// The servo is mounted mirrored: a forward wheel speed needs a pulse below stop.
    pub inverted: bool,
}

impl WheelCalibration {
    /// Nominal calibration with the given direction.
    pub const fn nominal(inverted: bool) -> Self {
        Self {
            trim_us: 0.0,
            gain: 1.0,
            deadband_us: 0.0,
            inverted,
        }
    }

    /// Applies trim and gain measured by the station.
    pub fn with_trim(self, trim: WheelTrim) -> Self {
        Self {
            trim_us: trim.trim_us,
            gain: trim.gain,
            ..self
        }
    }

    /// The trim and gain part.
    pub fn trim(&self) -> WheelTrim {
        WheelTrim {
            trim_us: self.trim_us,
            gain: self.gain,
        }
    }
}

/// Calibration of both wheels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// `[left, right]`.
    pub wheels: [WheelCalibration; 2],
}

impl Default for Calibration {
    /// Nominal, left servo normal and right servo mirrored (both mounted facing outwards).
    fn default() -> Self {
        Self {
            wheels: [
                WheelCalibration::nominal(false),
                WheelCalibration::nominal(true),
            ],
        }
    }
}

/// Accepted range of a trim, microseconds.
pub const TRIM_RANGE_US: f32 = 200.0;
/// Accepted range of a gain.
pub const GAIN_RANGE: (f32, f32) = (0.2, 5.0);

/// Validates trim and gain sent by the station.
pub fn valid_trim(t: &WheelTrim) -> bool {
    t.trim_us.is_finite()
        && fabs(t.trim_us) <= TRIM_RANGE_US
        && t.gain.is_finite()
        && t.gain >= GAIN_RANGE.0
        && t.gain <= GAIN_RANGE.1
}

/// Continuous-rotation servo model (Feetech FS90R by default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServoModel {
    /// PWM period, microseconds (20 000 = 50 Hz).
    pub period_us: u16,
    /// Nominal stop pulse, microseconds.
    pub stop_us: f32,
    /// Pulse offset from stop that gives `speed_at_span_rad_s`, microseconds.
    pub span_us: f32,
    /// Wheel speed at `stop_us + span_us`, rad/s.
    pub speed_at_span_rad_s: f32,
    /// Shortest pulse ever output, microseconds.
    pub min_us: u16,
    /// Longest pulse ever output, microseconds.
    pub max_us: u16,
}

impl Default for ServoModel {
    fn default() -> Self {
        Self {
            period_us: 20_000,
            stop_us: 1500.0,
            span_us: 500.0,
            speed_at_span_rad_s: 14.0,
            min_us: 1000,
            max_us: 2000,
        }
    }
}

impl ServoModel {
    /// Pulse width for a wheel speed, through the wheel's calibration, clamped to
    /// `[min_us, max_us]`. Zero (and any non-finite input) gives the trimmed stop pulse.
    pub fn pulse_for_speed(&self, speed_rad_s: f32, cal: &WheelCalibration) -> u16 {
        let stop = self.stop_us + cal.trim_us;
        let mut delta = 0.0;
        if speed_rad_s.is_finite() && speed_rad_s != 0.0 {
            delta = speed_rad_s * self.span_us / self.speed_at_span_rad_s * cal.gain;
            if cal.inverted {
                delta = -delta;
            }
            if delta > 0.0 {
                delta += cal.deadband_us;
            } else {
                delta -= cal.deadband_us;
            }
        }
        self.clamp_pulse(stop + delta)
    }

    /// Wheel speed that a pulse produces according to the same calibration (inverse of
    /// [`ServoModel::pulse_for_speed`], exact up to rounding, zero inside the dead band).
    pub fn speed_for_pulse(&self, pulse_us: u16, cal: &WheelCalibration) -> f32 {
        let mut delta = f32::from(pulse_us) - (self.stop_us + cal.trim_us);
        if fabs(delta) <= cal.deadband_us + 0.5 {
            return 0.0;
        }
        if delta > 0.0 {
            delta -= cal.deadband_us;
        } else {
            delta += cal.deadband_us;
        }
        if cal.inverted {
            delta = -delta;
        }
        let gain = if cal.gain > 0.0 { cal.gain } else { 1.0 };
        delta * self.speed_at_span_rad_s / self.span_us / gain
    }

    /// Wheel speed of an *uncalibrated* nominal servo driven with `pulse_us`, positive for
    /// pulses above stop (a simulation of the physical servo can use this).
    pub fn nominal_speed(&self, pulse_us: u16) -> f32 {
        (f32::from(pulse_us) - self.stop_us) * self.speed_at_span_rad_s / self.span_us
    }

    /// Clamps and rounds a pulse width.
    pub fn clamp_pulse(&self, pulse_us: f32) -> u16 {
        let lo = f32::from(self.min_us);
        let hi = f32::from(self.max_us);
        let p = if pulse_us.is_finite() {
            pulse_us.clamp(lo, hi)
        } else {
            self.stop_us.clamp(lo, hi)
        };
        // p is in [lo, hi] with lo >= 0, so adding 0.5 and truncating rounds to nearest.
        (p + 0.5) as u16
    }

    /// Stop pulse of a wheel, microseconds.
    pub fn stop_pulse(&self, cal: &WheelCalibration) -> u16 {
        self.clamp_pulse(self.stop_us + cal.trim_us)
    }

    /// Duty value for `pulse_us` on a PWM whose full scale is `max_duty`.
    pub fn duty_for_pulse(&self, pulse_us: u16, max_duty: u16) -> u16 {
        let period = u32::from(self.period_us.max(1));
        let p = u32::from(pulse_us).min(period);
        let duty = (p * u32::from(max_duty) + period / 2) / period;
        u16::try_from(duty).unwrap_or(max_duty)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32, tol: f32) -> bool {
        fabs(a - b) <= tol
    }

    #[test]
    fn kinematics_invert() {
        let g = Geometry::default();
        let w = g.twist_to_wheels(0.2, 1.0);
        let (v, om) = g.wheels_to_twist(w);
        assert!(close(v, 0.2, 1e-6) && close(om, 1.0, 1e-5));
        // turning left (omega > 0) spins the right wheel faster
        assert!(w[1] > w[0]);
        let straight = g.twist_to_wheels(0.14, 0.0);
        assert!(close(straight[0], 5.0, 1e-5) && close(straight[1], 5.0, 1e-5));
    }

    #[test]
    fn saturation_keeps_curvature() {
        let g = Geometry::default();
        for &(v, om) in &[
            (0.5, 2.0),
            (1.0, -3.0),
            (-0.8, 0.5),
            (0.0, 40.0),
            (0.39, 0.0),
        ] {
            let raw = g.twist_to_wheels(v, om);
            let sat = g.drive(v, om);
            let m = fabs(sat[0]).max(fabs(sat[1]));
            assert!(m <= g.max_wheel_speed_rad_s + 1e-4, "{sat:?}");
            // same ratio -> same curvature omega / v
            assert!(
                close(sat[0] * raw[1], sat[1] * raw[0], 1e-3),
                "{raw:?} {sat:?}"
            );
            let (v1, om1) = g.wheels_to_twist(sat);
            if v != 0.0 {
                assert!(close(om1 / v1, om / v, 1e-3));
            }
            // the faster wheel is at the limit
            if fabs(raw[0]).max(fabs(raw[1])) > g.max_wheel_speed_rad_s {
                assert!(close(m, g.max_wheel_speed_rad_s, 1e-4));
            }
        }
        assert_eq!(saturate([3.0, -4.0], 14.0), [3.0, -4.0]);
        assert_eq!(saturate([f32::NAN, 1.0], 14.0), [0.0, 0.0]);
        assert_eq!(saturate([f32::INFINITY, 1.0], 14.0), [0.0, 0.0]);
    }

    #[test]
    fn pulse_mapping_nominal() {
        let s = ServoModel::default();
        let c = WheelCalibration::nominal(false);
        assert_eq!(s.pulse_for_speed(0.0, &c), 1500);
        assert_eq!(s.pulse_for_speed(14.0, &c), 2000);
        assert_eq!(s.pulse_for_speed(-14.0, &c), 1000);
        assert_eq!(s.pulse_for_speed(7.0, &c), 1750);
        assert_eq!(s.pulse_for_speed(100.0, &c), 2000, "clamped");
        assert_eq!(s.pulse_for_speed(-100.0, &c), 1000, "clamped");
        assert_eq!(s.pulse_for_speed(f32::NAN, &c), 1500);
        let inv = WheelCalibration::nominal(true);
        assert_eq!(s.pulse_for_speed(7.0, &inv), 1250);
        assert!(close(s.speed_for_pulse(1250, &inv), 7.0, 1e-4));
    }

    #[test]
    fn pulse_mapping_with_calibration() {
        let s = ServoModel::default();
        let c = WheelCalibration {
            trim_us: 10.0,
            gain: 1.2,
            deadband_us: 20.0,
            inverted: false,
        };
        assert_eq!(s.pulse_for_speed(0.0, &c), 1510);
        assert_eq!(s.stop_pulse(&c), 1510);
        // 1 rad/s -> 35.71 us * 1.2 = 42.86, + 20 deadband -> 1572.86
        assert_eq!(s.pulse_for_speed(1.0, &c), 1573);
        assert_eq!(s.pulse_for_speed(-1.0, &c), 1447);
        assert!(close(s.speed_for_pulse(1573, &c), 1.0, 0.02));
        assert_eq!(s.speed_for_pulse(1515, &c), 0.0, "inside dead band");
        // a tiny command still leaves the dead band
        assert!(s.pulse_for_speed(0.01, &c) >= 1530);
    }

    #[test]
    fn duty_cycle() {
        let s = ServoModel::default();
        assert_eq!(s.duty_for_pulse(1500, 20_000), 1500);
        assert_eq!(s.duty_for_pulse(1500, 65_535), 4915);
        assert_eq!(s.duty_for_pulse(1000, 1023), 51);
        assert_eq!(s.duty_for_pulse(2000, 8191), 819);
        assert_eq!(s.duty_for_pulse(u16::MAX, 100), 100);
    }

    #[test]
    fn trim_validation() {
        assert!(valid_trim(&WheelTrim::default()));
        assert!(!valid_trim(&WheelTrim {
            trim_us: 500.0,
            gain: 1.0
        }));
        assert!(!valid_trim(&WheelTrim {
            trim_us: 0.0,
            gain: 0.0
        }));
        assert!(!valid_trim(&WheelTrim {
            trim_us: f32::NAN,
            gain: 1.0
        }));
    }
}
