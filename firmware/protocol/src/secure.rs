//! Mutual authentication and per-line integrity (protocol version 3).
//!
//! Both sides know the robot's key `S` (by default derived from the station's master secret for
//! this robot id alone, see [`crate::keys`]; or a shared fleet secret when so configured). The
//! robot sends a fresh random nonce `Nr` in `hello` together with a proof of `S` over it, which
//! the station checks before it keeps any state for the connection (see "Admission" in
//! `docs/robot-link.md`); the station answers with its own nonce `Ns` and a proof that it knows
//! `S`; the robot checks that proof before it answers:
//!
//! ```text
//! hello proof    = HMAC-SHA256(S, "swarmlab-v3 hello"   || Nr || id_be16)         (hello.proof)
//! station proof  = HMAC-SHA256(S, "swarmlab-v3 station" || Nr || Ns || id_be16)   (challenge.proof)
//! robot proof    = HMAC-SHA256(S, "swarmlab-v3 robot"   || Ns || Nr || id_be16)   (auth.mac)
//! session key K  = HMAC-SHA256(S, "swarmlab-v3 session" || Ns || Nr || id_be16)
//! ```
//!
//! The hello proof shows the station, in the connection's first line, that the peer holds the
//! key of the id it claims; it is not fresh (a recorded hello can be sent again), so it only
//! buys the peer a place in the handshake: the station remembers recent hello nonces per robot
//! and refuses one it has seen, and only the robot proof over the station's fresh nonce
//! authenticates.
//!
//! Every line after `auth` (in both directions, starting with the station's `welcome`) is
//! *sealed*: the JSON payload, a tab, the sender's counter in decimal, a tab, and the first
//! [`TAG_BYTES`] bytes of `HMAC-SHA256(K, dir || counter_be64 || payload)` in lower-case hex,
//! where `dir` is `b'S'` for station-to-robot and `b'R'` for robot-to-station:
//!
//! ```text
//! {"type":"drive","epoch":0,"seq":42,...}\t17\t3f9a0c5e11d2b7a4
//! ```
//!
//! A tab cannot occur unescaped inside JSON, so the trailer splits off unambiguously. Each
//! sender's counter starts at 1 and increases by one per line; a receiver drops a line whose
//! tag does not verify ([`IntegrityError::BadTag`]) or whose counter is not above the last one
//! it accepted ([`IntegrityError::Replay`]), counts it, and closes the link past a small budget.
//! The direction byte stops a line being reflected back to its sender; the nonces of both sides
//! make every session key fresh, so lines of one connection are worthless in another.
//!
//! Not protected: confidentiality (lines are readable), and availability (an on-path attacker
//! can always cut the TCP connection).

use hmac::{Hmac, Mac};
use sha2::Sha256;

use crate::crypto::{decode_hex, encode_hex, AuthError, MAC_BYTES, NONCE_BYTES};

type HmacSha256 = Hmac<Sha256>;

/// Bytes of the truncated per-line tag (64 bits).
pub const TAG_BYTES: usize = 8;
/// Longest trailer: tab, up to 20 counter digits, tab, the hex tag.
pub const TRAILER_MAX: usize = 2 + 20 + 2 * TAG_BYTES;

const HELLO_LABEL: &[u8] = b"swarmlab-v3 hello";
const STATION_LABEL: &[u8] = b"swarmlab-v3 station";
const ROBOT_LABEL: &[u8] = b"swarmlab-v3 robot";
const SESSION_LABEL: &[u8] = b"swarmlab-v3 session";

/// Who holds a [`Session`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Station,
    Robot,
}

impl Role {
    fn tx_dir(self) -> u8 {
        match self {
            Role::Station => b'S',
            Role::Robot => b'R',
        }
    }
    fn rx_dir(self) -> u8 {
        match self {
            Role::Station => b'R',
            Role::Robot => b'S',
        }
    }
}

/// Why a received line was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntegrityError {
    /// No counter / tag trailer, or one that does not parse.
    Unsealed,
    /// The tag does not match the payload and counter.
    BadTag,
    /// The counter is not above the last accepted one.
    Replay,
}

impl core::fmt::Display for IntegrityError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            IntegrityError::Unsealed => "line without a valid counter and tag",
            IntegrityError::BadTag => "line tag does not verify",
            IntegrityError::Replay => "line counter not increasing (replay)",
        })
    }
}

#[cfg(feature = "std")]
impl std::error::Error for IntegrityError {}

fn keyed(secret: &[u8]) -> Result<HmacSha256, AuthError> {
    <HmacSha256 as Mac>::new_from_slice(secret).map_err(|_| AuthError::BadKey)
}

/// HMAC-SHA256 of `secret` over the concatenation of `parts`.
pub fn mac_over(secret: &[u8], parts: &[&[u8]]) -> Result<[u8; MAC_BYTES], AuthError> {
    let mut m = keyed(secret)?;
    for p in parts {
        m.update(p);
    }
    let mut out = [0u8; MAC_BYTES];
    out.copy_from_slice(&m.finalize().into_bytes());
    Ok(out)
}

fn derive(
    secret: &[u8],
    label: &[u8],
    first: &[u8; NONCE_BYTES],
    second: &[u8; NONCE_BYTES],
    robot_id: u16,
) -> Result<[u8; MAC_BYTES], AuthError> {
    mac_over(secret, &[label, first, second, &robot_id.to_be_bytes()])
}

/// The robot's proof of its key over its own nonce, sent in `hello.proof`.
pub fn hello_proof(
    secret: &[u8],
    robot_nonce: &[u8; NONCE_BYTES],
    robot_id: u16,
) -> Result<[u8; MAC_BYTES], AuthError> {
    mac_over(secret, &[HELLO_LABEL, robot_nonce, &robot_id.to_be_bytes()])
}

/// The station's proof of the secret, sent in `challenge.proof`.
pub fn station_proof(
    secret: &[u8],
    robot_nonce: &[u8; NONCE_BYTES],
    station_nonce: &[u8; NONCE_BYTES],
    robot_id: u16,
) -> Result<[u8; MAC_BYTES], AuthError> {
    derive(secret, STATION_LABEL, robot_nonce, station_nonce, robot_id)
}

/// The robot's proof of the secret, sent in `auth.mac`.
pub fn robot_proof(
    secret: &[u8],
    station_nonce: &[u8; NONCE_BYTES],
    robot_nonce: &[u8; NONCE_BYTES],
    robot_id: u16,
) -> Result<[u8; MAC_BYTES], AuthError> {
    derive(secret, ROBOT_LABEL, station_nonce, robot_nonce, robot_id)
}

/// Compares two byte strings in time independent of where they differ.
pub fn ct_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The integrity state of one authenticated connection.
#[derive(Clone)]
pub struct Session {
    mac: HmacSha256,
    role: Role,
    tx: u64,
    rx: u64,
}

impl core::fmt::Debug for Session {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Session")
            .field("role", &self.role)
            .field("tx", &self.tx)
            .field("rx", &self.rx)
            .finish_non_exhaustive()
    }
}

impl Session {
    /// Derives the session key from the secret and both nonces.
    pub fn new(
        secret: &[u8],
        station_nonce: &[u8; NONCE_BYTES],
        robot_nonce: &[u8; NONCE_BYTES],
        robot_id: u16,
        role: Role,
    ) -> Result<Self, AuthError> {
        let key = derive(secret, SESSION_LABEL, station_nonce, robot_nonce, robot_id)?;
        Ok(Self {
            mac: keyed(&key)?,
            role,
            tx: 0,
            rx: 0,
        })
    }

    fn tag(&self, dir: u8, counter: u64, payload: &[u8]) -> [u8; TAG_BYTES] {
        let mut m = self.mac.clone();
        m.update(&[dir]);
        m.update(&counter.to_be_bytes());
        m.update(payload);
        let full = m.finalize().into_bytes();
        let mut out = [0u8; TAG_BYTES];
        out.copy_from_slice(&full[..TAG_BYTES]);
        out
    }

    /// The trailer for the next outgoing `payload` (advances the send counter).
    pub fn seal(&mut self, payload: &[u8]) -> heapless::String<TRAILER_MAX> {
        self.tx = self.tx.saturating_add(1);
        let tag = self.tag(self.role.tx_dir(), self.tx, payload);
        let mut out: heapless::String<TRAILER_MAX> = heapless::String::new();
        let _ = out.push('\t');
        push_u64(&mut out, self.tx);
        let _ = out.push('\t');
        let hex: heapless::String<{ 2 * TAG_BYTES }> = encode_hex(&tag);
        let _ = out.push_str(&hex);
        out
    }

    /// Checks a received sealed line; returns its payload.
    pub fn open<'a>(&mut self, line: &'a str) -> Result<&'a str, IntegrityError> {
        let (rest, tag_hex) = line.rsplit_once('\t').ok_or(IntegrityError::Unsealed)?;
        let (payload, ctr) = rest.rsplit_once('\t').ok_or(IntegrityError::Unsealed)?;
        let counter = parse_u64(ctr).ok_or(IntegrityError::Unsealed)?;
        let mut tag = [0u8; TAG_BYTES];
        decode_hex(tag_hex, &mut tag).map_err(|_| IntegrityError::Unsealed)?;
        let want = self.tag(self.role.rx_dir(), counter, payload.as_bytes());
        if !ct_eq(&want, &tag) {
            return Err(IntegrityError::BadTag);
        }
        if counter <= self.rx {
            return Err(IntegrityError::Replay);
        }
        self.rx = counter;
        Ok(payload)
    }

    /// Lines sent so far.
    pub fn sent(&self) -> u64 {
        self.tx
    }

    /// Counter of the last accepted line.
    pub fn received(&self) -> u64 {
        self.rx
    }
}

fn push_u64<const N: usize>(out: &mut heapless::String<N>, mut v: u64) {
    let mut digits = [0u8; 20];
    let mut n = 0;
    loop {
        digits[n] = b'0' + (v % 10) as u8;
        n += 1;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    for d in digits[..n].iter().rev() {
        let _ = out.push(*d as char);
    }
}

fn parse_u64(s: &str) -> Option<u64> {
    if s.is_empty() || s.len() > 20 || !s.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    s.bytes().try_fold(0u64, |acc, b| {
        acc.checked_mul(10)?.checked_add(u64::from(b - b'0'))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const NS: [u8; NONCE_BYTES] = [7; NONCE_BYTES];
    const NR: [u8; NONCE_BYTES] = [9; NONCE_BYTES];

    fn pair() -> (Session, Session) {
        let s = Session::new(b"secret", &NS, &NR, 3, Role::Station).unwrap();
        let r = Session::new(b"secret", &NS, &NR, 3, Role::Robot).unwrap();
        (s, r)
    }

    fn sealed(s: &mut Session, payload: &str) -> heapless::String<256> {
        let mut line: heapless::String<256> = heapless::String::new();
        line.push_str(payload).unwrap();
        let t = s.seal(payload.as_bytes());
        line.push_str(&t).unwrap();
        line
    }

    #[test]
    fn sealed_lines_open_in_order_on_the_other_side() {
        let (mut st, mut rb) = pair();
        for i in 0..5 {
            let p = if i % 2 == 0 {
                "{\"type\":\"stop\"}"
            } else {
                "{}"
            };
            let line = sealed(&mut st, p);
            assert_eq!(rb.open(&line), Ok(p));
        }
        assert_eq!(st.sent(), 5);
        assert_eq!(rb.received(), 5);
    }

    #[test]
    fn replay_tamper_reflection_and_other_sessions_are_refused() {
        let (mut st, mut rb) = pair();
        let line = sealed(&mut st, "{\"type\":\"stop\"}");
        assert!(rb.open(&line).is_ok());
        assert_eq!(rb.open(&line), Err(IntegrityError::Replay));
        let tampered = line.replace("stop", "ping");
        assert_eq!(rb.open(&tampered), Err(IntegrityError::BadTag));
        // a forged higher counter without the key fails the tag
        let (payload, _) = line.rsplit_once('\t').unwrap();
        let (payload, _) = payload.rsplit_once('\t').unwrap();
        let forged = format!("{payload}\t4000000000\t0000000000000000");
        assert_eq!(rb.open(&forged), Err(IntegrityError::BadTag));
        // reflected to its sender: wrong direction byte
        let line2 = sealed(&mut st, "{}");
        assert_eq!(st.open(&line2), Err(IntegrityError::BadTag));
        // a session with other nonces does not accept it
        let mut other = Session::new(b"secret", &NR, &NS, 3, Role::Robot).unwrap();
        assert_eq!(other.open(&line2), Err(IntegrityError::BadTag));
        assert_eq!(
            rb.open("{\"type\":\"stop\"}"),
            Err(IntegrityError::Unsealed)
        );
        assert_eq!(rb.open("{}\tx\tzz"), Err(IntegrityError::Unsealed));
    }

    #[test]
    fn proofs_bind_role_nonces_and_id() {
        let a = station_proof(b"k", &NR, &NS, 1).unwrap();
        let b = robot_proof(b"k", &NS, &NR, 1).unwrap();
        assert_ne!(a, b);
        assert_ne!(a, station_proof(b"k", &NR, &NS, 2).unwrap());
        assert_ne!(a, station_proof(b"k2", &NR, &NS, 1).unwrap());
        assert!(ct_eq(&a, &station_proof(b"k", &NR, &NS, 1).unwrap()));
        assert!(!ct_eq(&a, &b));
        let h = hello_proof(b"k", &NR, 1).unwrap();
        assert_ne!(h, hello_proof(b"k", &NR, 2).unwrap());
        assert_ne!(h, hello_proof(b"k", &NS, 1).unwrap());
        assert_ne!(h, hello_proof(b"k2", &NR, 1).unwrap());
        assert!(ct_eq(&h, &hello_proof(b"k", &NR, 1).unwrap()));
    }

    #[test]
    fn counters_render_and_parse() {
        let mut s: heapless::String<24> = heapless::String::new();
        push_u64(&mut s, u64::MAX);
        assert_eq!(parse_u64(&s), Some(u64::MAX));
        assert_eq!(parse_u64("18446744073709551616"), None);
        assert_eq!(parse_u64(""), None);
        assert_eq!(parse_u64("-1"), None);
    }
}
