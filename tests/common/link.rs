//! A raw robot for link tests: speaks protocol version 2 over a plain TCP socket (hello with a
//! nonce, checks the station's proof, answers the challenge, seals and opens lines).
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use swarmlab_protocol::codec::std_json::{from_line, to_line};
use swarmlab_protocol::{auth, RobotToStation, Session, StationToRobot, NONCE_BYTES};

/// `hello` for robot `id` with nonce `nonce`, one line.
pub fn hello_line(id: u16, nonce: &[u8; NONCE_BYTES]) -> String {
    let hex: String = nonce.iter().map(|b| format!("{b:02x}")).collect();
    format!(
        "{{\"type\":\"hello\",\"robot_id\":{id},\"firmware\":\"test\",\"protocol\":{},\"wheel_radius_m\":0.028,\"axle_length_m\":0.085,\"max_wheel_speed_rad_s\":14.0,\"nonce\":\"{hex}\"}}\n",
        swarmlab_protocol::PROTOCOL_VERSION
    )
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
    /// Connects as `id` and authenticates with `secret`.
    pub fn connect(addr: SocketAddr, id: u16, secret: &str) -> Result<RawRobot, Handshake> {
        let s = TcpStream::connect(addr).map_err(|e| Handshake::Refused(e.to_string()))?;
        s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        let mut w = s.try_clone().unwrap();
        let mut r = BufReader::new(s);
        let nr: [u8; NONCE_BYTES] = rand::random();
        w.write_all(hello_line(id, &nr).as_bytes()).unwrap();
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

/// The station's fleet secret (configured or generated).
pub fn secret(st: &swarmlab::station::StationHandle) -> String {
    st.cfg
        .link
        .fleet_secret
        .clone()
        .expect("a station always has a fleet secret")
}

/// Open file descriptors of this process.
pub fn open_fds() -> usize {
    std::fs::read_dir("/proc/self/fd").map_or(0, |d| d.count())
}
