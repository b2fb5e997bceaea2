//! Host mocks of the hardware traits (feature `std` or tests).

extern crate std;

use core::cell::Cell;
use std::collections::VecDeque;
use std::string::String;
use std::vec::Vec;

use embedded_hal::pwm::{ErrorKind, ErrorType, SetDutyCycle};
use swarmlab_protocol::codec::std_json;
use swarmlab_protocol::{RobotToStation, Session, StationToRobot};

use crate::hal::{
    BatteryAdc, ByteStream, CalibrationStore, Clock, ConnectStatus, StatusLed, StoreError,
    StreamError,
};
use crate::wheels::Calibration;

/// A clock advanced by hand.
#[derive(Debug, Default)]
pub struct MockClock {
    us: Cell<u64>,
}

impl MockClock {
    /// A clock at time zero.
    pub fn new() -> Self {
        Self::default()
    }
    /// Advances by `ms` milliseconds.
    pub fn advance_ms(&self, ms: u64) {
        self.us.set(self.us.get() + ms * 1000);
    }
    /// Sets the time in milliseconds.
    pub fn set_ms(&self, ms: u64) {
        self.us.set(ms * 1000);
    }
}

impl Clock for MockClock {
    fn now_us(&self) -> u64 {
        self.us.get()
    }
}

/// Error of [`MockPwm`] when told to fail.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MockPwmError;

impl embedded_hal::pwm::Error for MockPwmError {
    fn kind(&self) -> ErrorKind {
        ErrorKind::Other
    }
}

/// A PWM channel recording its duty cycle.
#[derive(Debug, Clone)]
pub struct MockPwm {
    /// Full-scale duty value.
    pub max_duty: u16,
    /// Current duty value.
    pub duty: u16,
    /// Every duty value set, in order.
    pub history: Vec<u16>,
    /// Make `set_duty_cycle` fail.
    pub fail: bool,
}

impl MockPwm {
    /// A channel with the given full scale (e.g. 20_000 makes duty == pulse in us at 50 Hz).
    pub fn new(max_duty: u16) -> Self {
        Self {
            max_duty,
            duty: 0,
            history: Vec::new(),
            fail: false,
        }
    }
    /// The pulse width in microseconds at 50 Hz for the current duty.
    pub fn pulse_us(&self) -> u32 {
        (u32::from(self.duty) * 20_000 + u32::from(self.max_duty) / 2)
            / u32::from(self.max_duty.max(1))
    }
}

impl ErrorType for MockPwm {
    type Error = MockPwmError;
}

impl SetDutyCycle for MockPwm {
    fn max_duty_cycle(&self) -> u16 {
        self.max_duty
    }
    fn set_duty_cycle(&mut self, duty: u16) -> Result<(), Self::Error> {
        if self.fail {
            return Err(MockPwmError);
        }
        self.duty = duty;
        self.history.push(duty);
        Ok(())
    }
}

/// A battery whose voltage the test sets.
#[derive(Debug, Clone, Copy)]
pub struct MockBattery {
    /// Voltage returned.
    pub volts: f32,
    /// Make reads fail.
    pub fail: bool,
}

impl MockBattery {
    /// A battery at `volts`.
    pub fn new(volts: f32) -> Self {
        Self { volts, fail: false }
    }
}

impl BatteryAdc for MockBattery {
    type Error = ();
    fn read_volts(&mut self) -> Result<f32, ()> {
        if self.fail {
            Err(())
        } else {
            Ok(self.volts)
        }
    }
}

/// An LED recording its state.
#[derive(Debug, Clone, Default)]
pub struct MockLed {
    /// Current state.
    pub on: bool,
    /// Number of changes.
    pub toggles: u32,
}

impl StatusLed for MockLed {
    fn set(&mut self, on: bool) {
        if on != self.on {
            self.toggles += 1;
        }
        self.on = on;
    }
}

/// An in-memory calibration store.
#[derive(Debug, Clone, Default)]
pub struct MockStore {
    /// Stored calibration.
    pub stored: Option<Calibration>,
    /// Make `store` fail.
    pub fail: bool,
    /// Number of successful stores.
    pub writes: u32,
}

impl CalibrationStore for MockStore {
    fn load(&mut self) -> Option<Calibration> {
        self.stored
    }
    fn store(&mut self, calibration: &Calibration) -> Result<(), StoreError> {
        if self.fail {
            return Err(StoreError::Io);
        }
        self.stored = Some(*calibration);
        self.writes += 1;
        Ok(())
    }
}

/// A scripted socket: the test pushes station bytes in and reads robot bytes out.
#[derive(Debug, Clone)]
pub struct MockStream {
    /// Status a `connect` call results in.
    pub connect_outcome: ConnectStatus,
    /// Current status.
    pub status: ConnectStatus,
    /// Bytes the robot will read.
    pub inbox: VecDeque<u8>,
    /// Bytes the robot wrote.
    pub outbox: Vec<u8>,
    /// Most bytes returned by one `read` (to exercise framing).
    pub max_read: usize,
    /// Most bytes accepted by one `write`.
    pub max_write: usize,
    /// Number of `connect` calls.
    pub connect_calls: u32,
    /// Number of `close` calls.
    pub close_calls: u32,
    /// The station's integrity session once the test's station has authenticated the robot:
    /// [`MockStream::push_msg`] seals with it, [`MockStream::take_msgs`] opens with it.
    pub station: Option<Session>,
}

impl Default for MockStream {
    fn default() -> Self {
        Self::new()
    }
}

impl MockStream {
    /// A stream whose connects succeed immediately.
    pub fn new() -> Self {
        Self {
            connect_outcome: ConnectStatus::Connected,
            status: ConnectStatus::Disconnected,
            inbox: VecDeque::new(),
            outbox: Vec::new(),
            max_read: usize::MAX,
            max_write: usize::MAX,
            connect_calls: 0,
            close_calls: 0,
            station: None,
        }
    }

    /// The station closes the connection.
    pub fn peer_close(&mut self) {
        self.status = ConnectStatus::Disconnected;
        self.inbox.clear();
    }

    /// Queues raw bytes for the robot.
    pub fn push_bytes(&mut self, bytes: &[u8]) {
        self.inbox.extend(bytes.iter().copied());
    }

    /// Queues a message for the robot (encoded with serde_json, as the station does).
    pub fn push_msg(&mut self, msg: &StationToRobot) {
        if let Ok(line) = std_json::to_line(msg) {
            let payload = line.trim_end_matches('\n');
            let sealed = match &mut self.station {
                Some(s) => std::format!("{payload}{}\n", s.seal(payload.as_bytes())),
                None => line.clone(),
            };
            self.push_bytes(sealed.as_bytes());
        }
    }

    /// Takes everything the robot wrote, as text.
    pub fn take_text(&mut self) -> String {
        let bytes = core::mem::take(&mut self.outbox);
        String::from_utf8_lossy(&bytes).into_owned()
    }

    /// Takes and decodes (with serde_json) every complete line the robot wrote.
    pub fn take_msgs(&mut self) -> Vec<RobotToStation> {
        let text = self.take_text();
        let mut out = Vec::new();
        for l in text.lines() {
            let payload = match &mut self.station {
                Some(s) => match s.open(l) {
                    Ok(p) => p,
                    Err(_) => l,
                },
                None => l,
            };
            if let Ok(m) = std_json::from_line::<RobotToStation>(payload) {
                out.push(m);
            }
        }
        out
    }
}

impl ByteStream for MockStream {
    fn connect(&mut self) -> Result<(), StreamError> {
        self.connect_calls += 1;
        self.status = self.connect_outcome;
        Ok(())
    }
    fn status(&mut self) -> ConnectStatus {
        self.status
    }
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, StreamError> {
        if self.status != ConnectStatus::Connected {
            return Err(StreamError::NotConnected);
        }
        let n = buf.len().min(self.inbox.len()).min(self.max_read);
        for slot in buf.iter_mut().take(n) {
            *slot = self.inbox.pop_front().unwrap_or(0);
        }
        Ok(n)
    }
    fn write(&mut self, buf: &[u8]) -> Result<usize, StreamError> {
        if self.status != ConnectStatus::Connected {
            return Err(StreamError::NotConnected);
        }
        let n = buf.len().min(self.max_write);
        self.outbox.extend_from_slice(&buf[..n]);
        Ok(n)
    }
    fn close(&mut self) {
        self.close_calls += 1;
        self.status = ConnectStatus::Disconnected;
        self.inbox.clear();
    }
}
