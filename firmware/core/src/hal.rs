//! Hardware traits the core runs on: embedded-hal 1.0 PWM plus small traits of its own.
//!
//! The two servo channels are [`SetDutyCycle`] (embedded-hal 1.0) at 50 Hz. Everything else is
//! a trait defined here, small enough to implement on an ESP32, on host mocks ([`crate::mock`])
//! and on a simulation (`swarmlab robot-sim`).

pub use embedded_hal::pwm::SetDutyCycle;

use crate::wheels::Calibration;

/// Monotonic time source.
pub trait Clock {
    /// Microseconds since an arbitrary epoch (boot); never goes backwards.
    fn now_us(&self) -> u64;
    /// Milliseconds since the same epoch.
    fn now_ms(&self) -> u64 {
        self.now_us() / 1000
    }
}

/// Battery voltage measurement.
pub trait BatteryAdc {
    /// Error of the ADC driver.
    type Error: core::fmt::Debug;
    /// Battery voltage in volts (after any divider correction).
    fn read_volts(&mut self) -> Result<f32, Self::Error>;
}

/// State of the stream's connection as seen by the driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConnectStatus {
    /// No connection and none in progress.
    Disconnected,
    /// A connection attempt is in progress.
    Connecting,
    /// Connected; reads and writes may proceed.
    Connected,
    /// The last connection attempt failed.
    Failed,
}

/// Errors of a [`ByteStream`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamError {
    /// The peer closed the connection or it broke.
    Closed,
    /// Not connected.
    NotConnected,
    /// Any other driver error.
    Io,
}

/// A non-blocking TCP client socket to the station.
///
/// No call may block for long: `read` returns `Ok(0)` when no data is available and `write`
/// returns `Ok(0)` when the send buffer is full. End of stream is `Err(StreamError::Closed)`.
pub trait ByteStream {
    /// Starts connecting to the station (may complete immediately or later, see [`ByteStream::status`]).
    fn connect(&mut self) -> Result<(), StreamError>;
    /// Current connection status.
    fn status(&mut self) -> ConnectStatus;
    /// Reads available bytes into `buf`; `Ok(0)` means none are available now.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, StreamError>;
    /// Writes some of `buf`; returns how many bytes were accepted (`Ok(0)`: try later).
    fn write(&mut self, buf: &[u8]) -> Result<usize, StreamError>;
    /// Closes the connection (idempotent).
    fn close(&mut self);
}

/// The status LED.
pub trait StatusLed {
    /// Switches the LED on or off.
    fn set(&mut self, on: bool);
}

/// Errors of a [`CalibrationStore`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StoreError {
    /// Persisting failed.
    Io,
}

/// Non-volatile storage of the wheel calibration (NVS on the ESP32).
pub trait CalibrationStore {
    /// The stored calibration, if any.
    fn load(&mut self) -> Option<Calibration>;
    /// Persists a calibration.
    fn store(&mut self, calibration: &Calibration) -> Result<(), StoreError>;
}

/// A store that keeps nothing (for robots without persistence, e.g. simulations).
#[derive(Debug, Default, Clone, Copy)]
pub struct NoStore;

impl CalibrationStore for NoStore {
    fn load(&mut self) -> Option<Calibration> {
        None
    }
    fn store(&mut self, _calibration: &Calibration) -> Result<(), StoreError> {
        Ok(())
    }
}

/// An LED that is not there.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoLed;

impl StatusLed for NoLed {
    fn set(&mut self, _on: bool) {}
}

/// A battery that always reads the same voltage.
#[derive(Debug, Clone, Copy)]
pub struct FixedBattery(pub f32);

impl BatteryAdc for FixedBattery {
    type Error = core::convert::Infallible;
    fn read_volts(&mut self) -> Result<f32, Self::Error> {
        Ok(self.0)
    }
}
