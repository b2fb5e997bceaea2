//! Messages sent by the station to a robot (`StationToRobot`).

use serde::{Deserialize, Serialize};

use crate::common::{Detail, MacHex, NonceHex, RejectReason, Wheel, WheelTrim};
use crate::tagged::tagged_deserialize;

/// Handshake accepted: the robot may run. Sent after `hello` (or after a correct `auth`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Welcome {
    /// Protocol version the station speaks (must equal [`crate::PROTOCOL_VERSION`]).
    pub protocol: u16,
    /// Rate at which the station sends `drive` commands, in Hz (20 by default).
    pub tick_hz: u16,
}

/// Authentication challenge: the station's nonce and its proof of the secret; the robot checks
/// the proof and answers with `auth`; see [`crate::secure`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Challenge {
    /// [`crate::NONCE_BYTES`] random bytes, lower-case hex.
    pub nonce: NonceHex,
    /// The station's proof, lower-case hex.
    pub proof: MacHex,
}

/// Drive command, one per station tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Drive {
    /// Drive epoch: set by the station's link, raised whenever `seq` starts over (a new trial on
    /// the same connection). The robot accepts a drive only if `(epoch, seq)` is above the last
    /// one it accepted on this connection (lexicographically).
    pub epoch: u32,
    /// Strictly increasing within an epoch (the trial's tick + 1).
    pub seq: u32,
    /// Linear velocity of the axle centre, m/s.
    #[serde(deserialize_with = "crate::common::finite::f32")]
    pub v_m_s: f32,
    /// Angular velocity, rad/s (counter-clockwise positive).
    #[serde(deserialize_with = "crate::common::finite::f32")]
    pub omega_rad_s: f32,
    /// Wheel angular speeds `[left, right]` in rad/s implied by (v, omega) with the robot's
    /// geometry, already saturated by the station. Positive drives the robot forward.
    #[serde(deserialize_with = "crate::common::finite::pair")]
    pub wheel_rad_s: [f32; 2],
}

/// Keep-alive and round-trip measurement; the robot answers `pong` with the same nonce.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ping {
    /// Opaque value echoed by the robot.
    pub nonce: u32,
}

/// Calibration spin: drive one wheel with a raw servo pulse for a duration (the other wheel
/// stopped), then report with `calibration_report`. Drive commands must be suspended for that
/// robot while the spin runs; `stop` or a `drive` aborts it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Calibrate {
    /// Wheel to spin.
    pub wheel: Wheel,
    /// Raw servo pulse width in microseconds, 1000..=2000 (calibration trim/gain not applied).
    pub pulse_us: u16,
    /// Duration of the spin in milliseconds, at most [`crate::MAX_CALIBRATION_MS`].
    pub duration_ms: u32,
}

/// Store the trim and gain the station fitted for both wheels (persisted on the robot).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StoreCalibration {
    /// Left wheel.
    pub left: WheelTrim,
    /// Right wheel.
    pub right: WheelTrim,
}

/// The station refuses or ends the connection; it closes the socket after sending this.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reject {
    /// Machine-readable reason.
    pub reason: RejectReason,
    /// Human-readable detail (may be empty).
    pub detail: Detail,
}

/// Every message the station sends to a robot. On the wire: `{"type":"<snake_case variant>", ..payload fields}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum StationToRobot {
    /// Handshake accepted.
    Welcome(Welcome),
    /// Authentication challenge.
    Challenge(Challenge),
    /// Drive command.
    Drive(Drive),
    /// Stop the wheels now (until the next `drive`).
    Stop,
    /// Round-trip probe.
    Ping(Ping),
    /// Calibration spin request.
    Calibrate(Calibrate),
    /// Store per-wheel calibration.
    StoreCalibration(StoreCalibration),
    /// Connection refused / ended.
    Reject(Reject),
}

tagged_deserialize!(
    StationToRobot, "a station-to-robot message",
    newtype {
        Welcome => Welcome,
        Challenge => Challenge,
        Drive => Drive,
        Ping => Ping,
        Calibrate => Calibrate,
        StoreCalibration => StoreCalibration,
        Reject => Reject,
    }
    unit { Stop }
);
