//! The robot side of swarmlab: a `no_std`, allocation-free core shared by the ESP32 firmware
//! (`firmware/esp32`) and the simulated robot (`swarmlab robot-sim`).
//!
//! All logic lives here and is tested on the host; a board crate only implements the traits in
//! [`hal`]. The wire protocol is [`swarmlab_protocol`] (re-exported as [`protocol`]).
//!
//! | module | concern |
//! |---|---|
//! | [`hal`] | hardware traits: [`SetDutyCycle`](hal::SetDutyCycle) servos, [`Clock`](hal::Clock), [`BatteryAdc`](hal::BatteryAdc), [`ByteStream`](hal::ByteStream), [`StatusLed`](hal::StatusLed), [`CalibrationStore`](hal::CalibrationStore) |
//! | [`watchdog`] | wheels stop 250 ms after the last valid drive, and until the first |
//! | [`wheels`] | (v, omega) → wheel speeds, curvature-keeping saturation, calibration, FS90R pulses and duty |
//! | [`link`] | connection state machine with capped exponential backoff |
//! | [`telemetry`] | link quality and battery monitor |
//! | [`led`] | LED pattern per state |
//! | [`calibration`] | calibration spins requested by the station |
//! | [`robot`] | [`Robot`]: everything behind one `poll(now_ms)` |
//! | `mock` (feature `std`) | host mocks of the traits |
//! | `std_net` (feature `std`) | `TcpByteStream` over `std::net::TcpStream`, `StdClock` |
//!
//! # Running the core on a host (robot-sim recipe)
//!
//! Enable the `std` feature. Build a [`RobotConfig`], a [`Hardware`] with a
//! `std_net::TcpByteStream` and PWM channels of your own (any [`SetDutyCycle`](hal::SetDutyCycle);
//! the simulation can ignore them), then call [`Robot::poll`] every few milliseconds with a
//! monotonic time in ms. Each poll returns [`Outputs`]: `wheel_rad_s` are the wheel angular
//! speeds `[left, right]` (rad/s, forward positive) now applied, already zero when the
//! watchdog, the link or a `stop` holds the wheels. A unicycle model integrates
//! `(v, omega) = geometry.wheels_to_twist(wheel_rad_s)` until the next poll (add noise,
//! latency or servo dynamics there). `pulse_us` gives the servo pulses if the model prefers
//! to simulate the servo itself ([`ServoModel::nominal_speed`](wheels::ServoModel::nominal_speed)).
//!
//! ```no_run
//! # #[cfg(feature = "std")] {
//! use swarmlab_robot_core::hal::{FixedBattery, NoLed, NoStore};
//! use swarmlab_robot_core::hal::Clock;
//! use swarmlab_robot_core::mock::MockPwm;
//! use swarmlab_robot_core::std_net::{StdClock, TcpByteStream};
//! use swarmlab_robot_core::{Hardware, Robot, RobotConfig, Secret};
//!
//! let mut cfg = RobotConfig::new(3);
//! // the robot's own key: `swarmlab link key --id 3` on the station prints it
//! cfg.secret = Secret::new(b"2084d2152ce90da0ad3254b232deaba17a17797346651bf645f27d6b2533051f");
//! let hw = Hardware {
//!     stream: TcpByteStream::new("127.0.0.1:7400".parse().unwrap()),
//!     left: MockPwm::new(20_000),
//!     right: MockPwm::new(20_000),
//!     battery: FixedBattery(5.0),
//!     led: NoLed,
//!     store: NoStore,
//! };
//! let geometry = cfg.geometry;
//! let mut robot = Robot::new(cfg, hw);
//! let clock = StdClock::new();
//! let (mut x, mut y, mut th) = (0.0f32, 0.0f32, 0.0f32);
//! let mut last = clock.now_ms();
//! loop {
//!     let now = clock.now_ms();
//!     let out = robot.poll(now);
//!     let dt = (now - last) as f32 / 1000.0;
//!     last = now;
//!     let (v, w) = geometry.wheels_to_twist(out.wheel_rad_s);
//!     x += v * th.cos() * dt;
//!     y += v * th.sin() * dt;
//!     th += w * dt;
//!     std::thread::sleep(std::time::Duration::from_millis(5));
//! }
//! # }
//! ```
//!
//! The robot connects on the first poll, sends `hello` with a proof of its key, checks the
//! station's proof in its `challenge` and answers it, and after `welcome` follows `drive`
//! commands, sending `telemetry` after each and at least every 200 ms. When the station goes
//! silent for 1 s or closes the socket, it reconnects after 250 ms, 500 ms, ... up to 8 s; after
//! `reject {busy}` it comes back after 100 to 300 ms (uniformly random) without touching that
//! backoff.
#![cfg_attr(not(any(test, feature = "std")), no_std)]

pub mod calibration;
pub mod hal;
pub mod led;
pub mod link;
#[cfg(any(test, feature = "std"))]
pub mod mock;
pub mod robot;
#[cfg(feature = "std")]
pub mod std_net;
pub mod telemetry;
pub mod watchdog;
pub mod wheels;

pub use robot::{DriveSource, Hardware, Outputs, Robot, RobotConfig, RobotStats, Secret};
pub use swarmlab_protocol as protocol;
pub use wheels::{Calibration, Geometry, ServoModel, WheelCalibration};
