//! Tracing setup: one subscriber writing text or JSON lines to stderr, its level filter taken
//! from `--log-level`, else `RUST_LOG`, else the configuration's `log.level`.

use tracing_subscriber::EnvFilter;

use crate::config::log::{validate_filter, LogConfig, LogFormat};

/// Logging failures.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("{source_name}: {reason}")]
    Filter { source_name: String, reason: String },
}

/// What the command line says about logging (both optional).
#[derive(Debug, Clone, Default)]
pub struct LogOptions {
    pub level: Option<String>,
    pub format: Option<LogFormat>,
}

/// The filter and format in force, and where the filter came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved {
    pub filter: String,
    pub from: &'static str,
    pub format: LogFormat,
}

/// `--log-level` > `RUST_LOG` > `log.level`; `--log-format` > `log.format`.
pub fn resolve(cli: &LogOptions, rust_log: Option<&str>, cfg: &LogConfig) -> Resolved {
    let (filter, from) = match (&cli.level, rust_log.filter(|s| !s.trim().is_empty())) {
        (Some(l), _) => (l.clone(), "--log-level"),
        (None, Some(env)) => (env.to_string(), "RUST_LOG"),
        (None, None) => (cfg.level.clone(), "log.level"),
    };
    Resolved {
        filter,
        from,
        format: cli.format.unwrap_or(cfg.format),
    }
}

/// Installs the global subscriber; a second call (or one after another subscriber was
/// installed, as in tests) leaves the first in place and returns `Ok`.
pub fn init(r: &Resolved) -> Result<(), LogError> {
    validate_filter(r.from, &r.filter).map_err(|e| LogError::Filter {
        source_name: r.from.to_string(),
        reason: match e {
            crate::config::ConfigError::Invalid { reason, .. } => reason,
            other => other.to_string(),
        },
    })?;
    let filter = EnvFilter::builder()
        .parse(&r.filter)
        .map_err(|e| LogError::Filter {
            source_name: r.from.to_string(),
            reason: e.to_string(),
        })?;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let _ = match r.format {
        LogFormat::Json => builder
            .json()
            .flatten_event(true)
            .with_current_span(false)
            .try_init(),
        LogFormat::Text => builder
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .try_init(),
    };
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn precedence_cli_then_rust_log_then_config() {
        let cfg = LogConfig {
            level: "warn".into(),
            format: LogFormat::Json,
        };
        let none = LogOptions::default();
        let r = resolve(&none, None, &cfg);
        assert_eq!(
            (r.filter.as_str(), r.from, r.format),
            ("warn", "log.level", LogFormat::Json)
        );
        let r = resolve(&none, Some("debug"), &cfg);
        assert_eq!((r.filter.as_str(), r.from), ("debug", "RUST_LOG"));
        let r = resolve(&none, Some("  "), &cfg);
        assert_eq!(r.from, "log.level");
        let cli = LogOptions {
            level: Some("trace".into()),
            format: Some(LogFormat::Text),
        };
        let r = resolve(&cli, Some("debug"), &cfg);
        assert_eq!(
            (r.filter.as_str(), r.from, r.format),
            ("trace", "--log-level", LogFormat::Text)
        );
    }

    #[test]
    fn a_bad_filter_names_its_source() {
        let r = Resolved {
            filter: "swarmlab=loud".into(),
            from: "RUST_LOG",
            format: LogFormat::Text,
        };
        let e = init(&r).unwrap_err().to_string();
        assert!(e.starts_with("RUST_LOG:"), "{e}");
    }
}
