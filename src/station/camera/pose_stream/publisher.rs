//! `robot-sim`'s side of a pose stream: a thread that connects to the station's pose port,
//! authenticates with the robot's key and sends the newest pose it was given (latest wins,
//! at least every [`HEARTBEAT`], at most every [`MIN_INTERVAL`] unless a new drive shows), and
//! reconnects with a short backoff when the station goes away or refuses. The robot's own
//! loop only stores its pose ([`PosePublisher::publish`]) and never waits for the network.

use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use swarmlab_protocol::auth;

use super::{
    stream_key, write_line, Lines, PoseRole, PoseStreamError, PublisherLine, Read, StationLine,
    HEARTBEAT, VERSION,
};
use crate::station::camera::TruePose;

/// Shortest time between two poses of the same drive.
pub const MIN_INTERVAL: Duration = Duration::from_millis(5);
const CONNECT_TIMEOUT: Duration = Duration::from_secs(1);
/// How long the publisher waits for each handshake line.
const HANDSHAKE_WAIT: Duration = Duration::from_secs(2);
const MIN_BACKOFF: Duration = Duration::from_millis(250);
const MAX_BACKOFF: Duration = Duration::from_secs(2);

/// The newest pose and how many were stored.
#[derive(Debug, Default)]
struct Latest {
    version: u64,
    pose: Option<TruePose>,
}

#[derive(Debug, Default)]
struct Shared {
    latest: Mutex<Latest>,
    changed: Condvar,
    stop: AtomicBool,
    /// The station's answer in the current session's `welcome`.
    role: Mutex<Option<PoseRole>>,
}

/// A robot's pose stream to the station; dropping it closes the stream.
#[derive(Debug)]
pub struct PosePublisher {
    shared: Arc<Shared>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PosePublisher {
    /// Starts publishing robot `id`'s poses to the pose port `addr`, authenticated with the
    /// robot's link key `link_key`.
    pub fn start(addr: SocketAddr, id: u16, link_key: &str) -> Self {
        let shared = Arc::new(Shared::default());
        let key = stream_key(link_key.as_bytes(), id);
        let s = shared.clone();
        let thread = std::thread::Builder::new()
            .name(format!("pose-publisher-{id}"))
            .spawn(move || run(addr, id, &key, &s))
            .ok();
        Self { shared, thread }
    }

    /// Stores the robot's newest pose (sent by the publisher's thread).
    pub fn publish(&self, p: TruePose) {
        if let Ok(mut l) = self.shared.latest.lock() {
            l.version += 1;
            l.pose = Some(p);
        }
        self.shared.changed.notify_one();
    }

    /// What the station does with the poses, while a session is up.
    pub fn role(&self) -> Option<PoseRole> {
        self.shared.role.lock().ok().and_then(|r| *r)
    }
}

impl Drop for PosePublisher {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.changed.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Sessions until stopped, with a backoff between them; each distinct failure logged once.
fn run(addr: SocketAddr, id: u16, key: &[u8; 32], shared: &Shared) {
    let mut backoff = MIN_BACKOFF;
    let mut last_error: Option<String> = None;
    while !shared.stop.load(Ordering::SeqCst) {
        let mut welcomed = false;
        let res = session(addr, id, key, shared, &mut welcomed);
        if let Ok(mut r) = shared.role.lock() {
            *r = None;
        }
        let e = match res {
            Ok(()) => return,
            Err(e) => e,
        };
        if welcomed {
            backoff = MIN_BACKOFF;
            last_error = None;
        }
        let msg = e.to_string();
        if last_error.as_deref() != Some(msg.as_str()) {
            tracing::warn!(robot = id, %addr, error = %msg, "pose stream: not publishing, retrying");
        }
        last_error = Some(msg);
        let wait = match e {
            PoseStreamError::Refused(_) => MAX_BACKOFF,
            _ => backoff,
        };
        backoff = (backoff * 2).min(MAX_BACKOFF);
        let until = Instant::now() + wait;
        while Instant::now() < until && !shared.stop.load(Ordering::SeqCst) {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// The next handshake line, within [`HANDSHAKE_WAIT`].
fn handshake_line(lines: &mut Lines) -> Result<String, PoseStreamError> {
    let deadline = Instant::now() + HANDSHAKE_WAIT;
    loop {
        match lines.next()? {
            Read::Line(l) => return Ok(l),
            Read::Closed => return Err(PoseStreamError::Io("the station closed".into())),
            Read::Pending if Instant::now() >= deadline => {
                return Err(PoseStreamError::Io("the station did not answer".into()))
            }
            Read::Pending => {}
        }
    }
}

fn refused_or(line: &str, what: &str) -> PoseStreamError {
    match serde_json::from_str(line) {
        Ok(StationLine::Refused { reason }) => PoseStreamError::Refused(reason),
        _ => PoseStreamError::Protocol(format!("expected {what}, got {line:?}")),
    }
}

/// Connects and authenticates: the sealed session, the station's role for the poses.
fn connect(
    addr: SocketAddr,
    id: u16,
    key: &[u8; 32],
) -> Result<(TcpStream, swarmlab_protocol::Session, PoseRole), PoseStreamError> {
    let stream = TcpStream::connect_timeout(&addr, CONNECT_TIMEOUT)?;
    stream.set_nodelay(true)?;
    stream.set_read_timeout(Some(Duration::from_millis(100)))?;
    let mut lines = Lines::new(stream.try_clone()?);
    let mut nonce = [0u8; swarmlab_protocol::NONCE_BYTES];
    rand::Rng::fill(&mut rand::thread_rng(), &mut nonce[..]);
    let hex: swarmlab_protocol::NonceHex = auth::encode_hex(&nonce);
    let hello = PublisherLine::PoseHello {
        version: VERSION,
        robot_id: id,
        nonce: hex.to_string(),
    };
    write_line(&stream, &hello, None)?;
    let l = handshake_line(&mut lines)?;
    let Ok(StationLine::Challenge { nonce: ns, proof }) = serde_json::from_str(&l) else {
        return Err(refused_or(&l, "a challenge"));
    };
    let (ns, proof) = (
        swarmlab_protocol::bounded(&ns),
        swarmlab_protocol::bounded(&proof),
    );
    let challenge = swarmlab_protocol::Challenge { nonce: ns, proof };
    let (answer, mut session) = auth::answer_challenge(key, &challenge, &nonce, id)
        .map_err(|e| PoseStreamError::Protocol(format!("the station's challenge: {e}")))?;
    let reply = PublisherLine::Auth {
        mac: answer.mac.to_string(),
    };
    write_line(&stream, &reply, None)?;
    let l = handshake_line(&mut lines)?;
    let welcome = session
        .open(&l)
        .ok()
        .and_then(|p| serde_json::from_str::<StationLine>(p).ok());
    match welcome {
        Some(StationLine::Welcome { role }) => Ok((stream, session, role)),
        _ => Err(refused_or(&l, "a sealed welcome")),
    }
}

/// One session: connects, authenticates, then sends poses until stopped (`Ok`) or the
/// connection fails.
fn session(
    addr: SocketAddr,
    id: u16,
    key: &[u8; 32],
    shared: &Shared,
    welcomed: &mut bool,
) -> Result<(), PoseStreamError> {
    let (stream, mut session, role) = connect(addr, id, key)?;
    *welcomed = true;
    if let Ok(mut r) = shared.role.lock() {
        *r = Some(role);
    }
    tracing::info!(robot = id, %addr, ?role, "pose stream: publishing the robot's pose");
    let mut sent: Option<(u64, Instant, u32)> = None;
    loop {
        let pose = {
            let Ok(mut l) = shared.latest.lock() else {
                return Ok(());
            };
            loop {
                if shared.stop.load(Ordering::SeqCst) {
                    return Ok(());
                }
                let due = match (sent, l.pose) {
                    (_, None) => None,
                    (None, Some(p)) => Some(p),
                    (Some((v, at, seq)), Some(p)) => {
                        let age = at.elapsed();
                        let fresh = l.version != v && (age >= MIN_INTERVAL || p.applied_seq != seq);
                        (fresh || age >= HEARTBEAT).then_some(p)
                    }
                };
                if let Some(p) = due {
                    sent = Some((l.version, Instant::now(), p.applied_seq));
                    break p;
                }
                // until the rate limit or the heartbeat is due (a new pose wakes it earlier)
                let wait = match sent {
                    Some((v, at, _)) if l.version != v => MIN_INTERVAL.saturating_sub(at.elapsed()),
                    Some((_, at, _)) => HEARTBEAT.saturating_sub(at.elapsed()),
                    None => HEARTBEAT,
                };
                let wait = wait.max(Duration::from_millis(1));
                let Ok((next, _)) = shared.changed.wait_timeout(l, wait) else {
                    return Ok(());
                };
                l = next;
            }
        };
        let line = PublisherLine::Pose {
            x_m: pose.pose.x,
            y_m: pose.pose.y,
            theta: pose.pose.theta,
            applied_seq: Some(pose.applied_seq),
        };
        write_line(&stream, &line, Some(&mut session))?;
    }
}
