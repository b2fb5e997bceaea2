//! Wire protocol shared by the swarmlab station and its robots (real ESP32 firmware and
//! `swarmlab robot-sim`).
//!
//! `#![no_std]` unless the `std` feature is on; no allocator needed. One set of message types
//! serves both sides: strings are [`heapless::String`], so serde-json-core (robot) and
//! serde_json (station, feature `std`) read and write the same lines.
//!
//! # Transport
//!
//! TCP, robot is the client. Newline-delimited JSON: one message per line, UTF-8, terminated by
//! `\n` (`\r\n` accepted, empty lines ignored). A line longer than [`MAX_LINE`] (1024 bytes,
//! without the newline) is rejected and the receiver resynchronises at the next newline. Every
//! message is a JSON object whose **first key is `"type"`**, the snake_case variant name; the
//! payload fields follow in the same object, e.g.
//!
//! ```text
//! {"type":"drive","epoch":0,"seq":42,"v_m_s":0.1,"omega_rad_s":0.5,"wheel_rad_s":[3.07,4.07]}
//! ```
//!
//! Unknown fields are ignored (forward compatibility); unknown types, missing fields, wrong
//! types and non-finite numbers (serialised as `null`) are errors. Receivers answer a bad line
//! with an error (`error` from the robot) and count it; they never crash or drop the link for a
//! single bad line.
//!
//! # Handshake (version 3: mutual authentication, the key proven in the first line)
//!
//! ```text
//! robot                                   station
//!   | --- TCP connect ----------------------> |
//!   | --- hello {robot_id, firmware, protocol,|
//!   |     wheel_radius_m, axle_length_m,      |  unknown id / wrong protocol -> reject, close
//!   |     max_wheel_speed_rad_s, nonce,       |  proof of another key / replayed nonce ->
//!   |     proof} ---------------------------> |  reject {auth_failed}; implausible -> reject
//!   | <-- challenge {nonce, proof} ---------- |  the robot checks the station's proof
//!   | --- auth {mac} -----------------------> |  wrong mac -> reject {auth_failed}, close
//!   | <-- welcome {protocol, tick_hz} ------- |  sealed: from here every line carries a
//!   | <-- drive {epoch, seq,...} (every tick) |  counter and a tag (see [`secure`])
//!   | --- telemetry {ack_epoch, ack_seq,...}> |  after every accepted drive, and >= 5 Hz
//!   | <-- ping {nonce} ---------------------- |
//!   | --- pong {nonce} ---------------------> |
//! ```
//!
//! Each side draws a fresh [`NONCE_BYTES`]-byte nonce per connection; the hello proof, the
//! station's and the robot's proofs, the session key and the per-line tags are HMAC-SHA256 over
//! the robot's key, see [`secure`]. By default that key is derived from the station's master
//! secret and the robot's id ([`keys`]), so it authenticates only that id; a shared fleet secret
//! is an explicit station option. The whole handshake must finish within
//! [`HANDSHAKE_TIMEOUT_MS`]. A station always authenticates (it generates a master secret when
//! none is configured). A station that is refusing newcomers for now sends `reject {busy}`: the
//! robot retries after a short, bounded, jittered delay instead of its exponential backoff.
//!
//! # Drive epochs
//!
//! A connection outlives trials: the station's trial numbers `seq` from its tick (tick + 1) and
//! starts over at every trial. The link therefore owns an `epoch` per connection, starting at 0
//! and raised by one whenever the trial's `seq` does not increase; the robot accepts a `drive`
//! only if `(epoch, seq)` is lexicographically above the last it accepted on this connection,
//! and acknowledges both (`ack_epoch`, `ack_seq`). The station takes an ack of an older epoch as
//! no ack at all, so a new trial never mistakes the previous trial's acks for its own.
//!
//! # Messages
//!
//! Station to robot ([`StationToRobot`]):
//!
//! | type | fields | meaning |
//! |---|---|---|
//! | `welcome` | `protocol: u16, tick_hz: u16` | handshake accepted |
//! | `challenge` | `nonce: hex(16 bytes), proof: hex(32 bytes)` | station's nonce and proof; answer with `auth` |
//! | `drive` | `epoch: u32, seq: u32, v_m_s: f32, omega_rad_s: f32, wheel_rad_s: [f32; 2]` | command, one per tick; `(epoch, seq)` strictly increasing per connection |
//! | `stop` | — | wheels to zero now |
//! | `ping` | `nonce: u32` | answer `pong` |
//! | `calibrate` | `wheel: "left"/"right", pulse_us: u16, duration_ms: u32` | raw calibration spin |
//! | `store_calibration` | `left, right: {trim_us: f32, gain: f32}` | persist calibration |
//! | `reject` | `reason, detail` | refused; the station closes the socket |
//!
//! Robot to station ([`RobotToStation`]):
//!
//! | type | fields | meaning |
//! |---|---|---|
//! | `hello` | `robot_id: u16, firmware: str(32), protocol: u16, wheel_radius_m, axle_length_m, max_wheel_speed_rad_s: f32, nonce: hex(16 bytes), proof: hex(32 bytes)` | introduction with a proof of the robot's key; geometry within [`plausible`] |
//! | `auth` | `mac: hex(32 bytes)` | challenge answer |
//! | `telemetry` | `ack_epoch: u32, ack_seq: u32, t_ms: u32, wheel_speed_rad_s: [f32; 2], battery_v: f32, link_quality: u8 (%), state, rx_errors: u32` | state report |
//! | `pong` | `nonce: u32` | ping answer |
//! | `calibration_report` | `wheel, pulse_us: u16, duration_ms: u32, aborted: bool` | end of a spin |
//! | `calibration_stored` | `ok: bool, left, right: {trim_us, gain}` | calibration in effect |
//! | `error` | `code, detail: str(64)` | the robot could not process a line |
//!
//! Wheel arrays are `[left, right]`, positive values drive the robot forward.
//!
//! # Timing rules
//!
//! - The station sends `drive` at `tick_hz` (20 Hz by default) to every running robot.
//! - **Robot watchdog**: the robot stops its wheels when no valid `drive` arrived for
//!   [`ROBOT_WATCHDOG_MS`] (250 ms), and from boot / reconnect until the first one.
//! - **Station timeout**: the station drops a robot that sent nothing for
//!   [`STATION_SILENCE_MS`] (1 s); the robot likewise treats a silent station as lost after 1 s
//!   and reconnects with exponential backoff (capped).
//! - A handshake must complete within [`HANDSHAKE_TIMEOUT_MS`].
//! - A calibration spin lasts at most [`MAX_CALIBRATION_MS`]; the station suspends `drive` for
//!   that robot meanwhile (a `drive` or `stop` aborts the spin).
//!
//! # Use
//!
//! ```
//! use swarmlab_protocol::{codec, Drive, LineFramer, StationToRobot};
//!
//! let msg = StationToRobot::Drive(Drive { epoch: 0, seq: 1, v_m_s: 0.1, omega_rad_s: 0.0, wheel_rad_s: [3.5, 3.5] });
//! let line = codec::encode_line(&msg).unwrap();
//! let mut framer: LineFramer = LineFramer::new();
//! let (_, event) = framer.push(&line);
//! let text = event.unwrap().unwrap();
//! let back: StationToRobot = codec::decode(text.as_bytes()).unwrap();
//! assert_eq!(back, msg);
//! ```
#![cfg_attr(not(feature = "std"), no_std)]

pub mod auth;
pub mod codec;
mod common;
pub mod crypto;
pub mod keys;
pub mod plausible;
mod robot_to_station;
pub mod secure;
mod station_to_robot;
mod tagged;

pub use auth::{MAC_BYTES, NONCE_BYTES};
pub use codec::{decode, encode, encode_line, CodecError, FrameError, LineFramer, MAX_LINE};
pub use common::{
    bounded, Detail, ErrorCode, FirmwareString, MacHex, NonceHex, RejectReason, RobotState, Wheel,
    WheelTrim, DETAIL_LEN, FIRMWARE_LEN, MAC_HEX_LEN, NONCE_HEX_LEN,
};
pub use robot_to_station::{
    Auth, CalibrationReport, CalibrationStored, ErrorReport, Hello, Pong, RobotToStation, Telemetry,
};
pub use secure::{IntegrityError, Role, Session, TAG_BYTES};
pub use station_to_robot::{
    Calibrate, Challenge, Drive, Ping, Reject, StationToRobot, StoreCalibration, Welcome,
};

/// Protocol version carried in `hello` and `welcome` (3: `hello` carries a proof of the key).
pub const PROTOCOL_VERSION: u16 = 3;
/// Default station tick rate, Hz.
pub const DEFAULT_TICK_HZ: u16 = 20;
/// Robot command watchdog: wheels stop when no valid `drive` arrived for this long, ms.
pub const ROBOT_WATCHDOG_MS: u32 = 250;
/// The station drops a robot silent for this long (and the robot a silent station), ms.
pub const STATION_SILENCE_MS: u32 = 1000;
/// Time allowed from TCP connect to `welcome`, ms (the station may be configured shorter).
pub const HANDSHAKE_TIMEOUT_MS: u32 = 2000;
/// Lines failing their integrity check that a receiver tolerates before closing the link.
pub const INTEGRITY_BUDGET: u32 = 8;
/// Longest calibration spin a robot accepts, ms.
pub const MAX_CALIBRATION_MS: u32 = 10_000;
/// Servo pulse range accepted in `calibrate`, microseconds.
pub const PULSE_RANGE_US: core::ops::RangeInclusive<u16> = 1000..=2000;
