//! The robot's side of authentication and line integrity: its connection nonce, the answer to
//! the station's challenge (after checking the station's proof), and sealing / opening lines
//! with the session key (see [`swarmlab_protocol::secure`]).

use swarmlab_protocol::{
    auth, decode, CodecError, ErrorCode, IntegrityError, RobotToStation, Session, StationToRobot,
    INTEGRITY_BUDGET, NONCE_BYTES,
};

use super::Robot;
use crate::hal::{BatteryAdc, ByteStream, CalibrationStore, StatusLed};
use crate::link::{LinkState, LostReason};
use embedded_hal::pwm::SetDutyCycle;

/// The robot's key (HMAC secret) shared with the station: by default derived by the station
/// from its master secret for this robot's id alone (`swarmlab link key --id N` prints it, see
/// [`swarmlab_protocol::keys`]), or a shared fleet secret when the station is so configured.
#[derive(Clone)]
pub struct Secret(heapless::Vec<u8, { super::MAX_SECRET }>);

impl Secret {
    /// A secret from bytes; `None` if empty or longer than [`super::MAX_SECRET`].
    pub fn new(bytes: &[u8]) -> Option<Self> {
        if bytes.is_empty() {
            return None;
        }
        heapless::Vec::from_slice(bytes).ok().map(Secret)
    }
    /// The bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.0
    }
}

impl core::fmt::Debug for Secret {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("Secret(..)")
    }
}

/// The robot's nonce for connection number `n`: the first bytes of `SHA-256(seed || n)`,
/// unpredictable as long as the seed is (the board fills [`super::RobotConfig::nonce_seed`]
/// from its hardware random number generator at boot).
pub(super) fn connection_nonce(seed: &[u8; 32], n: u64) -> [u8; NONCE_BYTES] {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    h.update(seed);
    h.update(n.to_be_bytes());
    let d = h.finalize();
    let mut out = [0u8; NONCE_BYTES];
    out.copy_from_slice(&d[..NONCE_BYTES]);
    out
}

/// Where in the `busy` retry window the robot comes back after loss number `n`: two bytes of
/// `SHA-256(seed || "busy" || n)`, as unpredictable as the seed (see [`connection_nonce`]).
pub(super) fn retry_jitter(seed: &[u8; 32], n: u64) -> u16 {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    h.update(seed);
    h.update(b"busy");
    h.update(n.to_be_bytes());
    let d = h.finalize();
    u16::from_be_bytes([d[0], d[1]])
}

/// A received line after the integrity check and decoding.
pub(super) enum Inbound {
    Msg(StationToRobot),
    Bad(CodecError),
    /// Failed its integrity check (bad tag, replayed counter, not sealed).
    Integrity,
}

/// Opens (when a session is running) and decodes one received line. Before the handshake
/// lines are plain; after it only sealed lines count, except a plain `reject` (the station
/// refusing the answer cannot seal it, and a forged one only closes the link, which an on-path
/// attacker can do anyway).
pub(super) fn open_line(session: &mut Option<Session>, line: &str) -> Inbound {
    let plain = |l: &str| match decode::<StationToRobot>(l.as_bytes()) {
        Ok(m) => Inbound::Msg(m),
        Err(e) => Inbound::Bad(e),
    };
    match session {
        None => plain(line),
        Some(s) => match s.open(line) {
            Ok(payload) => plain(payload),
            Err(IntegrityError::Unsealed) => match decode::<StationToRobot>(line.as_bytes()) {
                Ok(m @ StationToRobot::Reject(_)) => Inbound::Msg(m),
                _ => Inbound::Integrity,
            },
            Err(_) => Inbound::Integrity,
        },
    }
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
    /// A `challenge`: check the station's proof, answer, start the session.
    pub(super) fn on_challenge(&mut self, c: &swarmlab_protocol::Challenge, now_ms: u64) {
        if self.link.state() != LinkState::HelloSent {
            self.unexpected("challenge");
            return;
        }
        let Some(secret) = &self.cfg.secret else {
            self.error(ErrorCode::AuthUnavailable, "no secret configured");
            return;
        };
        match auth::answer_challenge(secret.as_bytes(), c, &self.nonce, self.cfg.robot_id) {
            Ok((a, session)) => {
                self.link.on_challenge(now_ms);
                self.send(&RobotToStation::Auth(a));
                self.session = Some(session);
            }
            Err(auth::AuthError::StationProof) => {
                // not our station (or another secret): do not answer, try again later
                self.stats.auth_failures = self.stats.auth_failures.saturating_add(1);
                self.lose(now_ms, LostReason::Rejected, true);
            }
            Err(_) => self.error(ErrorCode::AuthUnavailable, "bad challenge"),
        }
    }

    /// A line that failed its integrity check: dropped and counted; past the budget the link
    /// is closed.
    pub(super) fn on_integrity_failure(&mut self, now_ms: u64) {
        self.stats.integrity_drops = self.stats.integrity_drops.saturating_add(1);
        self.conn_integrity = self.conn_integrity.saturating_add(1);
        if self.conn_integrity > INTEGRITY_BUDGET {
            self.lose(now_ms, LostReason::ProtocolError, false);
        }
    }

    /// Appends `payload` (one JSON line without its newline) to the send buffer, sealed when a
    /// session runs; false if it does not fit (nothing is appended then).
    pub(super) fn queue_line(&mut self, payload: &[u8]) -> bool {
        let room = self.tx.capacity() - self.tx.len();
        match &mut self.session {
            Some(s) => {
                let trailer = s.seal(payload);
                if payload.len() + trailer.len() + 1 > room {
                    return false;
                }
                let _ = self.tx.extend_from_slice(payload);
                let _ = self.tx.extend_from_slice(trailer.as_bytes());
            }
            None => {
                if payload.len() + 1 > room {
                    return false;
                }
                let _ = self.tx.extend_from_slice(payload);
            }
        }
        self.tx.push(b'\n').is_ok()
    }
}
