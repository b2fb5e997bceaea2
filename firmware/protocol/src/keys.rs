//! Per-robot keys: each robot's key is derived from the station's master secret and the robot's
//! id, so a key authenticates only its own id and the master never has to leave the station.
//!
//! ```text
//! key(id) = hex( HMAC-SHA256(master, "swarmlab-v3 robot key" || id_be16) )
//! ```
//!
//! The key is the 64-character lower-case hex text; its ASCII bytes are the HMAC key of every
//! proof and of the session (see [`crate::secure`]) on both sides, exactly as a configured
//! secret's text is. The station derives the key of the id a `hello` claims; the robot holds
//! only its own key (a robot's flash, `swarmlab robot-sim --key-file`), printed on the station
//! by `swarmlab link key --id N`. A key of robot 3 therefore proves nothing for robot 4: the
//! station checks robot 4's proofs with robot 4's key.
//!
//! With a shared fleet secret (`link.fleet_secret`, an explicit option) every robot holds the
//! same secret instead, and whoever holds it can authenticate as any id.
//!
//! The same derivation in Python, for provisioning tools:
//! `hmac.new(master, b"swarmlab-v3 robot key" + struct.pack(">H", id), hashlib.sha256).hexdigest()`.

use crate::crypto::{encode_hex, AuthError, MAC_BYTES};
use crate::secure::mac_over;

/// Length of a derived robot key's text (hex of 32 bytes).
pub const ROBOT_KEY_LEN: usize = 2 * MAC_BYTES;
/// A derived robot key, as text.
pub type RobotKey = heapless::String<ROBOT_KEY_LEN>;

const ROBOT_KEY_LABEL: &[u8] = b"swarmlab-v3 robot key";

/// The key of robot `robot_id` under `master`.
pub fn robot_key(master: &[u8], robot_id: u16) -> Result<RobotKey, AuthError> {
    let key = mac_over(master, &[ROBOT_KEY_LABEL, &robot_id.to_be_bytes()])?;
    Ok(encode_hex(&key))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_match_the_documented_derivation_and_differ_per_id() {
        // computed with Python's hmac module from the formula above
        let k3 = robot_key(b"station master secret", 3).unwrap();
        assert_eq!(
            k3.as_str(),
            "2084d2152ce90da0ad3254b232deaba17a17797346651bf645f27d6b2533051f"
        );
        let k4 = robot_key(b"station master secret", 4).unwrap();
        assert_eq!(
            k4.as_str(),
            "f15aa8a3289a2385f7f93e52c47f8bad8aa8f3fc35d22aa6a9957eae105b9899"
        );
        assert_ne!(k3, robot_key(b"another master", 3).unwrap());
        assert_eq!(k3.len(), ROBOT_KEY_LEN);
    }
}
