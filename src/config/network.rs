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
    /// HMAC secret every robot answers the challenge with (unless it has its own in `secrets`).
    /// Never serialised, like every secret.
    #[serde(skip_serializing)]
    pub fleet_secret: Option<String>,
    /// Per-robot secrets, keyed by robot id (`[link.secrets]` `"3" = "..."`); none unless
    /// configured (never serialised, so not in `config/default.toml` either).
    #[serde(skip_serializing, default)]
    pub secrets: BTreeMap<String, String>,
    /// Connections that have not authenticated yet, at once. When full, the oldest such
    /// connection is evicted (`busy`) for a new one, so robots that authenticate always get in.
    pub max_connections: usize,
    /// Unauthenticated connections one IP address may hold at once (its oldest is evicted).
    pub(crate) preauth_per_ip: usize,
    /// Failed handshakes from one IP address per `rate_window_s` before it is on probation
    /// (one unauthenticated connection at a time).
    pub connects_per_ip: u32,
    pub rate_window_s: f64,
    /// How long a robot has to answer the challenge, ms.
    pub(crate) auth_timeout_ms: u64,
    /// Time from TCP accept to an authenticated handshake, ms.
    pub(crate) handshake_timeout_ms: u64,
    /// Lines an authenticated robot may send per second (sustained; bursts up to 4 s worth);
    /// a peer sending faster is closed (`flood`).
    pub(crate) max_lines_per_s: u32,
    /// Where the generated fleet secret lives when no secret is configured (default
    /// `<station.data_root>/fleet_secret`).
    pub secret_file: Option<String>,
}

impl LinkConfig {
    /// The secret robot `id` must prove, if the station authenticates it.
    pub(crate) fn secret_for(&self, id: u16) -> Option<&str> {
        self.secrets
            .get(&id.to_string())
            .or(self.fleet_secret.as_ref())
            .map(String::as_str)
    }

    /// Whether any robot is authenticated.
    pub fn authenticates(&self) -> bool {
        self.fleet_secret.is_some() || !self.secrets.is_empty()
    }
}

fn is_loopback(addr: &str) -> Option<bool> {
    addr.parse::<SocketAddr>()
        .ok()
        .map(|a| a.ip().is_loopback())
}

/// Longest secret the firmware core accepts, bytes.
const MAX_SECRET: usize = 64; // swarmlab_robot_core::robot::MAX_SECRET

/// Checks `[http]` and `[link]`, collecting every problem.
pub fn validate(c: &Config) -> Vec<ConfigError> {
    let mut out = Vec::new();
    match is_loopback(&c.http.listen) {
        None => out.push(ConfigError::invalid(
            "http.listen",
            format!("not a socket address: {:?}", c.http.listen),
        )),
        Some(false) if c.http.token.as_deref().map_or(true, str::is_empty) => {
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
    for (id, s) in &c.link.secrets {
        let key = format!("link.secrets.{id}");
        match id.parse::<u16>() {
            Ok(n) if c.robots.ids.contains(&n) => secret_ok(key, s, &mut out),
            _ => out.push(ConfigError::invalid(key, "not a robot id in robots.ids")),
        }
    }
    if is_loopback(&c.station.listen) == Some(false) {
        let unprotected: Vec<String> = c
            .robots
            .ids
            .iter()
            .filter(|&&id| c.link.secret_for(id).is_none())
            .map(u16::to_string)
            .collect();
        if !unprotected.is_empty() {
            out.push(ConfigError::invalid(
                "link.fleet_secret",
                format!(
                    "required when station.listen ({}) is not loopback (robots without a secret: {}; set SWARMLAB__LINK__FLEET_SECRET)",
                    c.station.listen,
                    unprotected.join(", ")
                ),
            ));
        }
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
                .any(|l| l.starts_with("link.fleet_secret: required")),
            "{p:#?}"
        );
        let ok = problems(
            "[http]\nlisten = \"0.0.0.0:8080\"\ntoken = \"0123456789abcdef\"\n[station]\nlisten = \"0.0.0.0:7400\"\n[link]\nfleet_secret = \"fleet\"\n",
        );
        assert!(ok.is_empty(), "{ok:#?}");
        let p = problems("[link.secrets]\n9 = \"x\"\n");
        assert!(p[0].starts_with("link.secrets.9:"), "{p:#?}");
    }

    #[test]
    fn secrets_are_not_serialised() {
        let t = tree(
            "[http]\ntoken = \"token-0123456789abcdef\"\n[link]\nfleet_secret = \"fleet-s3cret\"\n[link.secrets]\n1 = \"robot-s3cret\"\n",
        );
        let c = Config::from_tree(t).unwrap();
        assert_eq!(c.link.secret_for(1), Some("robot-s3cret"));
        let text = c.to_toml();
        for s in ["token-0123456789abcdef", "fleet-s3cret", "robot-s3cret"] {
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
            e.contains("http.token") && e.contains("link.fleet_secret"),
            "{e}"
        );
        let env = super::super::env_overrides(
            [
                ("SWARMLAB__HTTP__TOKEN", "0123456789abcdef0123"),
                ("SWARMLAB__LINK__FLEET_SECRET", "lab fleet secret"),
            ]
            .map(|(k, v)| (k.to_string(), v.to_string())),
        );
        let t = Config::load_tree(Some(&path), &env).unwrap();
        let c = Config::check_tree("lab.toml", t).unwrap();
        assert!(!c.station.spawn_sim_robots);
        assert_eq!(c.link.secret_for(3), Some("lab fleet secret"));
    }
}
