//! RobotLink actor: one per robot TCP connection. Newline-delimited JSON via
//! `swarmlab_protocol`: `hello` -> `welcome` (unknown ids and other protocol versions are
//! rejected), a `drive` every tick, telemetry forwarded to the trial, ping/pong round-trip
//! time, dropped after 1 s of silence. Bad or oversized lines are counted, never fatal.
//! With a fleet or per-robot secret (`[link]`), `hello` is answered by a `challenge` and only a
//! valid HMAC `auth` gets the `welcome` (`reject{auth_failed}` otherwise).

use std::time::{Duration, Instant};

use actix::prelude::*;
use swarmlab_protocol::codec::std_json::{from_line, to_line};
use swarmlab_protocol::{
    auth, bounded, CalibrationReport, CalibrationStored, Drive, ErrorReport, FrameError, Hello,
    LineFramer, Ping, Reject, RejectReason, RobotToStation, StationToRobot, Telemetry, Welcome,
    PROTOCOL_VERSION, STATION_SILENCE_MS,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::mpsc;

use super::trial::Trial;

/// Send a drive command (dropped and counted if the outgoing queue is full).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct SendDrive(pub Drive);

/// Stop the robot's wheels now.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct SendStop;

/// Calibration traffic (`calibration.rs`): send `msg` (`calibrate`, `store_calibration`, `stop`)
/// and route this robot's calibration replies and error lines to `replies` from now on (a
/// bounded queue; a reply that does not fit is dropped, the session then times out).
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct SendCalibration {
    pub msg: StationToRobot,
    pub replies: mpsc::Sender<CalibrationReply>,
}

/// What a robot answered during a calibration session.
#[derive(Debug, Clone, PartialEq)]
pub enum CalibrationReply {
    Report(CalibrationReport),
    Stored(CalibrationStored),
    Error(ErrorReport),
    /// The connection ended.
    Disconnected,
}

/// A newer connection with the same id replaced this one: reject and close.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct Replaced;

/// A line (or framing error) from the socket reader.
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
struct Incoming(Result<String, FrameError>);

/// The socket reader ended.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
struct Closed;

/// To the trial: a robot finished its handshake.
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct RobotConnected {
    pub robot_id: u16,
    pub conn_id: u64,
    pub hello: Hello,
    pub link: Addr<RobotLink>,
}

/// To the trial: a robot's connection ended.
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct RobotDisconnected {
    pub robot_id: u16,
    pub conn_id: u64,
    pub reason: String,
}

/// To the trial: telemetry of a robot.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct RobotTelemetry {
    pub robot_id: u16,
    pub conn_id: u64,
    pub telemetry: Telemetry,
    /// Last measured round-trip time, microseconds.
    pub rtt_us: Option<f64>,
}

/// To the trial: a connection was refused.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct LinkRejected {
    pub robot_id: Option<u16>,
    pub reason: RejectReason,
}

/// To the trial: a line from a robot was rejected (malformed, oversized, unexpected).
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct LinkRxError {
    pub robot_id: Option<u16>,
    pub error: String,
}

/// What a link needs from the station.
#[derive(Debug, Clone)]
pub struct LinkSettings {
    pub allowed: Vec<u16>,
    pub tick_hz: u16,
    pub queue: usize,
    /// ops: robot secrets and connection limits (`[link]`).
    pub link: crate::config::LinkConfig,
}

/// Lines rejected before a link gives up.
const MAX_RX_ERRORS: u32 = 1000;

/// One robot connection.
#[derive(Debug)]
pub struct RobotLink {
    conn_id: u64,
    settings: LinkSettings,
    trial: Addr<Trial>,
    out: mpsc::Sender<String>,
    robot_id: Option<u16>,
    last_rx: Instant,
    opened: Instant,
    ping_nonce: u32,
    ping_sent: Option<(u32, Instant)>,
    rtt_us: Option<f64>,
    rx_errors: u32,
    dropped_tx: u64,
    closing: bool,
    /// ops: a `hello` waiting for its `auth`, with the nonce sent and when.
    pending_auth: Option<(Hello, [u8; auth::NONCE_BYTES], Instant)>,
    /// Where calibration replies go (set by [`SendCalibration`]).
    calibration: Option<mpsc::Sender<CalibrationReply>>,
}

impl RobotLink {
    /// Starts a link actor for an accepted socket.
    pub fn spawn(
        stream: TcpStream,
        conn_id: u64,
        settings: LinkSettings,
        trial: Addr<Trial>,
    ) -> Addr<RobotLink> {
        let _ = stream.set_nodelay(true);
        let (mut rd, mut wr) = stream.into_split();
        let (tx, mut rx) = mpsc::channel::<String>(settings.queue);
        actix_rt::spawn(async move {
            while let Some(line) = rx.recv().await {
                if wr.write_all(line.as_bytes()).await.is_err() {
                    break;
                }
            }
            let _ = wr.shutdown().await;
        });
        let link = RobotLink {
            conn_id,
            settings,
            trial,
            out: tx,
            robot_id: None,
            last_rx: Instant::now(),
            opened: Instant::now(),
            ping_nonce: 0,
            ping_sent: None,
            rtt_us: None,
            rx_errors: 0,
            dropped_tx: 0,
            closing: false,
            pending_auth: None,
            calibration: None,
        };
        let addr = link.start();
        let me = addr.clone();
        actix_rt::spawn(async move {
            let mut framer: LineFramer = LineFramer::new();
            let mut buf = [0u8; 2048];
            loop {
                match rd.read(&mut buf).await {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        let mut lines = Vec::new();
                        framer.feed(&buf[..n], |ev| lines.push(ev.map(str::to_owned)));
                        for l in lines {
                            if me.try_send(Incoming(l)).is_err() {
                                break;
                            }
                        }
                    }
                }
            }
            me.do_send(Closed);
        });
        addr
    }

    fn send(&mut self, msg: &StationToRobot) {
        match to_line(msg) {
            Ok(line) => {
                if self.out.try_send(line).is_err() {
                    self.dropped_tx += 1;
                }
            }
            Err(_) => self.dropped_tx += 1,
        }
    }

    fn reject(&mut self, ctx: &mut Context<Self>, reason: RejectReason, detail: &str) {
        self.send(&StationToRobot::Reject(Reject {
            reason,
            detail: bounded(detail),
        }));
        self.trial.do_send(LinkRejected {
            robot_id: self.robot_id,
            reason,
        });
        self.close(ctx, &format!("rejected: {detail}"));
    }

    fn close(&mut self, ctx: &mut Context<Self>, reason: &str) {
        if self.closing {
            return;
        }
        self.closing = true;
        self.calibration_reply(CalibrationReply::Disconnected);
        if let Some(id) = self.robot_id {
            self.trial.do_send(RobotDisconnected {
                robot_id: id,
                conn_id: self.conn_id,
                reason: reason.to_string(),
            });
        }
        ctx.stop();
    }

    fn calibration_reply(&mut self, r: CalibrationReply) {
        if let Some(tx) = &self.calibration {
            let _ = tx.try_send(r);
        }
    }

    fn rx_error(&mut self, ctx: &mut Context<Self>, error: String) {
        self.rx_errors += 1;
        self.trial.do_send(LinkRxError {
            robot_id: self.robot_id,
            error,
        });
        if self.rx_errors > MAX_RX_ERRORS {
            self.reject(ctx, RejectReason::ProtocolError, "too many bad lines");
        }
    }

    fn on_hello(&mut self, ctx: &mut Context<Self>, h: Hello) {
        self.robot_id = None;
        if !self.settings.allowed.contains(&h.robot_id) {
            self.trial.do_send(LinkRejected {
                robot_id: Some(h.robot_id),
                reason: RejectReason::UnknownRobot,
            });
            self.send(&StationToRobot::Reject(Reject {
                reason: RejectReason::UnknownRobot,
                detail: bounded("robot id not configured"),
            }));
            self.closing = true;
            ctx.stop();
            return;
        }
        if h.protocol != PROTOCOL_VERSION {
            self.send(&StationToRobot::Reject(Reject {
                reason: RejectReason::ProtocolMismatch,
                detail: bounded("protocol version"),
            }));
            self.trial.do_send(LinkRejected {
                robot_id: Some(h.robot_id),
                reason: RejectReason::ProtocolMismatch,
            });
            self.closing = true;
            ctx.stop();
            return;
        }
        if self.settings.link.secret_for(h.robot_id).is_some() {
            // ops: challenge-response before the welcome
            let mut nonce = [0u8; auth::NONCE_BYTES];
            rand::Rng::fill(&mut rand::thread_rng(), &mut nonce[..]);
            self.send(&StationToRobot::Challenge(auth::challenge(&nonce)));
            self.pending_auth = Some((h, nonce, Instant::now()));
            return;
        }
        self.welcome(ctx, h);
    }

    /// ops: checks the answer to the challenge.
    fn on_auth(&mut self, ctx: &mut Context<Self>, a: &swarmlab_protocol::Auth) {
        let Some((h, nonce, _)) = self.pending_auth.take() else {
            return self.rx_error(ctx, "auth without challenge".into());
        };
        let ok = self
            .settings
            .link
            .secret_for(h.robot_id)
            .is_some_and(|s| auth::verify_auth(s.as_bytes(), &nonce, h.robot_id, a));
        if ok {
            self.welcome(ctx, h);
        } else {
            self.refuse(
                ctx,
                h.robot_id,
                RejectReason::AuthFailed,
                "authentication failed",
            );
        }
    }

    /// Rejects a robot that has not been welcomed (no disconnect is reported).
    fn refuse(&mut self, ctx: &mut Context<Self>, id: u16, reason: RejectReason, detail: &str) {
        self.send(&StationToRobot::Reject(Reject {
            reason,
            detail: bounded(detail),
        }));
        self.trial.do_send(LinkRejected {
            robot_id: Some(id),
            reason,
        });
        self.closing = true;
        ctx.stop();
    }

    fn welcome(&mut self, ctx: &mut Context<Self>, h: Hello) {
        self.robot_id = Some(h.robot_id);
        self.send(&StationToRobot::Welcome(Welcome {
            protocol: PROTOCOL_VERSION,
            tick_hz: self.settings.tick_hz,
        }));
        self.trial.do_send(RobotConnected {
            robot_id: h.robot_id,
            conn_id: self.conn_id,
            hello: h,
            link: ctx.address(),
        });
    }
}

impl Actor for RobotLink {
    type Context = Context<Self>;

    fn started(&mut self, ctx: &mut Context<Self>) {
        ctx.run_interval(Duration::from_millis(100), |act, ctx| {
            let now = Instant::now();
            if let Some((h, _, at)) = &act.pending_auth {
                if now.duration_since(*at)
                    > Duration::from_millis(act.settings.link.auth_timeout_ms)
                {
                    let id = h.robot_id;
                    act.refuse(
                        ctx,
                        id,
                        RejectReason::AuthFailed,
                        "no answer to the challenge",
                    );
                    return;
                }
            }
            if act.robot_id.is_none()
                && now.duration_since(act.opened)
                    > Duration::from_millis(u64::from(swarmlab_protocol::HANDSHAKE_TIMEOUT_MS))
            {
                act.reject(ctx, RejectReason::ProtocolError, "handshake timeout");
                return;
            }
            if now.duration_since(act.last_rx)
                > Duration::from_millis(u64::from(STATION_SILENCE_MS))
            {
                act.close(ctx, "silent for 1 s");
            }
        });
        ctx.run_interval(Duration::from_millis(250), |act, _| {
            if act.robot_id.is_some() {
                act.ping_nonce = act.ping_nonce.wrapping_add(1);
                act.ping_sent = Some((act.ping_nonce, Instant::now()));
                let nonce = act.ping_nonce;
                act.send(&StationToRobot::Ping(Ping { nonce }));
            }
        });
    }
}

impl Handler<Incoming> for RobotLink {
    type Result = ();
    fn handle(&mut self, msg: Incoming, ctx: &mut Context<Self>) {
        if self.closing {
            return;
        }
        self.last_rx = Instant::now();
        let line = match msg.0 {
            Ok(l) => l,
            Err(e) => return self.rx_error(ctx, e.to_string()),
        };
        let parsed: RobotToStation = match from_line(&line) {
            Ok(m) => m,
            Err(e) => return self.rx_error(ctx, e.to_string()),
        };
        match (self.robot_id, parsed) {
            (None, RobotToStation::Hello(h)) if self.pending_auth.is_none() => {
                self.on_hello(ctx, h)
            }
            (None, RobotToStation::Auth(a)) if self.pending_auth.is_some() => self.on_auth(ctx, &a),
            (None, RobotToStation::Hello(_)) => {
                let id = self.pending_auth.as_ref().map_or(0, |p| p.0.robot_id);
                self.refuse(ctx, id, RejectReason::AuthFailed, "expected auth");
            }
            (None, other) => {
                let kind = format!("{other:?}");
                self.rx_error(
                    ctx,
                    format!("before hello: {}", kind.split('(').next().unwrap_or("")),
                );
            }
            (Some(id), RobotToStation::Telemetry(t)) => {
                self.trial.do_send(RobotTelemetry {
                    robot_id: id,
                    conn_id: self.conn_id,
                    telemetry: t,
                    rtt_us: self.rtt_us,
                });
            }
            (Some(_), RobotToStation::Pong(p)) => {
                if let Some((n, at)) = self.ping_sent {
                    if n == p.nonce {
                        self.rtt_us = Some(at.elapsed().as_secs_f64() * 1e6);
                        self.ping_sent = None;
                    }
                }
            }
            (Some(_), RobotToStation::Hello(_)) => self.rx_error(ctx, "second hello".into()),
            (Some(_), RobotToStation::Error(e)) => {
                self.calibration_reply(CalibrationReply::Error(e))
            }
            (Some(_), RobotToStation::CalibrationReport(r)) => {
                self.calibration_reply(CalibrationReply::Report(r))
            }
            (Some(_), RobotToStation::CalibrationStored(c)) => {
                self.calibration_reply(CalibrationReply::Stored(c))
            }
            (Some(_), _) => {}
        }
    }
}

impl Handler<Closed> for RobotLink {
    type Result = ();
    fn handle(&mut self, _: Closed, ctx: &mut Context<Self>) {
        self.close(ctx, "connection closed");
    }
}

impl Handler<SendDrive> for RobotLink {
    type Result = ();
    fn handle(&mut self, msg: SendDrive, _: &mut Context<Self>) {
        if self.robot_id.is_some() && !self.closing {
            self.send(&StationToRobot::Drive(msg.0));
        }
    }
}

impl Handler<SendStop> for RobotLink {
    type Result = ();
    fn handle(&mut self, _: SendStop, _: &mut Context<Self>) {
        if self.robot_id.is_some() {
            self.send(&StationToRobot::Stop);
        }
    }
}

impl Handler<SendCalibration> for RobotLink {
    type Result = ();
    fn handle(&mut self, msg: SendCalibration, _: &mut Context<Self>) {
        if self.robot_id.is_none() || self.closing {
            let _ = msg.replies.try_send(CalibrationReply::Disconnected);
            return;
        }
        self.calibration = Some(msg.replies);
        self.send(&msg.msg);
    }
}

impl Handler<Replaced> for RobotLink {
    type Result = ();
    fn handle(&mut self, _: Replaced, ctx: &mut Context<Self>) {
        self.send(&StationToRobot::Reject(Reject {
            reason: RejectReason::Replaced,
            detail: bounded("replaced by a newer connection"),
        }));
        // the trial already knows: do not report a disconnect of the replaced connection
        self.robot_id = None;
        self.closing = true;
        ctx.stop();
    }
}
