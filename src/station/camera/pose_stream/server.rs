//! The station's pose-stream listener: accepts publishers on `camera.pose_listen`, runs the
//! handshake (robot id, the robot's key, mutual proofs), then writes each sealed pose into the
//! [`SimWorld`]; the robot leaves the world when its stream ends. One thread accepts, one
//! thread serves each connection (a handful of robots); peers that have not authenticated are
//! bounded in number (`link.max_connections`) and in time (`link.handshake_timeout_ms`), an
//! authenticated stream in its line rate (`link.max_lines_per_s`, bursts of 4 s worth) and
//! its bad lines ([`BAD_LINE_BUDGET`]).

use std::collections::BTreeMap;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use swarmlab_protocol::auth;

use super::{
    robot_link_key, stream_key, write_line, Lines, PoseRole, PoseStreamError, PublisherLine, Read,
    StationLine, BAD_LINE_BUDGET, MAX_ABS_M, SILENCE, VERSION,
};
use crate::config::{CameraSource, Config, LinkConfig};
use crate::robotics::Pose;
use crate::station::camera::{SimWorld, TruePose};

/// How often a connection's thread wakes to check for shutdown.
const POLL: Duration = Duration::from_millis(200);

/// What every connection's thread shares.
#[derive(Debug)]
struct Shared {
    world: SimWorld,
    role: PoseRole,
    /// Every stream is refused, for this reason.
    refuse_all: Option<String>,
    allowed: Vec<u16>,
    link: LinkConfig,
    handshake: Duration,
    max_pending: usize,
    pending: AtomicUsize,
    /// The current stream of each robot: its connection and a handle to close it.
    owners: Mutex<BTreeMap<u16, (u64, TcpStream)>>,
    stop: AtomicBool,
    /// Second (since start) of the last logged refusal, and refusals not logged since.
    last_warn_s: AtomicU64,
    suppressed: AtomicU64,
    started: Instant,
}

/// The running listener; dropping it (or [`PoseServer::stop`]) ends it and its streams.
#[derive(Debug)]
pub struct PoseServer {
    addr: SocketAddr,
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PoseServer {
    /// Binds `camera.pose_listen` (see [`crate::config::pose_listen`]) and starts accepting,
    /// or `None` when the configured camera takes no pose streams (a real camera). `cfg` must
    /// carry the robots' keys (the station's configuration after its secret is ensured).
    pub fn start(cfg: &Config, world: SimWorld) -> Result<Option<Self>, PoseStreamError> {
        let Some(listen) = crate::config::pose_listen(cfg).map_err(|e| PoseStreamError::Bind {
            addr: "(unset)".into(),
            reason: e.to_string(),
        })?
        else {
            return Ok(None);
        };
        let bind_err = |e: std::io::Error| PoseStreamError::Bind {
            addr: listen.clone(),
            reason: e.to_string(),
        };
        let listener = TcpListener::bind(&listen).map_err(bind_err)?;
        let addr = listener.local_addr().map_err(bind_err)?;
        let role = match cfg.camera.source {
            CameraSource::Poses => PoseRole::Detections,
            _ => PoseRole::Truth,
        };
        let refuse_all = (role == PoseRole::Truth && cfg.station.spawn_sim_robots).then(|| {
            "the station simulates its robots in its own process \
             (station.spawn_sim_robots = true)"
                .to_string()
        });
        let shared = Arc::new(Shared {
            world,
            role,
            refuse_all,
            allowed: cfg.robots.ids.clone(),
            link: cfg.link.clone(),
            handshake: Duration::from_millis(cfg.link.handshake_timeout_ms),
            max_pending: cfg.link.max_connections.max(1),
            pending: AtomicUsize::new(0),
            owners: Mutex::new(BTreeMap::new()),
            stop: AtomicBool::new(false),
            last_warn_s: AtomicU64::new(u64::MAX),
            suppressed: AtomicU64::new(0),
            started: Instant::now(),
        });
        let s = shared.clone();
        let thread = std::thread::Builder::new()
            .name("pose-stream".into())
            .spawn(move || accept_loop(&listener, &s))
            .map_err(|e| PoseStreamError::Io(format!("pose stream thread: {e}")))?;
        tracing::info!(listen = %addr, role = ?role, "camera: pose stream listening");
        Ok(Some(Self {
            addr,
            shared,
            thread: Some(thread),
        }))
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops accepting and ends every stream (their robots leave the world).
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        // wake the blocking accept
        let mut wake = self.addr;
        if wake.ip().is_unspecified() {
            wake.set_ip(match wake {
                SocketAddr::V4(_) => std::net::Ipv4Addr::LOCALHOST.into(),
                SocketAddr::V6(_) => std::net::Ipv6Addr::LOCALHOST.into(),
            });
        }
        let _ = TcpStream::connect_timeout(&wake, Duration::from_millis(200));
        if let Ok(owners) = self.shared.owners.lock() {
            for (_, s) in owners.values() {
                let _ = s.shutdown(std::net::Shutdown::Both);
            }
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for PoseServer {
    fn drop(&mut self) {
        if self.thread.is_some() {
            self.shutdown();
        }
    }
}

fn accept_loop(listener: &TcpListener, shared: &Arc<Shared>) {
    let mut next_conn = 1u64;
    for stream in listener.incoming() {
        if shared.stop.load(Ordering::SeqCst) {
            return;
        }
        let Ok(stream) = stream else { continue };
        if shared.pending.load(Ordering::SeqCst) >= shared.max_pending {
            refused(shared, None, "too many unauthenticated pose streams");
            continue; // dropped: closed at once
        }
        shared.pending.fetch_add(1, Ordering::SeqCst);
        let (conn, s) = (next_conn, shared.clone());
        next_conn += 1;
        let spawned = std::thread::Builder::new()
            .name(format!("pose-stream-{conn}"))
            .spawn(move || serve(stream, conn, &s));
        if spawned.is_err() {
            shared.pending.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

/// Logs a refusal, at most one a second (with the number left out since).
fn refused(shared: &Shared, robot: Option<u16>, reason: &str) {
    let now = shared.started.elapsed().as_secs();
    if shared.last_warn_s.swap(now, Ordering::Relaxed) == now {
        shared.suppressed.fetch_add(1, Ordering::Relaxed);
        return;
    }
    let suppressed = shared.suppressed.swap(0, Ordering::Relaxed);
    tracing::warn!(robot, suppressed, "pose stream refused: {reason}");
}

/// One connection: handshake, then its poses until it ends.
fn serve(stream: TcpStream, conn: u64, shared: &Shared) {
    let _ = stream.set_nodelay(true);
    let _ = stream.set_read_timeout(Some(POLL));
    let peer = stream.peer_addr().ok();
    let mut lines = Lines::new(stream);
    let hs = handshake(&mut lines, shared);
    shared.pending.fetch_sub(1, Ordering::SeqCst);
    let (id, mut session) = match hs {
        Ok(ok) => ok,
        Err((robot, reason)) => {
            refused(shared, robot, &reason);
            let msg = StationLine::Refused { reason };
            let _ = write_line(lines.stream(), &msg, None);
            return;
        }
    };
    if let Ok(handle) = lines.stream().try_clone() {
        if let Ok(mut owners) = shared.owners.lock() {
            if let Some((_, old)) = owners.insert(id, (conn, handle)) {
                let _ = old.shutdown(std::net::Shutdown::Both); // the newer stream wins
            }
        }
    }
    let welcome = StationLine::Welcome { role: shared.role };
    let ended = match write_line(lines.stream(), &welcome, Some(&mut session)) {
        Ok(()) => {
            tracing::info!(robot = id, conn, peer = ?peer, "pose stream: robot publishing");
            poses(&mut lines, &mut session, id, conn, shared)
        }
        Err(e) => e.to_string(),
    };
    shared.world.remove_streamed(id, conn);
    if let Ok(mut owners) = shared.owners.lock() {
        if owners.get(&id).is_some_and(|(c, _)| *c == conn) {
            owners.remove(&id);
        }
    }
    tracing::info!(robot = id, conn, reason = %ended, "pose stream: ended, the robot leaves the simulated world");
}

/// The next line before `deadline` (the connection's thread polls for shutdown meanwhile).
fn line_before(lines: &mut Lines, shared: &Shared, deadline: Instant) -> Result<String, String> {
    loop {
        if shared.stop.load(Ordering::SeqCst) {
            return Err("the station is shutting down".into());
        }
        match lines.next().map_err(|e| e.to_string())? {
            Read::Line(l) => return Ok(l),
            Read::Closed => return Err("closed".into()),
            Read::Pending if Instant::now() >= deadline => return Err("timed out".into()),
            Read::Pending => {}
        }
    }
}

type Refusal = (Option<u16>, String);

/// `pose_hello` to `auth`: the robot's id and its integrity session, or why it is refused.
fn handshake(
    lines: &mut Lines,
    shared: &Shared,
) -> Result<(u16, swarmlab_protocol::Session), Refusal> {
    let deadline = Instant::now() + shared.handshake;
    let first = line_before(lines, shared, deadline).map_err(|e| (None, e))?;
    let Ok(PublisherLine::PoseHello {
        version,
        robot_id: id,
        nonce,
    }) = serde_json::from_str(&first)
    else {
        return Err((None, "the first line must be a pose_hello".into()));
    };
    let no = |reason: String| (Some(id), reason);
    if version != VERSION {
        return Err(no(format!(
            "pose stream version {version}; this station speaks {VERSION}"
        )));
    }
    if let Some(r) = &shared.refuse_all {
        return Err(no(r.clone()));
    }
    if !shared.allowed.contains(&id) {
        return Err(no(format!("robot {id} is not in robots.ids")));
    }
    let key = robot_link_key(&shared.link, id)
        .map(|k| stream_key(k.as_bytes(), id))
        .ok_or_else(|| no(format!("the station has no key for robot {id}")))?;
    let mut robot_nonce = [0u8; swarmlab_protocol::NONCE_BYTES];
    auth::decode_hex(&nonce, &mut robot_nonce)
        .map_err(|_| no("pose_hello nonce is not 32 hex digits".into()))?;
    let mut station_nonce = [0u8; swarmlab_protocol::NONCE_BYTES];
    rand::Rng::fill(&mut rand::thread_rng(), &mut station_nonce[..]);
    let ch = auth::challenge(&key, &station_nonce, &robot_nonce, id)
        .map_err(|e| no(format!("challenge: {e}")))?;
    let challenge = StationLine::Challenge {
        nonce: ch.nonce.to_string(),
        proof: ch.proof.to_string(),
    };
    write_line(lines.stream(), &challenge, None).map_err(|e| no(e.to_string()))?;
    let answer = line_before(lines, shared, deadline).map_err(no)?;
    let Ok(PublisherLine::Auth { mac }) = serde_json::from_str(&answer) else {
        return Err(no("the answer to the challenge must be an auth".into()));
    };
    if mac.len() != swarmlab_protocol::MAC_HEX_LEN {
        return Err(no(format!("authentication failed for robot {id}")));
    }
    let auth = swarmlab_protocol::Auth {
        mac: swarmlab_protocol::bounded(&mac),
    };
    auth::verify_auth(&key, &station_nonce, &robot_nonce, id, &auth)
        .map(|s| (id, s))
        .ok_or_else(|| no(format!("authentication failed for robot {id}")))
}

/// A token bucket: `rate` lines a second, bursts of 4 s worth.
#[derive(Debug)]
struct Budget {
    tokens: f64,
    rate: f64,
    at: Instant,
}

impl Budget {
    fn new(rate: u32) -> Self {
        let rate = f64::from(rate.max(1));
        Self {
            tokens: 4.0 * rate,
            rate,
            at: Instant::now(),
        }
    }

    fn take(&mut self) -> bool {
        let now = Instant::now();
        let dt = now.saturating_duration_since(self.at).as_secs_f64();
        self.at = now;
        self.tokens = (self.tokens + dt * self.rate).min(4.0 * self.rate);
        if self.tokens < 1.0 {
            return false;
        }
        self.tokens -= 1.0;
        true
    }
}

/// The pose of a `pose` payload, if it is one and plausible.
fn parse_pose(payload: &str) -> Option<TruePose> {
    let Ok(PublisherLine::Pose {
        x_m,
        y_m,
        theta,
        applied_seq,
    }) = serde_json::from_str(payload)
    else {
        return None;
    };
    let ok = |v: f64, lim: f64| v.is_finite() && v.abs() <= lim;
    (ok(x_m, MAX_ABS_M) && ok(y_m, MAX_ABS_M) && ok(theta, 1e6)).then_some(TruePose {
        pose: Pose {
            x: x_m,
            y: y_m,
            theta,
        },
        // without a sequence the pose shows every drive so far (motion capture)
        applied_seq: applied_seq.unwrap_or(u32::MAX),
    })
}

/// An authenticated stream's poses into the world until it ends; returns why it ended.
fn poses(
    lines: &mut Lines,
    session: &mut swarmlab_protocol::Session,
    id: u16,
    conn: u64,
    shared: &Shared,
) -> String {
    let mut budget = Budget::new(shared.link.max_lines_per_s);
    let mut bad = 0u32;
    let mut heard = Instant::now();
    loop {
        if shared.stop.load(Ordering::SeqCst) {
            return "the station is shutting down".into();
        }
        let line = match lines.next() {
            Ok(Read::Line(l)) => l,
            Ok(Read::Closed) => return "closed".into(),
            Ok(Read::Pending) if heard.elapsed() >= SILENCE => {
                return format!("silent for {} ms", SILENCE.as_millis())
            }
            Ok(Read::Pending) => continue,
            Err(e) => return e.to_string(),
        };
        heard = Instant::now();
        if !budget.take() {
            return format!("more than {} lines a second", shared.link.max_lines_per_s);
        }
        match session.open(&line).ok().and_then(parse_pose) {
            Some(p) => {
                let current = shared
                    .owners
                    .lock()
                    .is_ok_and(|o| o.get(&id).is_some_and(|(c, _)| *c == conn));
                if !current {
                    return "replaced by a newer stream".into();
                }
                shared.world.set_streamed(id, p, conn);
            }
            None => {
                bad += 1;
                if bad > BAD_LINE_BUDGET {
                    return format!("more than {BAD_LINE_BUDGET} bad lines");
                }
            }
        }
    }
}
