//! `Robot`: ties link, codec, watchdog, wheel mapping, calibration, telemetry and LED together
//! behind a single [`Robot::poll`] step function.

use embedded_hal::pwm::SetDutyCycle;
use swarmlab_protocol::{
    auth, bounded, encode, CalibrationStored, CodecError, ErrorCode, ErrorReport, FirmwareString,
    Hello, LineFramer, Pong, RejectReason, RobotState, RobotToStation, Session, StationToRobot,
    Telemetry, DEFAULT_TICK_HZ, MAC_BYTES, MAX_LINE, NONCE_BYTES, PROTOCOL_VERSION,
    ROBOT_WATCHDOG_MS,
};

use crate::calibration::CalibrationRoutine;
use crate::hal::{BatteryAdc, ByteStream, CalibrationStore, Clock, StatusLed};
use crate::led::LedPattern;
use crate::link::{Link, LinkEvent, LinkState, LinkTiming, LostReason};
use crate::telemetry::{BatteryMonitor, LinkQuality};
use crate::watchdog::Watchdog;
use crate::wheels::{saturate, valid_trim, Calibration, Geometry, ServoModel};

/// Longest shared secret accepted, bytes.
pub const MAX_SECRET: usize = 64;
/// Size of the outgoing buffer; a message that does not fit is dropped whole (and counted).
pub const TX_BUF: usize = 2048;
/// Bytes read from the socket per read call.
const RX_CHUNK: usize = 256;
/// Read calls per poll at most (bounds the time one poll takes).
const MAX_READS_PER_POLL: usize = 8;

mod secure_link;
pub use secure_link::Secret;
use secure_link::{connection_nonce, open_line, retry_jitter, Inbound};

/// Which part of a `drive` command sets the wheels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DriveSource {
    /// Use `wheel_rad_s` as sent by the station (re-saturated locally as a safety net).
    #[default]
    WheelSpeeds,
    /// Recompute the wheel speeds from `v_m_s` and `omega_rad_s` with the robot's geometry.
    Twist,
}

/// Configuration of a robot.
#[derive(Debug, Clone)]
pub struct RobotConfig {
    /// Robot id sent in `hello`.
    pub robot_id: u16,
    /// Firmware version sent in `hello`.
    pub firmware: FirmwareString,
    /// Wheel geometry and limits (sent in `hello`, used for saturation).
    pub geometry: Geometry,
    /// Servo model.
    pub servo: ServoModel,
    /// Calibration used when the store holds none.
    pub calibration: Calibration,
    /// The robot's key, shared with the station (the station always authenticates; without it
    /// the robot cannot get in). By default the station derives it from its master secret for
    /// this id alone: `swarmlab link key --id N` prints it.
    pub secret: Option<Secret>,
    /// Seed of the robot's connection nonces: fill it from a hardware random number generator
    /// at boot (all zeros makes the nonces predictable, so a recorded station could be
    /// replayed to this robot).
    pub nonce_seed: [u8; 32],
    /// Link timeouts and backoff.
    pub link: LinkTiming,
    /// Command watchdog timeout, ms (250).
    pub watchdog_ms: u64,
    /// Longest interval between telemetry messages while running, ms.
    pub telemetry_interval_ms: u64,
    /// Battery sampling interval, ms.
    pub battery_interval_ms: u64,
    /// Which part of `drive` sets the wheels.
    pub drive_source: DriveSource,
}

impl RobotConfig {
    /// Defaults for the paper's robot (FS90R servos, 56 mm wheels) with the given id.
    pub fn new(robot_id: u16) -> Self {
        Self {
            robot_id,
            firmware: bounded(concat!("swarmlab-robot-core ", env!("CARGO_PKG_VERSION"))),
            geometry: Geometry::default(),
            servo: ServoModel::default(),
            calibration: Calibration::default(),
            secret: None,
            nonce_seed: [0; 32],
            link: LinkTiming::default(),
            watchdog_ms: u64::from(ROBOT_WATCHDOG_MS),
            telemetry_interval_ms: 200,
            battery_interval_ms: 1000,
            drive_source: DriveSource::WheelSpeeds,
        }
    }
}

/// The hardware a robot runs on.
#[derive(Debug)]
pub struct Hardware<S, L, R, B, Led, St> {
    /// Socket to the station.
    pub stream: S,
    /// Left servo PWM channel (50 Hz).
    pub left: L,
    /// Right servo PWM channel (50 Hz).
    pub right: R,
    /// Battery ADC.
    pub battery: B,
    /// Status LED.
    pub led: Led,
    /// Calibration storage.
    pub store: St,
}

/// What the robot applies after a poll.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outputs {
    /// Wheel angular speeds `[left, right]` in rad/s now applied (forward positive): what a
    /// physics model integrates. Zero when stopped by the watchdog, the link or `stop`.
    pub wheel_rad_s: [f32; 2],
    /// Servo pulse widths `[left, right]`, microseconds.
    pub pulse_us: [u16; 2],
}

/// Counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RobotStats {
    /// Lines received and decoded.
    pub rx_messages: u32,
    /// Lines rejected (too long, not UTF-8, malformed) since boot.
    pub rx_errors: u32,
    /// Valid messages not allowed in the current state.
    pub unexpected: u32,
    /// Drive commands ignored for a stale or repeated `(epoch, seq)`.
    pub stale_drives: u32,
    /// Lines dropped for a bad tag, a replayed counter or a missing seal.
    pub integrity_drops: u32,
    /// Challenges whose station proof was wrong (not the station, or another secret).
    pub auth_failures: u32,
    /// Outgoing messages dropped because the send buffer was full.
    pub tx_dropped: u32,
    /// PWM driver errors.
    pub pwm_errors: u32,
}

/// The robot. See the crate documentation for how to build one.
#[derive(Debug)]
pub struct Robot<S, L, R, B, Led, St> {
    cfg: RobotConfig,
    hw: Hardware<S, L, R, B, Led, St>,
    link: Link,
    watchdog: Watchdog,
    framer: LineFramer,
    tx: heapless::Vec<u8, TX_BUF>,
    calibration: Calibration,
    routine: CalibrationRoutine,
    target: [f32; 2],
    outputs: Outputs,
    /// `(epoch, seq)` of the last accepted drive on this connection.
    last_drive: Option<(u32, u32)>,
    stopped: bool,
    conn_rx_errors: u32,
    conn_integrity: u32,
    nonce: [u8; NONCE_BYTES],
    session: Option<Session>,
    quality: LinkQuality,
    battery: BatteryMonitor,
    last_telemetry_ms: u64,
    telemetry_due: bool,
    stats: RobotStats,
}

impl<S, L, R, B, Led, St> Robot<S, L, R, B, Led, St>
where
    S: ByteStream,
    L: SetDutyCycle,
    R: SetDutyCycle,
    B: BatteryAdc,
    Led: StatusLed,
    St: CalibrationStore,
{
    /// A robot with wheels stopped (PWM set to the stop pulse), disconnected; it connects on
    /// the first [`Robot::poll`]. The calibration comes from the store, else from `cfg`.
    pub fn new(cfg: RobotConfig, mut hw: Hardware<S, L, R, B, Led, St>) -> Self {
        let calibration = hw.store.load().unwrap_or(cfg.calibration);
        let mut robot = Self {
            link: Link::new(cfg.link),
            watchdog: Watchdog::new(cfg.watchdog_ms),
            framer: LineFramer::new(),
            tx: heapless::Vec::new(),
            calibration,
            routine: CalibrationRoutine::new(),
            target: [0.0; 2],
            outputs: Outputs {
                wheel_rad_s: [0.0; 2],
                pulse_us: [0; 2],
            },
            last_drive: None,
            stopped: false,
            conn_rx_errors: 0,
            conn_integrity: 0,
            nonce: [0; NONCE_BYTES],
            session: None,
            quality: LinkQuality::new(DEFAULT_TICK_HZ),
            battery: BatteryMonitor::new(cfg.battery_interval_ms),
            last_telemetry_ms: 0,
            telemetry_due: false,
            stats: RobotStats::default(),
            cfg,
            hw,
        };
        robot.apply_outputs(0);
        robot
    }

    /// One step: link handling, socket input, message handling, watchdog, PWM output,
    /// telemetry, LED, socket output. Call it often (every few ms; at least at 50 Hz).
    /// `now_ms` is monotonic milliseconds since boot.
    pub fn poll(&mut self, now_ms: u64) -> Outputs {
        match self.link.poll(now_ms, &mut self.hw.stream) {
            LinkEvent::Connected => self.on_connected(now_ms),
            LinkEvent::Lost(_) => self.on_lost(now_ms),
            LinkEvent::None => {}
        }
        if self.link.is_connected() {
            self.read_input(now_ms);
        }
        if let Some(report) = self.routine.poll(now_ms) {
            self.send(&RobotToStation::CalibrationReport(report));
        }
        self.apply_outputs(now_ms);
        self.quality.poll(now_ms);
        self.battery.poll(now_ms, &mut self.hw.battery);
        if self.link.is_running()
            && (self.telemetry_due
                || now_ms.saturating_sub(self.last_telemetry_ms) >= self.cfg.telemetry_interval_ms)
        {
            self.send_telemetry(now_ms);
        }
        let pattern = self.led_pattern();
        self.hw.led.set(pattern.is_on(now_ms));
        if self.link.is_connected() {
            self.flush(now_ms);
        }
        self.outputs
    }

    /// [`Robot::poll`] with the time read from a [`Clock`].
    pub fn poll_clock<C: Clock>(&mut self, clock: &C) -> Outputs {
        self.poll(clock.now_ms())
    }

    /// What was applied by the last poll.
    pub fn outputs(&self) -> Outputs {
        self.outputs
    }

    /// Wheel angular speeds `[left, right]` (rad/s) applied by the last poll.
    pub fn applied_wheel_speeds(&self) -> [f32; 2] {
        self.outputs.wheel_rad_s
    }

    /// Servo pulses `[left, right]` (us) applied by the last poll.
    pub fn pulses_us(&self) -> [u16; 2] {
        self.outputs.pulse_us
    }

    /// Link state.
    pub fn link_state(&self) -> LinkState {
        self.link.state()
    }

    /// The link state machine (counters, backoff).
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// The watchdog.
    pub fn watchdog(&self) -> &Watchdog {
        &self.watchdog
    }

    /// Counters.
    pub fn stats(&self) -> RobotStats {
        self.stats
    }

    /// Calibration in effect.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// Configuration.
    pub fn config(&self) -> &RobotConfig {
        &self.cfg
    }

    /// Sequence number of the last accepted drive command on this connection.
    pub fn last_seq(&self) -> Option<u32> {
        self.last_drive.map(|(_, s)| s)
    }

    /// `(epoch, seq)` of the last accepted drive command on this connection.
    pub fn last_drive(&self) -> Option<(u32, u32)> {
        self.last_drive
    }

    /// The hardware.
    pub fn hardware(&self) -> &Hardware<S, L, R, B, Led, St> {
        &self.hw
    }

    /// The hardware, mutably (tests and simulations poke their mocks through this).
    pub fn hardware_mut(&mut self) -> &mut Hardware<S, L, R, B, Led, St> {
        &mut self.hw
    }

    /// Gives the hardware back.
    pub fn into_hardware(self) -> Hardware<S, L, R, B, Led, St> {
        self.hw
    }

    /// Operating state as reported in telemetry.
    pub fn robot_state(&self, now_ms: u64) -> RobotState {
        if self.routine.active() {
            RobotState::Calibrating
        } else if self.stopped {
            RobotState::Stopped
        } else if self.last_drive.is_none() {
            RobotState::Idle
        } else if self.watchdog.expired(now_ms) {
            RobotState::WatchdogStop
        } else {
            RobotState::Running
        }
    }

    fn on_connected(&mut self, now_ms: u64) {
        self.framer.reset();
        self.tx.clear();
        self.last_drive = None;
        self.stopped = false;
        self.conn_rx_errors = 0;
        self.conn_integrity = 0;
        self.session = None;
        self.nonce = connection_nonce(&self.cfg.nonce_seed, u64::from(self.link.connects()));
        self.target = [0.0; 2];
        self.watchdog.disarm();
        self.quality.reset(now_ms, DEFAULT_TICK_HZ);
        // without a key the proof is all zeros: the station refuses it (`auth_failed`)
        let proof = self
            .cfg
            .secret
            .as_ref()
            .and_then(|k| auth::hello_proof(k.as_bytes(), &self.nonce, self.cfg.robot_id).ok())
            .unwrap_or_else(|| auth::encode_hex(&[0u8; MAC_BYTES]));
        let hello = RobotToStation::Hello(Hello {
            robot_id: self.cfg.robot_id,
            firmware: self.cfg.firmware.clone(),
            protocol: PROTOCOL_VERSION,
            wheel_radius_m: self.cfg.geometry.wheel_radius_m,
            axle_length_m: self.cfg.geometry.axle_length_m,
            max_wheel_speed_rad_s: self.cfg.geometry.max_wheel_speed_rad_s,
            nonce: auth::encode_hex(&self.nonce),
            proof,
        });
        self.send(&hello);
    }

    fn on_lost(&mut self, _now_ms: u64) {
        self.watchdog.disarm();
        self.target = [0.0; 2];
        self.last_drive = None;
        self.session = None;
        // The report cannot be delivered any more; the spin simply ends.
        self.routine = CalibrationRoutine::new();
        self.tx.clear();
        self.framer.reset();
        self.telemetry_due = false;
    }

    fn lose(&mut self, now_ms: u64, reason: LostReason, hard: bool) {
        if hard {
            self.link.fail_hard(now_ms, reason, &mut self.hw.stream);
        } else {
            self.link.fail(now_ms, reason, &mut self.hw.stream);
        }
        self.on_lost(now_ms);
    }

    fn read_input(&mut self, now_ms: u64) {
        let mut buf = [0u8; RX_CHUNK];
        for _ in 0..MAX_READS_PER_POLL {
            let n = match self.hw.stream.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => n.min(RX_CHUNK),
                Err(_) => {
                    self.lose(now_ms, LostReason::Closed, false);
                    return;
                }
            };
            self.link.on_received(now_ms);
            let mut input = &buf[..n];
            while !input.is_empty() {
                let (used, event) = self.framer.push(input);
                let session = &mut self.session;
                let decoded = event.map(|line| match line {
                    Err(e) => Inbound::Bad(CodecError::from(e)),
                    Ok(l) => open_line(session, l),
                });
                input = input.get(used..).unwrap_or(&[]);
                if let Some(msg) = decoded {
                    match msg {
                        Inbound::Msg(m) => self.handle(Ok(m), now_ms),
                        Inbound::Bad(e) => self.handle(Err(e), now_ms),
                        Inbound::Integrity => self.on_integrity_failure(now_ms),
                    }
                    if !self.link.is_connected() {
                        return;
                    }
                }
            }
            if n < RX_CHUNK {
                break;
            }
        }
    }

    fn error(&mut self, code: ErrorCode, detail: &str) {
        self.send(&RobotToStation::Error(ErrorReport {
            code,
            detail: bounded(detail),
        }));
    }

    fn unexpected(&mut self, what: &str) {
        self.stats.unexpected = self.stats.unexpected.saturating_add(1);
        self.error(ErrorCode::Unexpected, what);
    }

    fn handle(&mut self, msg: Result<StationToRobot, CodecError>, now_ms: u64) {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                self.stats.rx_errors = self.stats.rx_errors.saturating_add(1);
                self.conn_rx_errors = self.conn_rx_errors.saturating_add(1);
                let detail = match e {
                    CodecError::LineTooLong => "line too long",
                    CodecError::InvalidUtf8 => "invalid utf-8",
                    _ => "malformed message",
                };
                self.error(e.code(), detail);
                return;
            }
        };
        self.stats.rx_messages = self.stats.rx_messages.saturating_add(1);
        match msg {
            StationToRobot::Welcome(w) => {
                if w.protocol != PROTOCOL_VERSION {
                    self.error(ErrorCode::InvalidValue, "protocol version mismatch");
                    self.flush(now_ms);
                    self.lose(now_ms, LostReason::ProtocolError, true);
                } else if self.session.is_none() {
                    // a station that did not prove the secret is not ours
                    self.unexpected("welcome before authentication");
                    self.lose(now_ms, LostReason::ProtocolError, true);
                } else if self.link.on_welcome(now_ms) {
                    self.quality.reset(now_ms, w.tick_hz);
                    self.telemetry_due = true;
                } else {
                    self.unexpected("welcome");
                }
            }
            StationToRobot::Challenge(c) => self.on_challenge(&c, now_ms),
            StationToRobot::Drive(d) => {
                if !self.link.is_running() {
                    self.unexpected("drive before welcome");
                    return;
                }
                let finite = d.v_m_s.is_finite()
                    && d.omega_rad_s.is_finite()
                    && d.wheel_rad_s.iter().all(|w| w.is_finite());
                if !finite {
                    self.error(ErrorCode::InvalidValue, "non-finite drive");
                    return;
                }
                if matches!(self.last_drive, Some(last) if (d.epoch, d.seq) <= last) {
                    self.stats.stale_drives = self.stats.stale_drives.saturating_add(1);
                    return;
                }
                if let Some(report) = self.routine.abort(now_ms) {
                    self.send(&RobotToStation::CalibrationReport(report));
                }
                self.last_drive = Some((d.epoch, d.seq));
                let max = self.cfg.geometry.max_wheel_speed_rad_s;
                self.target = match self.cfg.drive_source {
                    DriveSource::WheelSpeeds => saturate(d.wheel_rad_s, max),
                    DriveSource::Twist => self.cfg.geometry.drive(d.v_m_s, d.omega_rad_s),
                };
                self.stopped = false;
                self.watchdog.feed(now_ms);
                self.quality.on_drive(d.seq);
                self.telemetry_due = true;
            }
            StationToRobot::Stop => {
                self.target = [0.0; 2];
                self.stopped = true;
                if let Some(report) = self.routine.abort(now_ms) {
                    self.send(&RobotToStation::CalibrationReport(report));
                }
                self.telemetry_due = self.link.is_running();
            }
            StationToRobot::Ping(p) => self.send(&RobotToStation::Pong(Pong { nonce: p.nonce })),
            StationToRobot::Calibrate(c) => {
                if !self.link.is_running() {
                    self.unexpected("calibrate before welcome");
                    return;
                }
                match self.routine.start(&c, now_ms) {
                    Ok(previous) => {
                        if let Some(report) = previous {
                            self.send(&RobotToStation::CalibrationReport(report));
                        }
                        self.target = [0.0; 2];
                        self.stopped = false;
                    }
                    Err(_) => self.error(ErrorCode::InvalidValue, "calibrate out of range"),
                }
            }
            StationToRobot::StoreCalibration(s) => {
                if !self.link.is_running() {
                    self.unexpected("store_calibration before welcome");
                    return;
                }
                let mut ok = false;
                if valid_trim(&s.left) && valid_trim(&s.right) {
                    let mut next = self.calibration;
                    next.wheels[0] = next.wheels[0].with_trim(s.left);
                    next.wheels[1] = next.wheels[1].with_trim(s.right);
                    match self.hw.store.store(&next) {
                        Ok(()) => {
                            self.calibration = next;
                            ok = true;
                        }
                        Err(_) => self.error(ErrorCode::Storage, "calibration store failed"),
                    }
                } else {
                    self.error(ErrorCode::InvalidValue, "trim or gain out of range");
                }
                let [l, r] = self.calibration.wheels;
                self.send(&RobotToStation::CalibrationStored(CalibrationStored {
                    ok,
                    left: l.trim(),
                    right: r.trim(),
                }));
            }
            StationToRobot::Reject(r) if r.reason == RejectReason::Busy => {
                // shed for now, not refused: come back soon, at a random point of a short window
                let jitter = retry_jitter(&self.cfg.nonce_seed, u64::from(self.link.losses()));
                self.link.fail_busy(now_ms, jitter, &mut self.hw.stream);
                self.on_lost(now_ms);
            }
            StationToRobot::Reject(r) => {
                let hard = matches!(
                    r.reason,
                    RejectReason::UnknownRobot
                        | RejectReason::ProtocolMismatch
                        | RejectReason::AuthFailed
                );
                self.lose(now_ms, LostReason::Rejected, hard);
            }
        }
    }

    fn apply_outputs(&mut self, now_ms: u64) {
        let servo = self.cfg.servo;
        let cal = self.calibration.wheels;
        let stop = [servo.stop_pulse(&cal[0]), servo.stop_pulse(&cal[1])];
        let (pulses, speeds) = if let Some(p) = self.routine.pulses(stop) {
            (
                p,
                [
                    servo.speed_for_pulse(p[0], &cal[0]),
                    servo.speed_for_pulse(p[1], &cal[1]),
                ],
            )
        } else {
            let expired = self.watchdog.check(now_ms);
            let cmd = if self.link.is_running() && !expired && !self.stopped {
                self.target
            } else {
                [0.0; 2]
            };
            let mut pulses = stop;
            let mut speeds = [0.0; 2];
            for i in 0..2 {
                if cmd[i] != 0.0 {
                    pulses[i] = servo.pulse_for_speed(cmd[i], &cal[i]);
                    speeds[i] = servo.speed_for_pulse(pulses[i], &cal[i]);
                }
            }
            (pulses, speeds)
        };
        let dl = servo.duty_for_pulse(pulses[0], self.hw.left.max_duty_cycle());
        if self.hw.left.set_duty_cycle(dl).is_err() {
            self.stats.pwm_errors = self.stats.pwm_errors.saturating_add(1);
        }
        let dr = servo.duty_for_pulse(pulses[1], self.hw.right.max_duty_cycle());
        if self.hw.right.set_duty_cycle(dr).is_err() {
            self.stats.pwm_errors = self.stats.pwm_errors.saturating_add(1);
        }
        self.outputs = Outputs {
            wheel_rad_s: speeds,
            pulse_us: pulses,
        };
    }

    fn send_telemetry(&mut self, now_ms: u64) {
        let t = Telemetry {
            ack_seq: self.last_drive.map_or(0, |(_, s)| s),
            ack_epoch: self.last_drive.map_or(0, |(e, _)| e),
            t_ms: now_ms as u32,
            wheel_speed_rad_s: self.outputs.wheel_rad_s,
            battery_v: self.battery.volts(),
            link_quality: self.quality.percent(),
            state: self.robot_state(now_ms),
            rx_errors: self.conn_rx_errors,
        };
        self.send(&RobotToStation::Telemetry(t));
        self.last_telemetry_ms = now_ms;
        self.telemetry_due = false;
    }

    fn send(&mut self, msg: &RobotToStation) {
        let mut line = [0u8; MAX_LINE + 1];
        let ok = match encode(msg, &mut line) {
            // `encode` ends the line with a newline; the payload is what precedes it
            Ok(n) => match line.get(..n.saturating_sub(1)) {
                Some(payload) => self.queue_line(payload),
                None => false,
            },
            Err(_) => false,
        };
        if !ok {
            self.stats.tx_dropped = self.stats.tx_dropped.saturating_add(1);
        }
    }

    fn flush(&mut self, now_ms: u64) {
        while !self.tx.is_empty() {
            match self.hw.stream.write(&self.tx) {
                Ok(0) => break,
                Ok(n) => {
                    let n = n.min(self.tx.len());
                    let rest = self.tx.len() - n;
                    self.tx.copy_within(n.., 0);
                    self.tx.truncate(rest);
                }
                Err(_) => {
                    self.lose(now_ms, LostReason::Closed, false);
                    break;
                }
            }
        }
    }

    fn led_pattern(&self) -> LedPattern {
        match self.link.state() {
            LinkState::Disconnected | LinkState::Lost => LedPattern::Offline,
            LinkState::Connecting | LinkState::HelloSent | LinkState::Authenticating => {
                LedPattern::Connecting
            }
            LinkState::Running => {
                if self.routine.active() {
                    LedPattern::Calibrating
                } else if self.outputs.wheel_rad_s != [0.0; 2] {
                    LedPattern::Driving
                } else {
                    LedPattern::RunningStopped
                }
            }
        }
    }
}
