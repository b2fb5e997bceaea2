//! `[log]`: the tracing level filter and output format (text or JSON lines on stderr).

use serde::{Deserialize, Serialize};

use super::ConfigError;

/// How log events are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line (timestamp, level, target, fields).
    Json,
}

/// `[log]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    /// A level or `RUST_LOG`-style filter, e.g. `info` or `swarmlab=debug,warn`.
    /// `RUST_LOG` overrides it, `--log-level` overrides both.
    pub level: String,
    /// `text` or `json`; `--log-format` overrides it.
    pub format: LogFormat,
}

/// Checks that `filter` is a valid level filter, naming `key` otherwise.
pub(crate) fn validate_filter(key: &str, filter: &str) -> Result<(), ConfigError> {
    if filter.trim().is_empty() {
        return Err(ConfigError::invalid(key, "must not be empty"));
    }
    tracing_subscriber::EnvFilter::builder()
        .parse(filter)
        .map(|_| ())
        .map_err(|e| {
            ConfigError::invalid(
                key,
                format!("not a level filter (e.g. info, swarmlab=debug,warn): {e}"),
            )
        })
}

/// Checks `[log]`.
pub fn validate(c: &super::Config) -> Result<(), ConfigError> {
    validate_filter("log.level", &c.log.level)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;

    #[test]
    fn defaults_and_overrides() {
        let c = Config::defaults().unwrap();
        assert_eq!(c.log, LogConfig::default());
        let c = Config::from_layers(
            None,
            &[
                "log.format=json".into(),
                "log.level=\"swarmlab=debug,warn\"".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.log.format, LogFormat::Json);
        assert_eq!(c.log.level, "swarmlab=debug,warn");
    }

    #[test]
    fn bad_values_name_the_key() {
        for (set, key) in [
            ("log.format=xml", "log.format"),
            ("log.level=\"\"", "log.level"),
            ("log.level=\"swarmlab=loud\"", "log.level"),
            ("log.colour=1", "log.colour"),
        ] {
            let e = Config::from_layers(None, &[set.into()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{set}: {e}");
        }
    }
}
