//! The handshake's challenge-response (mutual, protocol version 2) and the hex helpers it needs.
//!
//! The robot puts a fresh nonce `Nr` in `hello`; the station answers with `challenge {nonce: Ns,
//! proof}` where `proof` shows it knows the secret (see [`crate::secure`] for the formulas); the
//! robot checks the proof and answers `auth {mac}`; the station checks that and sends the
//! (sealed) `welcome`. Binding the robot id into every tag stops an answer from being replayed
//! under another id; fresh nonces on both sides stop replays across connections.

use crate::common::NonceHex;
use crate::robot_to_station::Auth;
use crate::secure::{ct_eq, robot_proof, station_proof, Role, Session};
use crate::station_to_robot::Challenge;

/// Number of random bytes in a nonce (each side draws its own per connection).
pub const NONCE_BYTES: usize = 16;
/// Number of bytes in an HMAC-SHA256 tag.
pub const MAC_BYTES: usize = 32;

/// Errors of the authentication helpers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuthError {
    /// A hex string had the wrong length or a non-hex character.
    BadHex,
    /// The secret was rejected by the HMAC implementation (does not happen for HMAC; kept typed).
    BadKey,
    /// The station's proof in the challenge is wrong: it does not know the secret.
    StationProof,
}

impl core::fmt::Display for AuthError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            AuthError::BadHex => f.write_str("invalid hex string"),
            AuthError::BadKey => f.write_str("invalid HMAC key"),
            AuthError::StationProof => f.write_str("the station's proof is wrong"),
        }
    }
}

/// Station side: the `challenge` answering a hello with `robot_nonce`.
pub fn challenge(
    secret: &[u8],
    station_nonce: &[u8; NONCE_BYTES],
    robot_nonce: &[u8; NONCE_BYTES],
    robot_id: u16,
) -> Result<Challenge, AuthError> {
    let proof = station_proof(secret, robot_nonce, station_nonce, robot_id)?;
    Ok(Challenge {
        nonce: encode_hex(station_nonce),
        proof: encode_hex(&proof),
    })
}

/// Robot side: checks the station's proof and answers; returns the answer and the robot's
/// integrity session.
pub fn answer_challenge(
    secret: &[u8],
    challenge: &Challenge,
    robot_nonce: &[u8; NONCE_BYTES],
    robot_id: u16,
) -> Result<(Auth, Session), AuthError> {
    let station_nonce = decode_nonce(&challenge.nonce)?;
    let mut proof = [0u8; MAC_BYTES];
    decode_hex(&challenge.proof, &mut proof)?;
    let want = station_proof(secret, robot_nonce, &station_nonce, robot_id)?;
    if !ct_eq(&want, &proof) {
        return Err(AuthError::StationProof);
    }
    let mac = robot_proof(secret, &station_nonce, robot_nonce, robot_id)?;
    let session = Session::new(secret, &station_nonce, robot_nonce, robot_id, Role::Robot)?;
    Ok((
        Auth {
            mac: encode_hex(&mac),
        },
        session,
    ))
}

/// Station side: checks an `auth`; on success the station's integrity session.
pub fn verify_auth(
    secret: &[u8],
    station_nonce: &[u8; NONCE_BYTES],
    robot_nonce: &[u8; NONCE_BYTES],
    robot_id: u16,
    auth: &Auth,
) -> Option<Session> {
    let mut tag = [0u8; MAC_BYTES];
    decode_hex(&auth.mac, &mut tag).ok()?;
    let want = robot_proof(secret, station_nonce, robot_nonce, robot_id).ok()?;
    if !ct_eq(&want, &tag) {
        return None;
    }
    Session::new(secret, station_nonce, robot_nonce, robot_id, Role::Station).ok()
}

/// A short fingerprint of a secret for logs: the first 8 bytes of its SHA-256, hex.
pub fn fingerprint(secret: &[u8]) -> heapless::String<16> {
    use sha2::Digest;
    let d = sha2::Sha256::digest(secret);
    encode_hex(&d[..8])
}

/// Parses a hex nonce.
pub fn decode_nonce(hex: &NonceHex) -> Result<[u8; NONCE_BYTES], AuthError> {
    let mut out = [0u8; NONCE_BYTES];
    decode_hex(hex, &mut out)?;
    Ok(out)
}

const HEX: &[u8; 16] = b"0123456789abcdef";

/// Lower-case hex encoding; truncates if `N < 2 * bytes.len()`.
pub fn encode_hex<const N: usize>(bytes: &[u8]) -> heapless::String<N> {
    let mut s = heapless::String::new();
    for b in bytes {
        let hi = HEX[usize::from(b >> 4)] as char;
        let lo = HEX[usize::from(b & 0x0f)] as char;
        if s.push(hi).is_err() || s.push(lo).is_err() {
            break;
        }
    }
    s
}

fn nibble(c: u8) -> Result<u8, AuthError> {
    match c {
        b'0'..=b'9' => Ok(c - b'0'),
        b'a'..=b'f' => Ok(c - b'a' + 10),
        b'A'..=b'F' => Ok(c - b'A' + 10),
        _ => Err(AuthError::BadHex),
    }
}

/// Decodes hex into `out`, which must be exactly half the string's length.
pub fn decode_hex(hex: &str, out: &mut [u8]) -> Result<(), AuthError> {
    let bytes = hex.as_bytes();
    if bytes.len() != 2 * out.len() {
        return Err(AuthError::BadHex);
    }
    for (o, pair) in out.iter_mut().zip(bytes.chunks_exact(2)) {
        *o = (nibble(pair[0])? << 4) | nibble(pair[1])?;
    }
    Ok(())
}
