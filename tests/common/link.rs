//! A raw robot for link tests: speaks the current protocol over a plain TCP socket (hello with
//! a nonce and the proof of its key, checks the station's proof, answers the challenge, seals
//! and opens lines); the hello of a peer without the key; a connection flood from many loopback
//! source addresses.
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use swarmlab_protocol::codec::std_json::{from_line, to_line};
use swarmlab_protocol::{auth, RobotToStation, Session, StationToRobot, MAC_BYTES, NONCE_BYTES};

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// `hello` for robot `id` with nonce `nonce` and `proof` (hex), one line.
pub fn hello_with_proof(id: u16, nonce: &[u8; NONCE_BYTES], proof: &str) -> String {
    format!(
        "{{\"type\":\"hello\",\"robot_id\":{id},\"firmware\":\"test\",\"protocol\":{},\"wheel_radius_m\":0.028,\"axle_length_m\":0.085,\"max_wheel_speed_rad_s\":14.0,\"nonce\":\"{}\",\"proof\":\"{proof}\"}}\n",
        swarmlab_protocol::PROTOCOL_VERSION,
        hex(nonce)
    )
}

/// `hello` for robot `id` with nonce `nonce` from a peer without the robot's key (a proof of
/// zeros), one line.
pub fn hello_line(id: u16, nonce: &[u8; NONCE_BYTES]) -> String {
    hello_with_proof(id, nonce, &hex(&[0; MAC_BYTES]))
}

/// `hello` for robot `id` with nonce `nonce` proving `key`, one line.
pub fn keyed_hello(id: u16, nonce: &[u8; NONCE_BYTES], key: &str) -> String {
    let proof = auth::hello_proof(key.as_bytes(), nonce, id).unwrap();
    hello_with_proof(id, nonce, &proof)
}

/// An authenticated raw robot connection.
pub struct RawRobot {
    pub id: u16,
    pub w: TcpStream,
    pub r: BufReader<TcpStream>,
    pub session: Session,
    /// The welcome line as received (sealed).
    pub welcome: String,
}

/// What a handshake attempt ended with.
#[derive(Debug)]
pub enum Handshake {
    /// The station's answer when it was not a challenge (a reject, or nothing: empty).
    Refused(String),
    /// The station's proof did not verify.
    BadProof,
}

impl RawRobot {
    /// Connects as `id` and authenticates with `secret` (the robot's key).
    pub fn connect(addr: SocketAddr, id: u16, secret: &str) -> Result<RawRobot, Handshake> {
        let s = TcpStream::connect(addr).map_err(|e| Handshake::Refused(e.to_string()))?;
        s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        let mut w = s.try_clone().unwrap();
        let mut r = BufReader::new(s);
        let nr: [u8; NONCE_BYTES] = rand::random();
        w.write_all(keyed_hello(id, &nr, secret).as_bytes())
            .unwrap();
        let l = read(&mut r);
        let Ok(StationToRobot::Challenge(c)) = from_line::<StationToRobot>(&l) else {
            return Err(Handshake::Refused(l));
        };
        let (a, session) = auth::answer_challenge(secret.as_bytes(), &c, &nr, id)
            .map_err(|_| Handshake::BadProof)?;
        w.write_all(to_line(&RobotToStation::Auth(a)).unwrap().as_bytes())
            .unwrap();
        let mut robot = RawRobot {
            id,
            w,
            r,
            session,
            welcome: String::new(),
        };
        let l = read(&mut robot.r);
        match robot.open(&l) {
            Some(StationToRobot::Welcome(_)) => {
                robot.welcome = l;
                Ok(robot)
            }
            _ => Err(Handshake::Refused(l)),
        }
    }

    /// A sealed line for `m` (advances the counter), with its newline.
    pub fn seal(&mut self, m: &RobotToStation) -> String {
        let line = to_line(m).unwrap();
        let payload = line.trim_end();
        format!("{payload}{}\n", self.session.seal(payload.as_bytes()))
    }

    /// A sealed line for any `payload` (advances the counter), with its newline.
    pub fn seal_payload(&mut self, payload: &str) -> String {
        format!("{payload}{}\n", self.session.seal(payload.as_bytes()))
    }

    pub fn send(&mut self, m: &RobotToStation) {
        let l = self.seal(m);
        self.w.write_all(l.as_bytes()).unwrap();
    }

    pub fn send_raw(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.w.write_all(bytes)
    }

    /// Opens a received line; None if it does not verify or parse.
    pub fn open(&mut self, line: &str) -> Option<StationToRobot> {
        let payload = self.session.open(line.trim_end()).ok()?;
        from_line(payload).ok()
    }

    /// The next line from the station, opened (unsealed lines are returned as they are
    /// parsed, e.g. a `reject`); None on timeout or close.
    pub fn recv(&mut self) -> Option<StationToRobot> {
        let l = read(&mut self.r);
        if l.is_empty() {
            return None;
        }
        self.open(&l).or_else(|| from_line(l.trim_end()).ok())
    }
}

/// Reads one line (empty on timeout or close).
pub fn read(r: &mut BufReader<TcpStream>) -> String {
    let mut l = String::new();
    let _ = r.read_line(&mut l);
    l
}

/// The connection robot `id` is on, if it is connected.
pub fn conn_of(st: &swarmlab::station::StationHandle, id: u16) -> Option<u64> {
    st.call(swarmlab::station::trial::GetStatus)
        .unwrap()
        .robots
        .iter()
        .find(|r| r.robot_id == id)
        .and_then(|r| r.conn_id)
}

/// A lock the tests of one binary take to run one at a time (a test that counts the
/// process's open files, or one that needs the cores to itself).
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// The key robot `id` of the station proves (derived from its master secret unless configured).
pub fn key(st: &swarmlab::station::StationHandle, id: u16) -> String {
    st.cfg
        .link
        .key_for(id)
        .expect("a station has a key for every robot")
}

/// Open file descriptors of this process.
pub fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").map_or(0, |d| d.count())
}

/// A loopback source address 127.0.x.y (the whole 127/8 is local on Linux).
pub fn loopback(x: u8, y: u8) -> IpAddr {
    IpAddr::V4(Ipv4Addr::new(127, 0, x, y))
}

/// A connection flood against `target`: tasks spread over `sources`, each connecting from its
/// address, sending `line` and reading until the station closes, paced to `per_s` connections
/// per second in total (as fast as they can when the station is slower).
pub struct Flood {
    stop: Arc<AtomicBool>,
    done: Arc<AtomicU64>,
    failed: Arc<AtomicU64>,
    started: Instant,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Flood {
    pub fn start(target: SocketAddr, sources: Vec<IpAddr>, per_s: f64, line: String) -> Flood {
        let stop = Arc::new(AtomicBool::new(false));
        let done = Arc::new(AtomicU64::new(0));
        let failed = Arc::new(AtomicU64::new(0));
        let (st, dn, fl) = (stop.clone(), done.clone(), failed.clone());
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(async move {
                let n = sources.len().max(1);
                let period = Duration::from_secs_f64(n as f64 / per_s);
                let line = Arc::new(line);
                let tasks: Vec<_> = sources
                    .into_iter()
                    .enumerate()
                    .map(|(i, src)| {
                        let (st, dn, fl, line) = (st.clone(), dn.clone(), fl.clone(), line.clone());
                        tokio::spawn(async move {
                            // spread the tasks' first connections over one period
                            tokio::time::sleep(period.mul_f64(i as f64 / n as f64)).await;
                            let mut tick = tokio::time::interval(period);
                            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
                            while !st.load(Ordering::Relaxed) {
                                tick.tick().await;
                                let counter = if flood_once(src, target, &line).await {
                                    &dn
                                } else {
                                    &fl
                                };
                                counter.fetch_add(1, Ordering::Relaxed);
                            }
                        })
                    })
                    .collect();
                for t in tasks {
                    let _ = t.await;
                }
            });
        });
        Flood {
            stop,
            done,
            failed,
            started: Instant::now(),
            thread: Some(thread),
        }
    }

    /// Connections that were made, sent their line and were closed by the station.
    pub fn done(&self) -> u64 {
        self.done.load(Ordering::Relaxed)
    }

    /// Connection attempts that failed (refused, reset, timed out).
    pub fn failed(&self) -> u64 {
        self.failed.load(Ordering::Relaxed)
    }

    /// Completed connections per second since the start.
    pub fn rate(&self) -> f64 {
        self.done() as f64 / self.started.elapsed().as_secs_f64()
    }

    /// Stops and waits for the flood; returns the completed connections per second.
    pub fn stop(mut self) -> f64 {
        let rate = self.rate();
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        rate
    }
}

impl Drop for Flood {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

/// One flood connection from `src`: connect, send `line` (nothing when empty: a silent holder),
/// read until the station closes. True when it ran to the station's close.
async fn flood_once(src: IpAddr, target: SocketAddr, line: &str) -> bool {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let run = async {
        let s = tokio::net::TcpSocket::new_v4()?;
        s.bind(SocketAddr::new(src, 0))?;
        let mut c = s.connect(target).await?;
        c.write_all(line.as_bytes()).await?;
        let mut buf = [0u8; 512];
        while c.read(&mut buf).await? > 0 {}
        Ok::<_, std::io::Error>(())
    };
    matches!(
        tokio::time::timeout(Duration::from_secs(3), run).await,
        Ok(Ok(()))
    )
}
