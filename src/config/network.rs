//! `[http]` and `[link]`: the station's two network endpoints (the operator API and the
//! robot link), who may use them (bearer token, allowed hosts, robot secrets) and their
//! connection limits, with the checks that collect every problem of both sections.

use std::collections::BTreeMap;
use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

use super::{Config, ConfigError};

/// `[http]`: the operator API.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HttpConfig {
    /// Bind address; anything but loopback needs `token`.
    pub listen: String,
    /// Bearer token for mutating endpoints (give it as `SWARMLAB__HTTP__TOKEN`). Never
    /// serialised: recordings' resolved `config.toml` must not carry secrets.
    #[serde(skip_serializing)]
    pub token: Option<String>,
    /// With a token: the WebSocket `/api/v1/stream` needs it too (`?token=` or the header).
    pub protect_stream: bool,
    /// Host names (or IP addresses) the API answers to, besides the loopback names and the
    /// bound address; a request with any other `Host` is refused (DNS rebinding). `"*"`
    /// allows every host.
    pub allowed_hosts: Vec<String>,
}

/// `[link]`: robot authentication and connection limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// The station's master secret: each robot's key is derived from it and the robot's id
    /// (`swarmlab_protocol::keys`), so a key authenticates only its own id; the master itself
    /// never leaves the station. Unset: generated into `secret_file` on first start. Never
    /// serialised, like every secret.
    #[serde(skip_serializing)]
    pub master_secret: Option<String>,
    /// A shared fleet secret (an explicit option): every robot without its own entry in
    /// `secrets` answers with it instead of its derived key, so whoever holds it can
    /// authenticate as any id.
    #[serde(skip_serializing)]
    pub fleet_secret: Option<String>,
    /// Per-robot secrets, keyed by robot id (`[link.secrets]` `"3" = "..."`), instead of the
    /// derived keys; none unless configured (never serialised, so not in `config/default.toml`).
    #[serde(skip_serializing, default)]
    pub secrets: BTreeMap<String, String>,
    /// Connections that have not proven a robot's key yet, at once (see docs/robot-link.md).
    /// When full, a newcomer evicts (`busy`) the oldest such connection of the address holding
    /// the most of them (addresses on probation first).
    pub max_connections: usize,
    /// Unproven connections one address (an IPv6 /64) may hold at once; a newcomer beyond it
    /// evicts that address's oldest.
    pub(crate) preauth_per_ip: usize,
    /// Failed handshakes from one address per `rate_window_s` before it is on probation: its
    /// unproven connections are the first evicted when the station's budget is full. Never a
    /// limit on the connections it may open.
    pub connects_per_ip: u32,
    pub rate_window_s: f64,
    /// How long a robot has to answer the challenge, ms.
    pub(crate) auth_timeout_ms: u64,
    /// Time from TCP accept to an authenticated handshake, ms.
    pub(crate) handshake_timeout_ms: u64,
    /// Lines an authenticated robot may send per second (sustained; bursts up to 4 s worth);
    /// a peer sending faster is closed (`flood`).
    pub(crate) max_lines_per_s: u32,
    /// Where the generated master secret lives when none is configured (default
    /// `<station.data_root>/master_secret`).
    pub secret_file: Option<String>,
}

impl LinkConfig {
    /// The key robot `id` must prove: its own configured secret, else the fleet secret, else
    /// the key derived from the master secret (None when there is neither).
    pub fn key_for(&self, id: u16) -> Option<String> {
        if let Some(s) = self.explicit_key(id) {
            return Some(s.to_owned());
        }
        let master = self.master_secret.as_ref()?;
        swarmlab_protocol::keys::robot_key(master.as_bytes(), id)
            .ok()
            .map(|k| k.as_str().to_owned())
    }

    /// A configured secret of robot `id` (its own, else the fleet secret), not derived.
    pub fn explicit_key(&self, id: u16) -> Option<&str> {
        self.secrets
            .get(&id.to_string())
            .or(self.fleet_secret.as_ref())
            .map(String::as_str)
    }

    /// Whether some robot of `ids` has no configured secret and so needs the master secret.
    pub fn needs_master(&self, ids: &[u16]) -> bool {
        ids.iter().any(|&id| self.explicit_key(id).is_none())
    }
}

fn is_loopback(addr: &str) -> Option<bool> {
    addr.parse::<SocketAddr>()
        .ok()
        .map(|a| a.ip().is_loopback())
}

/// Longest secret the firmware core accepts, bytes.
const MAX_SECRET: usize = 64; // swarmlab_robot_core::robot::MAX_SECRET
/// Bounds of a configured master secret, bytes (it stays on the station: no firmware limit).
const MIN_MASTER: usize = 16;
const MAX_MASTER: usize = 1024;

/// Checks `[http]` and `[link]`, collecting every problem.
pub fn validate(c: &Config) -> Vec<ConfigError> {
    let mut out = Vec::new();
    match is_loopback(&c.http.listen) {
        None => out.push(ConfigError::invalid(
            "http.listen",
            format!("not a socket address: {:?}", c.http.listen),
        )),
        Some(false) if c.http.token.as_deref().is_none_or(str::is_empty) => {
            out.push(ConfigError::invalid(
                "http.token",
                format!(
                    "required when http.listen ({}) is not loopback (set SWARMLAB__HTTP__TOKEN)",
                    c.http.listen
                ),
            ))
        }
        _ => {}
    }
    for (i, h) in c.http.allowed_hosts.iter().enumerate() {
        if h.is_empty() || h.len() > 253 || h.contains(['/', ' ', '@']) {
            out.push(ConfigError::invalid(
                format!("http.allowed_hosts[{i}]"),
                format!("not a host name: {h:?}"),
            ));
        }
    }
    if let Some(t) = &c.http.token {
        if t.len() < 16 {
            out.push(ConfigError::invalid(
                "http.token",
                "must be at least 16 characters",
            ));
        }
    }
    let secret_ok = |key: String, s: &str, out: &mut Vec<ConfigError>| {
        if s.is_empty() || s.len() > MAX_SECRET {
            out.push(ConfigError::invalid(
                key,
                format!("must be 1..={MAX_SECRET} bytes, got {}", s.len()),
            ));
        }
    };
    if let Some(s) = &c.link.fleet_secret {
        secret_ok("link.fleet_secret".into(), s, &mut out);
    }
    if let Some(s) = &c.link.master_secret {
        if !(MIN_MASTER..=MAX_MASTER).contains(&s.len()) {
            out.push(ConfigError::invalid(
                "link.master_secret",
                format!("must be {MIN_MASTER}..={MAX_MASTER} bytes, got {}", s.len()),
            ));
        }
    }
    for (id, s) in &c.link.secrets {
        let key = format!("link.secrets.{id}");
        match id.parse::<u16>() {
            Ok(n) if c.robots.ids.contains(&n) => secret_ok(key, s, &mut out),
            _ => out.push(ConfigError::invalid(key, "not a robot id in robots.ids")),
        }
    }
    if is_loopback(&c.station.listen) == Some(false)
        && c.link.master_secret.is_none()
        && c.link.needs_master(&c.robots.ids)
    {
        let keyless: Vec<String> = c
            .robots
            .ids
            .iter()
            .filter(|&&id| c.link.explicit_key(id).is_none())
            .map(u16::to_string)
            .collect();
        out.push(ConfigError::invalid(
            "link.master_secret",
            format!(
                "required when station.listen ({}) is not loopback (robots without a configured key: {}; set SWARMLAB__LINK__MASTER_SECRET, or link.fleet_secret for one shared secret)",
                c.station.listen,
                keyless.join(", ")
            ),
        ));
    }
    if c.link.max_connections == 0 {
        out.push(ConfigError::invalid("link.max_connections", "must be >= 1"));
    }
    if c.link.connects_per_ip == 0 {
        out.push(ConfigError::invalid("link.connects_per_ip", "must be >= 1"));
    }
    if !(c.link.rate_window_s.is_finite() && c.link.rate_window_s > 0.0) {
        out.push(ConfigError::invalid(
            "link.rate_window_s",
            format!("must be a finite number > 0, got {}", c.link.rate_window_s),
        ));
    }
    if c.link.auth_timeout_ms == 0 {
        out.push(ConfigError::invalid("link.auth_timeout_ms", "must be >= 1"));
    }
    if c.link.preauth_per_ip == 0 {
        out.push(ConfigError::invalid("link.preauth_per_ip", "must be >= 1"));
    }
    if !(50..=60_000).contains(&c.link.handshake_timeout_ms) {
        out.push(ConfigError::invalid(
            "link.handshake_timeout_ms",
            format!("must be in 50..=60000, got {}", c.link.handshake_timeout_ms),
        ));
    }
    if c.link.max_lines_per_s < 10 {
        out.push(ConfigError::invalid(
            "link.max_lines_per_s",
            "must be >= 10",
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::check::tests::{problems, tree};
    use super::*;

    #[test]
    fn http_off_loopback_needs_a_token_and_robots_a_secret() {
        let p =
            problems("[http]\nlisten = \"0.0.0.0:8080\"\n[station]\nlisten = \"0.0.0.0:7400\"\n");
        assert!(
            p.iter().any(|l| l.starts_with("http.token: required")),
            "{p:#?}"
        );
        assert!(
            p.iter()
                .any(|l| l.starts_with("link.master_secret: required")),
            "{p:#?}"
        );
        let ok = problems(
            "[http]\nlisten = \"0.0.0.0:8080\"\ntoken = \"0123456789abcdef\"\n[station]\nlisten = \"0.0.0.0:7400\"\n[link]\nfleet_secret = \"fleet\"\n",
        );
        assert!(ok.is_empty(), "{ok:#?}");
        let ok = problems(
            "[http]\nlisten = \"0.0.0.0:8080\"\ntoken = \"0123456789abcdef\"\n[station]\nlisten = \"0.0.0.0:7400\"\n[link]\nmaster_secret = \"a master of 16 bytes+\"\n",
        );
        assert!(ok.is_empty(), "{ok:#?}");
        let p = problems("[link.secrets]\n9 = \"x\"\n");
        assert!(p[0].starts_with("link.secrets.9:"), "{p:#?}");
        let p = problems("[link]\nmaster_secret = \"short\"\n");
        assert!(
            p[0].starts_with("link.master_secret: must be 16..="),
            "{p:#?}"
        );
    }

    #[test]
    fn secrets_are_not_serialised() {
        let t = tree(
            "[http]\ntoken = \"token-0123456789abcdef\"\n[link]\nmaster_secret = \"master-s3cret-of-16+\"\nfleet_secret = \"fleet-s3cret\"\n[link.secrets]\n1 = \"robot-s3cret\"\n",
        );
        let c = Config::from_tree(t).unwrap();
        assert_eq!(c.link.key_for(1).as_deref(), Some("robot-s3cret"));
        assert_eq!(c.link.key_for(2).as_deref(), Some("fleet-s3cret"));
        let text = c.to_toml();
        for s in [
            "token-0123456789abcdef",
            "master-s3cret-of-16+",
            "fleet-s3cret",
            "robot-s3cret",
        ] {
            assert!(!text.contains(s), "{s} in\n{text}");
        }
        assert!(text.contains("[link]") && text.contains("max_connections"));
    }

    #[test]
    fn lab_file_needs_secrets_from_the_environment() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/lab.toml");
        let bare = Config::load_tree(Some(&path), &[]).unwrap();
        let e = Config::check_tree("lab.toml", bare)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("http.token") && e.contains("link.master_secret"),
            "{e}"
        );
        let env = super::super::env_overrides(
            [
                ("SWARMLAB__HTTP__TOKEN", "0123456789abcdef0123"),
                ("SWARMLAB__LINK__MASTER_SECRET", "lab master secret"),
            ]
            .map(|(k, v)| (k.to_string(), v.to_string())),
        );
        let t = Config::load_tree(Some(&path), &env).unwrap();
        let c = Config::check_tree("lab.toml", t).unwrap();
        assert!(!c.station.spawn_sim_robots);
        // per-robot keys by default: robot 3's key is derived for id 3 alone
        let k3 = c.link.key_for(3).unwrap();
        assert_eq!(
            k3,
            swarmlab_protocol::keys::robot_key(b"lab master secret", 3)
                .unwrap()
                .as_str()
        );
        assert_ne!(c.link.key_for(4), Some(k3));
    }
}
