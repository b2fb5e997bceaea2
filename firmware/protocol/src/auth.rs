//! HMAC-SHA256 challenge-response used in the handshake, and the hex helpers it needs.
//!
//! `mac = HMAC-SHA256(secret, nonce || robot_id.to_be_bytes())`, where `nonce` is the
//! [`NONCE_BYTES`] random bytes of the station's `challenge` and `secret` the fleet or
//! per-robot secret. Both sides hex-encode in lower case. Binding the robot id into the tag
//! stops a robot's answer from being replayed under another id; a fresh nonce per connection
//! stops replays across connections.

use hmac::{Hmac, Mac};
use sha2::Sha256;

use crate::common::NonceHex;
use crate::robot_to_station::Auth;
use crate::station_to_robot::Challenge;

/// Number of random bytes in a challenge nonce.
pub const NONCE_BYTES: usize = 16;
/// Number of bytes in an HMAC-SHA256 tag.
pub const MAC_BYTES: usize = 32;

type HmacSha256 = Hmac<Sha256>;

/// Errors of the authentication helpers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AuthError {
    /// A hex string had the wrong length or a non-hex character.
    BadHex,
    /// The secret was rejected by the HMAC implementation (does not happen for HMAC; kept typed).
    BadKey,
}

impl core::fmt::Display for AuthError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            AuthError::BadHex => f.write_str("invalid hex string"),
            AuthError::BadKey => f.write_str("invalid HMAC key"),
        }
    }
}

fn mac_state(
    secret: &[u8],
    nonce: &[u8; NONCE_BYTES],
    robot_id: u16,
) -> Result<HmacSha256, AuthError> {
    let mut mac = <HmacSha256 as Mac>::new_from_slice(secret).map_err(|_| AuthError::BadKey)?;
    mac.update(nonce);
    mac.update(&robot_id.to_be_bytes());
    Ok(mac)
}

/// Computes the raw tag for a nonce and robot id.
pub fn compute_mac(
    secret: &[u8],
    nonce: &[u8; NONCE_BYTES],
    robot_id: u16,
) -> Result<[u8; MAC_BYTES], AuthError> {
    let tag = mac_state(secret, nonce, robot_id)?.finalize().into_bytes();
    let mut out = [0u8; MAC_BYTES];
    out.copy_from_slice(&tag);
    Ok(out)
}

/// Verifies a raw tag in constant time.
pub fn verify_mac(secret: &[u8], nonce: &[u8; NONCE_BYTES], robot_id: u16, tag: &[u8]) -> bool {
    match mac_state(secret, nonce, robot_id) {
        Ok(mac) => mac.verify_slice(tag).is_ok(),
        Err(_) => false,
    }
}

/// Robot side: answers a `challenge`.
pub fn answer_challenge(
    secret: &[u8],
    challenge: &Challenge,
    robot_id: u16,
) -> Result<Auth, AuthError> {
    let nonce = decode_nonce(&challenge.nonce)?;
    let tag = compute_mac(secret, &nonce, robot_id)?;
    Ok(Auth {
        mac: encode_hex(&tag),
    })
}

/// Station side: checks an `auth` against the nonce it sent.
pub fn verify_auth(secret: &[u8], nonce: &[u8; NONCE_BYTES], robot_id: u16, auth: &Auth) -> bool {
    let mut tag = [0u8; MAC_BYTES];
    if decode_hex(&auth.mac, &mut tag).is_err() {
        return false;
    }
    verify_mac(secret, nonce, robot_id, &tag)
}

/// Station side: builds the `challenge` for a nonce (the station draws the nonce from a CSPRNG).
pub fn challenge(nonce: &[u8; NONCE_BYTES]) -> Challenge {
    Challenge {
        nonce: encode_hex(nonce),
    }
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
