//! What the handshake (`auth`) and the sealed session (`secure`) share: key and nonce sizes,
//! the authentication error, and hex coding of nonces and tags.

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
