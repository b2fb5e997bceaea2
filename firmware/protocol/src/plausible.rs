//! Documented ranges for values a robot reports: a `hello` outside them is rejected
//! (`reject {implausible}`), telemetry outside them is counted and not taken as fact.

use crate::robot_to_station::{Hello, Telemetry};

/// Wheel radius a robot may declare, metres.
pub const WHEEL_RADIUS_M: core::ops::RangeInclusive<f32> = 0.005..=0.5;
/// Axle length (wheel contact distance) a robot may declare, metres.
pub const AXLE_LENGTH_M: core::ops::RangeInclusive<f32> = 0.02..=2.0;
/// Maximum wheel speed a robot may declare, rad/s.
pub const MAX_WHEEL_SPEED_RAD_S: core::ops::RangeInclusive<f32> = 0.5..=200.0;
/// Battery voltage a telemetry line may carry, volts (0 means unknown).
pub const BATTERY_V: core::ops::RangeInclusive<f32> = 0.0..=60.0;
/// Reported wheel speeds may exceed the declared maximum by this factor (measurement noise).
pub const WHEEL_SPEED_MARGIN: f32 = 1.5;

/// What is wrong with a `hello`'s geometry, if anything.
pub fn hello_problem(h: &Hello) -> Option<&'static str> {
    if !WHEEL_RADIUS_M.contains(&h.wheel_radius_m) {
        Some("wheel_radius_m outside 0.005..=0.5")
    } else if !AXLE_LENGTH_M.contains(&h.axle_length_m) {
        Some("axle_length_m outside 0.02..=2")
    } else if !MAX_WHEEL_SPEED_RAD_S.contains(&h.max_wheel_speed_rad_s) {
        Some("max_wheel_speed_rad_s outside 0.5..=200")
    } else {
        None
    }
}

/// What is wrong with a telemetry line from a robot that declared `max_wheel_speed_rad_s`.
pub fn telemetry_problem(t: &Telemetry, max_wheel_speed_rad_s: f32) -> Option<&'static str> {
    let wheel_max = max_wheel_speed_rad_s * WHEEL_SPEED_MARGIN;
    if !BATTERY_V.contains(&t.battery_v) {
        Some("battery_v outside 0..=60")
    } else if t.wheel_speed_rad_s.iter().any(|w| w.abs() > wheel_max) {
        Some("wheel speed above 1.5 x the declared maximum")
    } else if t.link_quality > 100 {
        Some("link_quality above 100 %")
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{bounded, RobotState};

    fn hello(r: f32, a: f32, w: f32) -> Hello {
        Hello {
            robot_id: 1,
            firmware: bounded("t"),
            protocol: crate::PROTOCOL_VERSION,
            wheel_radius_m: r,
            axle_length_m: a,
            max_wheel_speed_rad_s: w,
            nonce: bounded("00"),
            proof: bounded("00"),
        }
    }

    #[test]
    fn hello_ranges() {
        assert_eq!(hello_problem(&hello(0.028, 0.085, 14.0)), None);
        assert!(hello_problem(&hello(-1.0, 0.085, 14.0)).is_some());
        assert!(hello_problem(&hello(0.028, 3e38, 14.0)).is_some());
        assert!(hello_problem(&hello(0.028, 0.085, 0.0)).is_some());
    }

    #[test]
    fn telemetry_ranges() {
        let mut t = Telemetry {
            ack_seq: 1,
            ack_epoch: 0,
            t_ms: 0,
            wheel_speed_rad_s: [14.0, -14.0],
            battery_v: 4.9,
            link_quality: 100,
            state: RobotState::Running,
            rx_errors: 0,
        };
        assert_eq!(telemetry_problem(&t, 14.0), None);
        t.battery_v = 3.4e38;
        assert!(telemetry_problem(&t, 14.0).is_some());
        t.battery_v = 5.0;
        t.wheel_speed_rad_s[1] = 30.0;
        assert!(telemetry_problem(&t, 14.0).is_some());
        t.wheel_speed_rad_s[1] = 0.0;
        t.link_quality = 101;
        assert!(telemetry_problem(&t, 14.0).is_some());
    }
}
