//! The handshake's challenge-response (mutual, protocol version 3).
//!
//! The robot puts a fresh nonce `Nr` and a proof of its key over it in `hello`; the station
//! checks that proof and answers with `challenge {nonce: Ns, proof}` where `proof` shows it
//! knows the key (see [`crate::secure`] for the formulas); the robot checks the proof and
//! answers `auth {mac}`; the station checks that and sends the (sealed) `welcome`. Binding the
//! robot id into every tag stops an answer from being replayed under another id; fresh nonces
//! on both sides stop replays across connections.

use crate::common::{MacHex, NonceHex};
pub use crate::crypto::{decode_hex, encode_hex, AuthError, MAC_BYTES, NONCE_BYTES};
use crate::robot_to_station::{Auth, Hello};
use crate::secure::{
    ct_eq, hello_proof as proof_over_hello, robot_proof, station_proof, Role, Session,
};
use crate::station_to_robot::Challenge;

/// Robot side: the `hello.proof` for `robot_nonce` (hex).
pub fn hello_proof(
    secret: &[u8],
    robot_nonce: &[u8; NONCE_BYTES],
    robot_id: u16,
) -> Result<MacHex, AuthError> {
    Ok(encode_hex(&proof_over_hello(
        secret,
        robot_nonce,
        robot_id,
    )?))
}

/// Station side: whether `hello` proves `secret` for the id it claims; the robot's nonce if so.
pub fn verify_hello(secret: &[u8], hello: &Hello) -> Option<[u8; NONCE_BYTES]> {
    let nonce = decode_nonce(&hello.nonce).ok()?;
    let mut tag = [0u8; MAC_BYTES];
    decode_hex(&hello.proof, &mut tag).ok()?;
    let want = proof_over_hello(secret, &nonce, hello.robot_id).ok()?;
    ct_eq(&want, &tag).then_some(nonce)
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
