//! Messages sent by a robot to the station (`RobotToStation`).

use serde::{Deserialize, Serialize};

use crate::common::{
    Detail, ErrorCode, FirmwareString, MacHex, NonceHex, RobotState, Wheel, WheelTrim,
};
use crate::tagged::tagged_deserialize;

/// First message on every connection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// Robot id, must be in the station's configured robot list.
    pub robot_id: u16,
    /// Firmware version string.
    pub firmware: FirmwareString,
    /// Protocol version ([`crate::PROTOCOL_VERSION`]).
    pub protocol: u16,
    /// Wheel radius in metres.
    #[serde(deserialize_with = "crate::common::finite::f32")]
    pub wheel_radius_m: f32,
    /// Distance between the wheel contact points in metres.
    #[serde(deserialize_with = "crate::common::finite::f32")]
    pub axle_length_m: f32,
    /// Maximum wheel angular speed in rad/s.
    #[serde(deserialize_with = "crate::common::finite::f32")]
    pub max_wheel_speed_rad_s: f32,
    /// The robot's fresh random nonce for this connection ([`crate::NONCE_BYTES`] bytes, hex).
    pub nonce: NonceHex,
    /// The robot's proof of its key over `nonce` and `robot_id` (see [`crate::secure`]),
    /// lower-case hex: checked by the station before it keeps the connection.
    pub proof: MacHex,
}

/// Answer to a `challenge`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Auth {
    /// The robot's proof of the secret (see [`crate::secure`]), lower-case hex.
    pub mac: MacHex,
}

/// Sent after every accepted `drive` and at least every 200 ms while running.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    /// Sequence number of the last accepted `drive` (0 before the first).
    pub ack_seq: u32,
    /// Epoch of that `drive` (0 before the first).
    pub ack_epoch: u32,
    /// Robot uptime in milliseconds (wraps after ~49 days).
    pub t_ms: u32,
    /// Wheel angular speeds `[left, right]` in rad/s currently applied (after saturation,
    /// watchdog and servo limits); measured speeds if the robot has encoders.
    #[serde(deserialize_with = "crate::common::finite::pair")]
    pub wheel_speed_rad_s: [f32; 2],
    /// Battery voltage in volts (0 if unknown).
    #[serde(deserialize_with = "crate::common::finite::f32")]
    pub battery_v: f32,
    /// Fraction of expected drive commands received over the last second, 0..=100 %.
    pub link_quality: u8,
    /// Operating state.
    pub state: RobotState,
    /// Lines rejected by the robot's decoder since the connection started.
    pub rx_errors: u32,
}

/// Answer to `ping`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Pong {
    /// The nonce of the `ping`.
    pub nonce: u32,
}

/// End of a calibration spin.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CalibrationReport {
    /// Wheel that was spun.
    pub wheel: Wheel,
    /// Raw pulse applied, microseconds.
    pub pulse_us: u16,
    /// Time the pulse was actually applied, milliseconds.
    pub duration_ms: u32,
    /// True if the spin was cut short (stop, drive, link loss).
    pub aborted: bool,
}

/// Answer to `store_calibration`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CalibrationStored {
    /// True if the values were accepted and persisted.
    pub ok: bool,
    /// Left wheel calibration now in effect.
    pub left: WheelTrim,
    /// Right wheel calibration now in effect.
    pub right: WheelTrim,
}

/// Something the robot could not process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReport {
    /// Machine-readable code.
    pub code: ErrorCode,
    /// Human-readable detail (may be empty).
    pub detail: Detail,
}

/// Every message a robot sends to the station. On the wire: `{"type":"<snake_case variant>", ..payload fields}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum RobotToStation {
    /// Introduction.
    Hello(Hello),
    /// Challenge answer.
    Auth(Auth),
    /// Periodic state.
    Telemetry(Telemetry),
    /// Ping answer.
    Pong(Pong),
    /// Calibration spin finished.
    CalibrationReport(CalibrationReport),
    /// Calibration stored.
    CalibrationStored(CalibrationStored),
    /// Error report.
    Error(ErrorReport),
}

tagged_deserialize!(
    RobotToStation, "a robot-to-station message",
    newtype {
        Hello => Hello,
        Auth => Auth,
        Telemetry => Telemetry,
        Pong => Pong,
        CalibrationReport => CalibrationReport,
        CalibrationStored => CalibrationStored,
        Error => ErrorReport,
    }
    unit {}
);
