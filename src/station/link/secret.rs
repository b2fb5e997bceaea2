//! The station's master secret when none is configured: generated on first start (32 random
//! bytes, hex) into `link.secret_file` (default `<station.data_root>/master_secret`, mode 0600),
//! reused afterwards, never given to a robot. Each robot gets only its own key derived from it
//! (`swarmlab link key --id N`, [`swarmlab_protocol::keys`]); fingerprints are logged so
//! operators can check which secret a station uses.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::config::Config;

/// Failures reading or creating the secret file.
#[derive(Debug, Clone, thiserror::Error)]
pub enum SecretError {
    #[error("master secret {path}: {reason}")]
    File { path: PathBuf, reason: String },
}

/// Where the generated secret of `cfg` lives.
pub fn secret_path(cfg: &Config) -> PathBuf {
    match &cfg.link.secret_file {
        Some(p) => PathBuf::from(p),
        None => Path::new(&cfg.station.data_root).join("master_secret"),
    }
}

fn err(path: &Path, reason: impl std::fmt::Display) -> SecretError {
    SecretError::File {
        path: path.to_owned(),
        reason: reason.to_string(),
    }
}

/// Reads an existing secret file (None if there is none).
pub fn read_existing(path: &Path) -> Result<Option<String>, SecretError> {
    match std::fs::read_to_string(path) {
        Ok(text) => {
            let s = text.trim();
            if s.is_empty() || s.len() > 64 {
                return Err(err(
                    path,
                    format!("must hold 1..=64 bytes, has {}", s.len()),
                ));
            }
            Ok(Some(s.to_owned()))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(err(path, e)),
    }
}

fn write_new(path: &Path, secret: &str) -> std::io::Result<()> {
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(0o600);
    }
    let mut f = o.open(path)?;
    f.write_all(secret.as_bytes())?;
    f.write_all(b"\n")?;
    f.sync_all()
}

/// The secret in `path`, created if missing. Concurrent first starts agree on one secret: it
/// is written to a private temporary file and linked into place only if none exists yet.
pub fn load_or_create(path: &Path) -> Result<String, SecretError> {
    if let Some(s) = read_existing(path)? {
        return Ok(s);
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| err(dir, e))?;
    }
    let mut bytes = [0u8; 32];
    rand::Rng::fill(&mut rand::thread_rng(), &mut bytes[..]);
    let secret: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    write_new(&tmp, &secret).map_err(|e| err(&tmp, e))?;
    let linked = std::fs::hard_link(&tmp, path);
    let _ = std::fs::remove_file(&tmp);
    match linked {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        // no hard links here: create it directly (a concurrent writer then loses the race)
        Err(_) => match write_new(path, &secret) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(err(path, e)),
        },
    }
    read_existing(path)?.ok_or_else(|| err(path, "vanished after creation"))
}

/// Makes sure the station has a key for every robot: when some robot has no configured
/// secret and no master secret is configured, it takes (or generates) the master secret file.
/// Logs what is in use (fingerprints only).
pub fn ensure(cfg: &mut Config) -> Result<(), SecretError> {
    if cfg.link.master_secret.is_none() && cfg.link.needs_master(&cfg.robots.ids) {
        let path = secret_path(cfg);
        let s = load_or_create(&path)?;
        tracing::info!(
            file = %path.display(),
            fingerprint = %swarmlab_protocol::auth::fingerprint(s.as_bytes()),
            "robot link: master secret (per-robot keys: `swarmlab link key --id N`)"
        );
        cfg.link.master_secret = Some(s);
    } else if let Some(s) = &cfg.link.master_secret {
        tracing::info!(
            fingerprint = %swarmlab_protocol::auth::fingerprint(s.as_bytes()),
            "robot link: configured master secret (per-robot keys)"
        );
    }
    if let Some(s) = &cfg.link.fleet_secret {
        tracing::warn!(
            fingerprint = %swarmlab_protocol::auth::fingerprint(s.as_bytes()),
            "robot link: shared fleet secret configured: whoever holds it can authenticate as any robot without its own secret"
        );
    }
    Ok(())
}

/// The key robot `id` of `cfg` answers with, for a simulated robot inside the station's
/// process: configured, else derived from the configured master secret or from the station's
/// master secret file if it exists. Only the derived key reaches the robot.
pub fn for_robot(cfg: &Config, id: u16) -> Option<String> {
    cfg.link.key_for(id).or_else(|| {
        let master = read_existing(&secret_path(cfg)).ok().flatten()?;
        swarmlab_protocol::keys::robot_key(master.as_bytes(), id)
            .ok()
            .map(|k| k.as_str().to_owned())
    })
}

/// The key of robot `id` for `swarmlab link key`: configured, else derived from the master
/// secret (configured, or the station's file, created as the station would create it).
pub fn key_of(cfg: &Config, id: u16) -> Result<String, SecretError> {
    if let Some(k) = cfg.link.key_for(id) {
        return Ok(k);
    }
    let path = secret_path(cfg);
    let master = load_or_create(&path)?;
    swarmlab_protocol::keys::robot_key(master.as_bytes(), id)
        .map(|k| k.as_str().to_owned())
        .map_err(|e| err(&path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_once_private_and_reused() {
        let dir = std::env::temp_dir().join(format!("swarmlab-secret-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = dir.join("sub/master_secret");
        let a = load_or_create(&path).unwrap();
        assert_eq!(a.len(), 64);
        assert_eq!(load_or_create(&path).unwrap(), a, "reused");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        std::fs::write(&path, "").unwrap();
        assert!(load_or_create(&path)
            .unwrap_err()
            .to_string()
            .contains("master_secret"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
