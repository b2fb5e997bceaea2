//! Small types shared by both message directions (strings, wheels, states, error codes).

use serde::{Deserialize, Serialize};

/// Maximum length of the firmware version string in [`crate::Hello`].
pub const FIRMWARE_LEN: usize = 32;
/// Length of a hex-encoded challenge nonce ([`crate::NONCE_BYTES`] bytes).
pub const NONCE_HEX_LEN: usize = 2 * crate::NONCE_BYTES;
/// Length of a hex-encoded HMAC-SHA256 tag.
pub const MAC_HEX_LEN: usize = 2 * crate::MAC_BYTES;
/// Maximum length of free-text detail strings (errors, rejections).
pub const DETAIL_LEN: usize = 64;

/// Firmware version string (`heapless`, so the same type works with and without an allocator).
pub type FirmwareString = heapless::String<FIRMWARE_LEN>;
/// Hex string holding a challenge nonce.
pub type NonceHex = heapless::String<NONCE_HEX_LEN>;
/// Hex string holding an HMAC-SHA256 tag.
pub type MacHex = heapless::String<MAC_HEX_LEN>;
/// Free-text detail string.
pub type Detail = heapless::String<DETAIL_LEN>;

/// Builds a bounded string from `s`, truncating at a character boundary if it is too long.
pub fn bounded<const N: usize>(s: &str) -> heapless::String<N> {
    let mut out = heapless::String::new();
    for c in s.chars() {
        if out.push(c).is_err() {
            break;
        }
    }
    out
}

/// One of the two driven wheels. Index 0 is left, 1 is right in every `[f32; 2]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Wheel {
    /// Left wheel (index 0).
    Left,
    /// Right wheel (index 1).
    Right,
}

impl Wheel {
    /// Index of the wheel in `[left, right]` arrays.
    pub const fn index(self) -> usize {
        match self {
            Wheel::Left => 0,
            Wheel::Right => 1,
        }
    }
}

/// Robot-side operating state reported in telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RobotState {
    /// Connected, no drive command received yet (wheels stopped).
    Idle,
    /// Following drive commands.
    Running,
    /// The 250 ms command watchdog expired, wheels stopped.
    WatchdogStop,
    /// Commanded to stop by the station.
    Stopped,
    /// A calibration spin is in progress.
    Calibrating,
}

/// Error codes a robot reports with [`crate::RobotToStation::Error`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// A received line exceeded [`crate::MAX_LINE`].
    LineTooLong,
    /// A received line was not valid UTF-8.
    InvalidUtf8,
    /// A received line was not a valid message.
    Malformed,
    /// A valid message that is not allowed in the current link state.
    Unexpected,
    /// A message with a value out of range (non-finite speed, stale sequence, ...).
    InvalidValue,
    /// The robot cannot answer the challenge (no secret configured, bad nonce).
    AuthUnavailable,
    /// The calibration store failed.
    Storage,
}

/// Why the station refuses a robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RejectReason {
    /// The robot id is not in the station's configured robot list.
    UnknownRobot,
    /// The robot speaks another protocol version.
    ProtocolMismatch,
    /// The challenge response was wrong or missing.
    AuthFailed,
    /// A newer connection with the same robot id replaced this one.
    Replaced,
    /// Too many connections or connection attempts.
    Busy,
    /// Protocol violation (bad handshake order, too many errors, handshake too slow).
    ProtocolError,
    /// `hello` geometry outside the documented ranges ([`crate::plausible`]).
    Implausible,
    /// Too many lines failed their integrity check (bad tag or replayed counter).
    Integrity,
    /// The peer sent faster than the station processes (backpressure budget exceeded).
    Flood,
    /// The handshake did not finish within the deadline.
    Timeout,
}

/// Calibration of one wheel as measured by the station: pulse trim and gain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WheelTrim {
    /// Offset of the stop pulse from the nominal 1500 us, in microseconds.
    #[serde(deserialize_with = "crate::common::finite::f32")]
    pub trim_us: f32,
    /// Multiplier on the nominal pulse-per-speed slope (1.0 = nominal).
    #[serde(deserialize_with = "crate::common::finite::f32")]
    pub gain: f32,
}

impl Default for WheelTrim {
    fn default() -> Self {
        Self {
            trim_us: 0.0,
            gain: 1.0,
        }
    }
}

/// Deserializers that reject non-finite numbers (serde-json-core reads `null` as NaN and
/// `1e39` overflows to infinity; neither may reach a motor).
pub(crate) mod finite {
    use serde::{Deserialize, Deserializer};

    fn check<E: serde::de::Error>(v: f32) -> Result<f32, E> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(E::custom("non-finite number"))
        }
    }

    pub(crate) fn f32<'de, D: Deserializer<'de>>(d: D) -> Result<f32, D::Error> {
        check(<f32 as Deserialize>::deserialize(d)?)
    }

    pub(crate) fn pair<'de, D: Deserializer<'de>>(d: D) -> Result<[f32; 2], D::Error> {
        let [a, b] = <[f32; 2] as Deserialize>::deserialize(d)?;
        Ok([check(a)?, check(b)?])
    }
}
