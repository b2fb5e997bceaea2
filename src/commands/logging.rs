//! Logging set-up shared by the subcommands: `--log-level` > `RUST_LOG` > `log.level`,
//! `--log-format` > `log.format`.

use swarmlab::config::log::LogConfig;
use swarmlab::config::{Config, ConfigError};
use swarmlab::obs::logging::{self, LogOptions};

/// Starts tracing on stderr; a bad filter is a configuration error (exit 2).
pub fn init(cli: &LogOptions, cfg: &LogConfig) -> anyhow::Result<()> {
    let rust_log = std::env::var("RUST_LOG").ok();
    let r = logging::resolve(cli, rust_log.as_deref(), cfg);
    logging::init(&r).map_err(|e| match e {
        logging::LogError::Filter {
            source_name,
            reason,
        } => ConfigError::Invalid {
            key: source_name,
            reason,
        }
        .into(),
    })
}

/// Starts tracing for a command without a configuration file: `[log]` of the defaults with
/// `SWARMLAB__LOG__*` applied.
pub fn init_from_env(cli: &LogOptions) -> anyhow::Result<()> {
    let cfg = Config::load(None, &[]).map(|c| c.log).unwrap_or_default();
    init(cli, &cfg)
}
