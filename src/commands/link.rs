//! `swarmlab link key --id N`: prints robot N's key, for that robot's flash or
//! `robot-sim --key-file`. The key is derived from the station's master secret for that id
//! alone (configured, or the station's generated file, created here as the station would), or
//! is the robot's configured secret; the master itself is never printed.

use swarmlab::config::{Config, ConfigError};
use swarmlab::obs::logging::LogOptions;

use super::cli::LinkKeyArgs;

/// Prints the key of `--id` on stdout (nothing else goes there).
pub fn key(a: &LinkKeyArgs, log: &LogOptions) -> anyhow::Result<()> {
    let cfg = Config::load(a.config.as_deref(), &a.set)?;
    super::logging::init(log, &cfg.log)?;
    cfg.validate()?;
    if !cfg.robots.ids.contains(&a.id) {
        let ids: Vec<String> = cfg.robots.ids.iter().map(u16::to_string).collect();
        return Err(ConfigError::Invalid {
            key: "--id".into(),
            reason: format!(
                "robot {} is not in robots.ids ({}): the station would refuse it",
                a.id,
                ids.join(", ")
            ),
        }
        .into());
    }
    if !cfg.link.secrets.contains_key(&a.id.to_string()) && cfg.link.fleet_secret.is_some() {
        tracing::warn!(
            robot = a.id,
            "link.fleet_secret is configured: this is the secret shared by every robot, not a key of robot {} alone",
            a.id
        );
    }
    let key = swarmlab::station::link::secret::key_of(&cfg, a.id)?;
    println!("{key}");
    Ok(())
}
