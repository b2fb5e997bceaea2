//! `swarmlab robot-sim`: one simulated robot process running the firmware core over TCP, with
//! its own key only (`--key-file`, `$SWARMLAB_ROBOT_KEY`, or a configured secret of its id);
//! it never reads the station's master secret.

use swarmlab::config::{Config, ConfigError};
use swarmlab::obs::logging::LogOptions;

use super::cli::RobotSimArgs;

/// Connects to `--station` and runs until the process is stopped.
pub fn run(a: &RobotSimArgs, log: &LogOptions) -> anyhow::Result<()> {
    let truth = swarmlab::station::sim_robot::servo_truth_from_args(
        [a.left_trim_us, a.right_trim_us],
        [a.left_gain, a.right_gain],
    )?;
    let addr = std::net::ToSocketAddrs::to_socket_addrs(&a.station)?
        .next()
        .ok_or_else(|| anyhow::anyhow!("--station {}: no address", a.station))?;
    // the defaults with SWARMLAB__* applied (a configured per-robot or fleet secret)
    let cfg = Config::load(None, &[])?;
    super::logging::init(log, &cfg.log)?;
    let key = own_key(a, &cfg)?;
    let mut opts = swarmlab::station::sim_robot::SimOptions::with_key(
        &cfg,
        a.id,
        Some(key),
        addr,
        swarmlab::robotics::Pose {
            x: a.x,
            y: a.y,
            theta: a.theta,
        },
        None,
    );
    opts.per_command = a.lockstep;
    opts.wheel_noise = a.wheel_noise;
    opts.latency_ms = a.latency_ms;
    opts.servo_truth = truth;
    let stop = std::sync::atomic::AtomicBool::new(false);
    swarmlab::station::sim_robot::run_sim_robot(opts, &stop);
    Ok(())
}

/// Environment variable holding the robot's key (when no `--key-file` is given).
pub const KEY_ENV: &str = "SWARMLAB_ROBOT_KEY";

/// Longest key the firmware core accepts, bytes.
const MAX_KEY: usize = swarmlab_robot_core::robot::MAX_SECRET;

/// The robot's key: `--key-file`, else `$SWARMLAB_ROBOT_KEY`, else `link.secrets.<id>` or
/// `link.fleet_secret` of the configuration; an error naming where to get it otherwise.
fn own_key(a: &RobotSimArgs, cfg: &Config) -> Result<String, ConfigError> {
    let bad = |key: &str, reason: String| ConfigError::Invalid {
        key: key.into(),
        reason,
    };
    let (source, key) = if let Some(path) = &a.key_file {
        let text = std::fs::read_to_string(path)
            .map_err(|e| bad("--key-file", format!("{}: {e}", path.display())))?;
        ("--key-file", text.trim().to_owned())
    } else if let Ok(k) = std::env::var(KEY_ENV) {
        (KEY_ENV, k.trim().to_owned())
    } else if let Some(k) = cfg.link.explicit_key(a.id) {
        ("link.secrets / link.fleet_secret", k.to_owned())
    } else {
        return Err(bad(
            "--key-file",
            format!(
                "robot {} needs its key: --key-file FILE or ${KEY_ENV} (print it on the station with `swarmlab link key --id {}`)",
                a.id, a.id
            ),
        ));
    };
    if key.is_empty() || key.len() > MAX_KEY {
        return Err(bad(
            source,
            format!("a robot key must be 1..={MAX_KEY} bytes, got {}", key.len()),
        ));
    }
    Ok(key)
}
