//! `RobotLink`: the actor of one robot connection. Handshake (`hello` with the proof of the
//! robot's key, checked before admission keeps the connection past the unproven budget;
//! challenge with the station's proof, `auth`, then the sealed `welcome`), every later line
//! sealed and checked
//! (counter + truncated HMAC, see `swarmlab_protocol::secure`), a `drive` per tick stamped with
//! the connection's drive epoch, plausibility of `hello` and telemetry, ping/pong round trips,
//! dropped after 1 s of silence. Its events go to [`super::LinkEvents`].

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use actix::prelude::*;
use swarmlab_protocol::codec::std_json::{from_line, to_line};
use swarmlab_protocol::{
    auth, bounded, plausible, Hello, IntegrityError, Ping, Reject, RejectReason, RobotToStation,
    Session, StationToRobot, Telemetry, Welcome, INTEGRITY_BUDGET, NONCE_BYTES, PROTOCOL_VERSION,
    STATION_SILENCE_MS,
};
use tokio::sync::mpsc;

use super::admission::{Admitted, Refusals, Ticket};
use super::epoch::DriveEpoch;
use super::events::{LinkRejected, LinkRxError, RobotConnected, RobotDisconnected, RobotTelemetry};
use super::io::{spawn_reader, spawn_writer, Incoming, Outgoing, ReaderEnded};
use super::LinkSettings;

use super::commands::CalibrationReply;

/// Lines rejected before a link gives up.
const MAX_RX_ERRORS: u32 = 1000;

/// Where a connection is in its life.
#[derive(Debug)]
enum Phase {
    /// Waiting for `hello`.
    Hello,
    /// `challenge` sent, waiting for `auth`.
    Auth {
        hello: Hello,
        /// The key of the robot the hello proved.
        key: String,
        station_nonce: [u8; NONCE_BYTES],
        robot_nonce: [u8; NONCE_BYTES],
        at: Instant,
    },
    /// Authenticated and welcomed.
    Running { id: u16, session: Session },
    /// Ending; nothing more is processed.
    Closing,
}

/// One robot connection.
#[derive(Debug)]
pub struct RobotLink {
    pub(super) conn_id: u64,
    peer: SocketAddr,
    pub(super) settings: Arc<LinkSettings>,
    refusals: Arc<Refusals>,
    ticket: Ticket,
    out: mpsc::Sender<Outgoing>,
    reader: Option<tokio::task::JoinHandle<()>>,
    phase: Phase,
    last_rx: Instant,
    opened: Instant,
    ping_nonce: u32,
    ping_sent: Option<(u32, Instant)>,
    rtt_us: Option<f64>,
    rx_errors: u32,
    integrity_errors: u32,
    pub(super) epoch: DriveEpoch,
    /// Declared maximum wheel speed (telemetry plausibility).
    max_wheel: f32,
    /// Where calibration replies go (set by [`SendCalibration`]).
    pub(super) calibration: Option<mpsc::Sender<CalibrationReply>>,
    evicted: Option<tokio::sync::oneshot::Receiver<()>>,
}

impl RobotLink {
    /// Starts a link actor for an accepted socket.
    pub fn spawn(
        stream: tokio::net::TcpStream,
        peer: SocketAddr,
        conn_id: u64,
        settings: Arc<LinkSettings>,
        refusals: Arc<Refusals>,
        admitted: Admitted,
    ) -> Addr<RobotLink> {
        let _ = stream.set_nodelay(true);
        let (rd, wr) = stream.into_split();
        let (tx, rx) = mpsc::channel::<Outgoing>(settings.queue.max(4));
        spawn_writer(wr, rx);
        let rate = settings.link.max_lines_per_s;
        let opened = settings.clock.now();
        let link = RobotLink {
            conn_id,
            peer,
            settings,
            refusals,
            ticket: admitted.ticket,
            out: tx,
            reader: None,
            phase: Phase::Hello,
            last_rx: opened,
            opened,
            ping_nonce: 0,
            ping_sent: None,
            rtt_us: None,
            rx_errors: 0,
            integrity_errors: 0,
            epoch: DriveEpoch::default(),
            max_wheel: 0.0,
            calibration: None,
            evicted: Some(admitted.evicted),
        };
        let addr = link.start();
        let reader = spawn_reader(rd, addr.clone(), rate);
        addr.do_send(ReaderStarted(reader));
        addr
    }

    /// The robot id once authenticated.
    pub(super) fn robot_id(&self) -> Option<u16> {
        match &self.phase {
            Phase::Running { id, .. } => Some(*id),
            _ => None,
        }
    }

    fn claimed_id(&self) -> Option<u16> {
        match &self.phase {
            Phase::Auth { hello, .. } => Some(hello.robot_id),
            Phase::Running { id, .. } => Some(*id),
            _ => None,
        }
    }

    pub(super) fn is_closing(&self) -> bool {
        matches!(self.phase, Phase::Closing)
    }

    /// Queues a line (sealed once running); a full queue is counted.
    pub(super) fn send(&mut self, msg: &StationToRobot) {
        self.send_with_receipt(msg, None);
    }

    /// [`Self::send`], settling `receipt` when the line is written (or dropped with it).
    pub(super) fn send_with_receipt(
        &mut self,
        msg: &StationToRobot,
        receipt: Option<super::receipt::WriteReceipt>,
    ) {
        let Ok(line) = to_line(msg) else {
            return;
        };
        let line = match &mut self.phase {
            Phase::Running { session, .. } => {
                let payload = line.trim_end_matches('\n');
                format!("{payload}{}\n", session.seal(payload.as_bytes()))
            }
            _ => line,
        };
        if self.out.try_send(Outgoing { line, receipt }).is_err() {
            self.settings.metrics.link_dropped("tx_full");
        }
    }

    /// Refuses or ends the connection with `reason`: sent, counted, logged, reported.
    pub(super) fn reject(&mut self, ctx: &mut Context<Self>, reason: RejectReason, detail: &str) {
        if self.is_closing() {
            return;
        }
        // the refusal itself goes out sealed if the link was running
        self.send(&StationToRobot::Reject(Reject {
            reason,
            detail: bounded(detail),
        }));
        let robot = self.claimed_id();
        self.refusals.refused(reason, self.peer.ip(), robot, detail);
        let _ = self.settings.events.rejected.try_send(LinkRejected {
            robot_id: robot,
            reason,
        });
        self.close(ctx, &format!("rejected ({detail})"));
    }

    pub(super) fn close(&mut self, ctx: &mut Context<Self>, reason: &str) {
        if self.is_closing() {
            return;
        }
        let was = self.robot_id();
        self.phase = Phase::Closing;
        self.calibration_reply(CalibrationReply::Disconnected);
        if let Some(id) = was {
            self.settings
                .events
                .disconnected
                .do_send(RobotDisconnected {
                    robot_id: id,
                    conn_id: self.conn_id,
                    reason: reason.to_string(),
                });
        }
        ctx.stop();
    }

    /// Ends without reporting a disconnect (the trial replaced this connection).
    pub(super) fn quiet_close(&mut self, ctx: &mut Context<Self>) {
        self.phase = Phase::Closing;
        self.calibration_reply(CalibrationReply::Disconnected);
        ctx.stop();
    }

    pub(super) fn calibration_reply(&mut self, r: CalibrationReply) {
        if let Some(tx) = &self.calibration {
            let _ = tx.try_send(r);
        }
    }

    fn rx_error(&mut self, ctx: &mut Context<Self>, error: String) {
        self.rx_errors += 1;
        self.settings.metrics.bad_lines.inc();
        let robot = self.robot_id();
        if robot.is_none() {
            // before authentication nothing but the handshake is accepted: close at once
            return self.reject(ctx, RejectReason::ProtocolError, &error);
        }
        self.refusals
            .dropped("bad_line", self.peer.ip(), robot, &error);
        let _ = self.settings.events.rx_error.try_send(LinkRxError {
            robot_id: robot,
            error,
        });
        if self.rx_errors > MAX_RX_ERRORS {
            self.reject(ctx, RejectReason::ProtocolError, "too many bad lines");
        }
    }

    fn integrity_error(&mut self, ctx: &mut Context<Self>, e: IntegrityError) {
        let label = match e {
            IntegrityError::BadTag => "bad_tag",
            IntegrityError::Replay => "replay",
            IntegrityError::Unsealed => "unsealed",
        };
        self.settings.metrics.link_dropped(label);
        self.integrity_errors += 1;
        let robot = self.robot_id();
        self.refusals
            .dropped(label, self.peer.ip(), robot, &e.to_string());
        if self.integrity_errors > INTEGRITY_BUDGET {
            self.reject(
                ctx,
                RejectReason::Integrity,
                "too many lines failed integrity",
            );
        }
    }

    fn on_hello(&mut self, ctx: &mut Context<Self>, h: Hello) {
        if !self.settings.allowed.contains(&h.robot_id) {
            return self.reject(ctx, RejectReason::UnknownRobot, "robot id not configured");
        }
        if h.protocol != PROTOCOL_VERSION {
            return self.reject(ctx, RejectReason::ProtocolMismatch, "protocol version");
        }
        if auth::decode_nonce(&h.nonce).is_err() {
            return self.reject(
                ctx,
                RejectReason::ProtocolError,
                "hello nonce is not 16 hex bytes",
            );
        }
        let Some(key) = self.settings.link.key_for(h.robot_id) else {
            return self.reject(ctx, RejectReason::AuthFailed, "no key for this robot");
        };
        let Some(robot_nonce) = auth::verify_hello(key.as_bytes(), &h) else {
            return self.reject(
                ctx,
                RejectReason::AuthFailed,
                "hello does not prove this robot's key",
            );
        };
        match self.ticket.prove(h.robot_id, robot_nonce) {
            Ok(evicted) => {
                for _ in 0..evicted {
                    let detail = "a newer proven hello of this robot: its oldest pending handshake was evicted";
                    self.refusals.refused(
                        RejectReason::Busy,
                        self.peer.ip(),
                        Some(h.robot_id),
                        detail,
                    );
                }
            }
            Err(e) => return self.reject(ctx, RejectReason::AuthFailed, &e.to_string()),
        }
        if let Some(problem) = plausible::hello_problem(&h) {
            return self.reject(ctx, RejectReason::Implausible, problem);
        }
        let mut station_nonce = [0u8; NONCE_BYTES];
        rand::Rng::fill(&mut rand::thread_rng(), &mut station_nonce[..]);
        match auth::challenge(key.as_bytes(), &station_nonce, &robot_nonce, h.robot_id) {
            Ok(c) => self.send(&StationToRobot::Challenge(c)),
            Err(_) => return self.reject(ctx, RejectReason::AuthFailed, "unusable key"),
        }
        self.phase = Phase::Auth {
            hello: h,
            key,
            station_nonce,
            robot_nonce,
            at: self.settings.clock.now(),
        };
    }

    fn on_auth(&mut self, ctx: &mut Context<Self>, a: &swarmlab_protocol::Auth) {
        let Phase::Auth {
            hello,
            key,
            station_nonce,
            robot_nonce,
            ..
        } = std::mem::replace(&mut self.phase, Phase::Hello)
        else {
            return self.rx_error(ctx, "auth without challenge".into());
        };
        let session = auth::verify_auth(
            key.as_bytes(),
            &station_nonce,
            &robot_nonce,
            hello.robot_id,
            a,
        );
        let Some(session) = session else {
            self.phase = Phase::Auth {
                hello,
                key,
                station_nonce,
                robot_nonce,
                at: self.settings.clock.now(),
            };
            return self.reject(ctx, RejectReason::AuthFailed, "authentication failed");
        };
        self.ticket.authenticated();
        self.max_wheel = hello.max_wheel_speed_rad_s;
        self.phase = Phase::Running {
            id: hello.robot_id,
            session,
        };
        self.send(&StationToRobot::Welcome(Welcome {
            protocol: PROTOCOL_VERSION,
            tick_hz: self.settings.tick_hz,
        }));
        self.settings.events.connected.do_send(RobotConnected {
            robot_id: hello.robot_id,
            conn_id: self.conn_id,
            hello,
            link: super::commands::LinkAddr::to(&ctx.address()),
        });
    }

    fn on_telemetry(&mut self, id: u16, mut t: Telemetry) {
        if let Some(problem) = plausible::telemetry_problem(&t, self.max_wheel) {
            self.settings.metrics.link_dropped("implausible");
            self.refusals
                .dropped("implausible", self.peer.ip(), Some(id), problem);
            // the ack still counts; the values are not taken as fact
            t.battery_v = f32::NAN;
            t.wheel_speed_rad_s = [f32::NAN; 2];
            t.link_quality = t.link_quality.min(100);
        }
        t.ack_seq = self.epoch.ack(t.ack_epoch, t.ack_seq);
        self.settings.events.telemetry.do_send(RobotTelemetry {
            robot_id: id,
            conn_id: self.conn_id,
            telemetry: t,
            rtt_us: self.rtt_us,
        });
    }

    fn on_line(&mut self, ctx: &mut Context<Self>, line: &str) {
        let payload = match &mut self.phase {
            Phase::Running { session, .. } => match session.open(line) {
                Ok(p) => p,
                Err(e) => return self.integrity_error(ctx, e),
            },
            _ => line,
        };
        let parsed: RobotToStation = match from_line(payload) {
            Ok(m) => m,
            Err(e) => return self.rx_error(ctx, e.to_string()),
        };
        match (&self.phase, parsed) {
            (Phase::Hello, RobotToStation::Hello(h)) => self.on_hello(ctx, h),
            (Phase::Auth { .. }, RobotToStation::Auth(a)) => self.on_auth(ctx, &a),
            (Phase::Auth { .. }, _) => self.reject(ctx, RejectReason::AuthFailed, "expected auth"),
            (Phase::Hello, other) => {
                let kind = format!("{other:?}");
                let kind = kind.split('(').next().unwrap_or("").to_owned();
                self.rx_error(ctx, format!("before hello: {kind}"))
            }
            (Phase::Running { id, .. }, msg) => {
                let id = *id;
                match msg {
                    RobotToStation::Telemetry(t) => self.on_telemetry(id, t),
                    RobotToStation::Pong(p) => {
                        if let Some((n, at)) = self.ping_sent {
                            if n == p.nonce {
                                self.rtt_us = Some(at.elapsed().as_secs_f64() * 1e6);
                                self.ping_sent = None;
                            }
                        }
                    }
                    RobotToStation::Hello(_) | RobotToStation::Auth(_) => {
                        self.rx_error(ctx, "handshake message after the handshake".into())
                    }
                    RobotToStation::Error(e) => self.calibration_reply(CalibrationReply::Error(e)),
                    RobotToStation::CalibrationReport(r) => {
                        self.calibration_reply(CalibrationReply::Report(r))
                    }
                    RobotToStation::CalibrationStored(c) => {
                        self.calibration_reply(CalibrationReply::Stored(c))
                    }
                }
            }
            (Phase::Closing, _) => {}
        }
    }

    /// The handshake, challenge and silence deadlines, against the station's clock.
    fn check_deadlines(&mut self, ctx: &mut Context<Self>) {
        let now = self.settings.clock.now();
        let link = &self.settings.link;
        if let Phase::Auth { at, .. } = &self.phase {
            if now.duration_since(*at) > Duration::from_millis(link.auth_timeout_ms) {
                return self.reject(ctx, RejectReason::AuthFailed, "no answer to the challenge");
            }
        }
        if self.robot_id().is_none()
            && now.duration_since(self.opened) > Duration::from_millis(link.handshake_timeout_ms)
        {
            let reason = if matches!(self.phase, Phase::Auth { .. }) {
                RejectReason::AuthFailed
            } else {
                RejectReason::Timeout
            };
            return self.reject(ctx, reason, "handshake not finished in time");
        }
        if now.duration_since(self.last_rx) > Duration::from_millis(u64::from(STATION_SILENCE_MS)) {
            if self.robot_id().is_none() {
                // an abandoned challenge is a failed authentication
                let reason = if matches!(self.phase, Phase::Auth { .. }) {
                    RejectReason::AuthFailed
                } else {
                    RejectReason::Timeout
                };
                return self.reject(ctx, reason, "silent during the handshake");
            }
            self.close(ctx, "silent for 1 s");
        }
    }
}

/// The reader task of this link (aborted when the link stops).
#[derive(Debug, Message)]
#[rtype(result = "()")]
struct ReaderStarted(tokio::task::JoinHandle<()>);

impl Handler<ReaderStarted> for RobotLink {
    type Result = ();
    fn handle(&mut self, msg: ReaderStarted, _: &mut Context<Self>) {
        if self.is_closing() {
            msg.0.abort();
        } else {
            self.reader = Some(msg.0);
        }
    }
}

/// A newer connection evicted this unauthenticated one.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
struct Evicted;

impl Actor for RobotLink {
    type Context = Context<Self>;

    fn started(&mut self, ctx: &mut Context<Self>) {
        if let Some(rx) = self.evicted.take() {
            let me = ctx.address();
            actix_rt::spawn(async move {
                if rx.await.is_ok() {
                    me.do_send(Evicted);
                }
            });
        }
        ctx.run_interval(Duration::from_millis(50), |act, ctx| {
            act.check_deadlines(ctx)
        });
        ctx.run_interval(Duration::from_millis(250), |act, _| {
            if act.robot_id().is_some() {
                act.ping_nonce = act.ping_nonce.wrapping_add(1);
                act.ping_sent = Some((act.ping_nonce, Instant::now()));
                let nonce = act.ping_nonce;
                act.send(&StationToRobot::Ping(Ping { nonce }));
            }
        });
    }

    fn stopped(&mut self, _: &mut Context<Self>) {
        // the reader holds the read half: end it so the socket is released now
        if let Some(r) = self.reader.take() {
            r.abort();
        }
    }
}

impl Handler<Evicted> for RobotLink {
    type Result = ();
    fn handle(&mut self, _: Evicted, ctx: &mut Context<Self>) {
        if self.robot_id().is_none() {
            // counted by whoever evicted it (the listener, or a newer hello of this robot)
            self.send(&StationToRobot::Reject(Reject {
                reason: RejectReason::Busy,
                detail: bounded("evicted: too many connections in the handshake; retry soon"),
            }));
            self.close(ctx, "evicted");
        }
    }
}

impl Handler<Incoming> for RobotLink {
    type Result = ();
    fn handle(&mut self, msg: Incoming, ctx: &mut Context<Self>) {
        if self.is_closing() {
            return;
        }
        self.last_rx = self.settings.clock.now();
        match msg.0 {
            Ok(l) => self.on_line(ctx, &l),
            Err(e) => self.rx_error(ctx, e.to_string()),
        }
    }
}

impl Handler<ReaderEnded> for RobotLink {
    type Result = ();
    fn handle(&mut self, msg: ReaderEnded, ctx: &mut Context<Self>) {
        match msg {
            // a peer that hangs up on the challenge failed to authenticate: its hello proved a
            // key, so it replayed a recorded hello, or the robot refused the station's proof
            ReaderEnded::Closed if matches!(self.phase, Phase::Auth { .. }) => {
                let detail = "closed during the challenge (a replayed hello, or the station's proof refused)";
                let robot = self.claimed_id();
                self.refusals
                    .refused(RejectReason::AuthFailed, self.peer.ip(), robot, detail);
                self.close(ctx, detail);
            }
            ReaderEnded::Closed => self.close(ctx, "connection closed"),
            ReaderEnded::Flooded => self.reject(ctx, RejectReason::Flood, "sent too fast"),
        }
    }
}
