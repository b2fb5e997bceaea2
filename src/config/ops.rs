//! Operations sections (`[http]`, `[link]`), `SWARMLAB__SECTION__KEY` environment overrides, and
//! `config check`: every problem of a file, each with its key.

use std::collections::BTreeMap;
use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

use super::{Config, ConfigError};

/// Prefix of environment overrides: `SWARMLAB__CONTROL__KP=10` sets `control.kp`.
pub const ENV_PREFIX: &str = "SWARMLAB__";

/// Most problems `config check` reports for one file.
const MAX_PROBLEMS: usize = 64;

/// `[http]`: the operator API.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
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

impl Default for HttpConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8080".into(),
            token: None,
            protect_stream: true,
            allowed_hosts: Vec::new(),
        }
    }
}

/// `[link]`: robot authentication and connection limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// HMAC secret every robot answers the challenge with (unless it has its own in `secrets`).
    /// Never serialised, like every secret.
    #[serde(skip_serializing)]
    pub fleet_secret: Option<String>,
    /// Per-robot secrets, keyed by robot id (`[link.secrets]` `"3" = "..."`).
    #[serde(skip_serializing)]
    pub secrets: BTreeMap<String, String>,
    /// Open robot connections at once; more are refused.
    pub max_connections: usize,
    /// New connections one IP address may open per `rate_window_s`.
    pub connects_per_ip: u32,
    pub rate_window_s: f64,
    /// How long a robot has to answer the challenge, ms.
    pub auth_timeout_ms: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            fleet_secret: None,
            secrets: BTreeMap::new(),
            max_connections: 64,
            connects_per_ip: 20,
            rate_window_s: 10.0,
            auth_timeout_ms: 2000,
        }
    }
}

impl LinkConfig {
    /// The secret robot `id` must prove, if the station authenticates it.
    pub fn secret_for(&self, id: u16) -> Option<&str> {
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
    out
}

/// The `--set` form of every `SWARMLAB__A__B=value` variable in `vars`, as (variable, override).
pub fn env_overrides<I>(vars: I) -> Vec<(String, String)>
where
    I: IntoIterator<Item = (String, String)>,
{
    let mut out: Vec<(String, String)> = vars
        .into_iter()
        .filter_map(|(k, v)| {
            let rest = k.strip_prefix(ENV_PREFIX)?;
            let key = rest
                .split("__")
                .map(str::to_ascii_lowercase)
                .collect::<Vec<_>>()
                .join(".");
            Some((k, format!("{key}={v}")))
        })
        .collect();
    out.sort();
    out
}

/// Applies environment overrides to a tree; errors name the variable, never its value.
pub fn apply_env(tree: &mut toml::Value, vars: &[(String, String)]) -> Result<(), ConfigError> {
    for (var, set) in vars {
        super::apply_override(tree, set).map_err(|e| ConfigError::Env {
            var: var.clone(),
            reason: match e {
                ConfigError::Override { reason, .. } => reason,
                other => other.to_string(),
            },
        })?;
    }
    Ok(())
}

/// The process environment's overrides.
pub fn process_env() -> Vec<(String, String)> {
    env_overrides(
        std::env::vars_os()
            .filter_map(|(k, v)| Some((k.into_string().ok()?, v.into_string().ok()?))),
    )
}

/// One step of a dotted path with optional indices: `modes[0]`.
fn steps(path: &str) -> Vec<Result<String, usize>> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let mut it = part.split('[');
        if let Some(name) = it.next() {
            if !name.is_empty() {
                out.push(Ok(name.to_string()));
            }
        }
        for idx in it {
            match idx.trim_end_matches(']').parse::<usize>() {
                Ok(i) => out.push(Err(i)),
                Err(_) => out.push(Ok(idx.to_string())),
            }
        }
    }
    out
}

fn get<'a>(v: &'a toml::Value, path: &[Result<String, usize>]) -> Option<&'a toml::Value> {
    path.iter().try_fold(v, |v, s| match s {
        Ok(k) => v.get(k.as_str()),
        Err(i) => v.get(*i),
    })
}

/// Replaces the value at `path` by the defaults' (or removes it); false if nothing changed.
fn repair(tree: &mut toml::Value, defaults: &toml::Value, path: &str) -> bool {
    let steps = steps(path);
    let Some((last, parent)) = steps.split_last() else {
        return false;
    };
    let replacement = get(defaults, &steps).cloned();
    let mut node = tree;
    for s in parent {
        let next = match s {
            Ok(k) => node.get_mut(k.as_str()),
            Err(i) => node.get_mut(*i),
        };
        match next {
            Some(n) => node = n,
            None => return false,
        }
    }
    match (last, node) {
        (Ok(k), toml::Value::Table(t)) => match replacement {
            Some(r) if t.get(k.as_str()) != Some(&r) => {
                t.insert(k.clone(), r);
                true
            }
            Some(_) => false,
            None => t.remove(k.as_str()).is_some(),
        },
        (Err(i), toml::Value::Array(a)) if *i < a.len() => match replacement {
            Some(r) if a[*i] != r => {
                a[*i] = r;
                true
            }
            _ => false,
        },
        _ => false,
    }
}

fn key_of(e: &ConfigError) -> Option<&str> {
    match e {
        ConfigError::Invalid { key, .. } => Some(key),
        _ => None,
    }
}

/// Every problem of a merged configuration tree (empty if it is valid): each failing key is
/// reported, then reset to its default so that the rest of the file is checked too.
pub fn check_tree(mut tree: toml::Value, defaults: &toml::Value) -> Vec<ConfigError> {
    let mut problems: Vec<ConfigError> = Vec::new();
    while problems.len() < MAX_PROBLEMS {
        let cfg: Config = match serde_path_to_error::deserialize(tree.clone()) {
            Ok(c) => c,
            Err(e) => {
                let err = super::de_error(e);
                let fixed = key_of(&err).is_some_and(|k| repair(&mut tree, defaults, k));
                problems.push(err);
                if fixed {
                    continue;
                }
                break;
            }
        };
        let found = cfg.problems();
        if found.is_empty() {
            break;
        }
        let mut fixed = false;
        for err in found {
            if problems.iter().any(|p| p.to_string() == err.to_string()) {
                continue;
            }
            fixed |= key_of(&err).is_some_and(|k| repair(&mut tree, defaults, k));
            problems.push(err);
        }
        if !fixed {
            break;
        }
    }
    problems
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tree(text: &str) -> toml::Value {
        let mut t = super::super::parse("config/default.toml", super::super::DEFAULT_TOML).unwrap();
        super::super::merge(&mut t, super::super::parse("test.toml", text).unwrap());
        t
    }

    fn problems(text: &str) -> Vec<String> {
        match Config::check_tree("test.toml", tree(text)) {
            Ok(_) => Vec::new(),
            Err(ConfigError::Problems { problems, .. }) => {
                problems.iter().map(ToString::to_string).collect()
            }
            Err(e) => vec![e.to_string()],
        }
    }

    #[test]
    fn env_variables_become_dotted_overrides() {
        let vars = [
            ("SWARMLAB__CONTROL__KP", "10"),
            ("SWARMLAB__STATION__DATA_ROOT", "/data"),
            ("SWARMLAB_API_TOKEN", "ignored"),
            ("PATH", "/bin"),
        ]
        .map(|(k, v)| (k.to_string(), v.to_string()));
        let o = env_overrides(vars);
        assert_eq!(
            o.iter().map(|(_, s)| s.as_str()).collect::<Vec<_>>(),
            ["control.kp=10", "station.data_root=/data"]
        );
        let mut t = tree("");
        apply_env(&mut t, &o).unwrap();
        let c = Config::from_tree(t).unwrap();
        assert_eq!(c.control.kp, 10.0);
        assert_eq!(c.station.data_root, "/data");
    }

    #[test]
    fn env_errors_name_the_variable_not_the_value() {
        let o = env_overrides([("SWARMLAB__".to_string(), "s3cret".to_string())]);
        let e = apply_env(&mut tree(""), &o).unwrap_err().to_string();
        assert!(e.starts_with("environment SWARMLAB__:"), "{e}");
        assert!(!e.contains("s3cret"), "{e}");
    }

    #[test]
    fn check_reports_every_problem_with_its_key() {
        let p = problems(
            "[control]\nkp = -1\nkpp = 2\n[grid]\nmesh = 4\n[sim]\ndt = 0\n[station]\nlisten = \"nope\"\n[camera]\nalpha = 2\n[link]\nmax_connections = 0\n",
        );
        for key in [
            "control.kpp:",
            "control.kp:",
            "grid.mesh:",
            "sim.dt:",
            "station.listen:",
            "link.max_connections:",
        ] {
            assert!(
                p.iter().any(|l| l.starts_with(key)),
                "{key} missing in {p:#?}"
            );
        }
        assert!(problems("").is_empty());
        // type errors and unknown fields in several sections
        let p = problems("[grid]\ndim = \"two\"\n[kernel]\nkind = \"sticky\"\n[nosuch]\nx = 1\n");
        assert_eq!(p.len(), 3, "{p:#?}");
    }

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
        let env = env_overrides(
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
