//! `swarmlab robot-sim`: one simulated robot process running the firmware core over TCP, with
//! its own key only (`--key-file`, `$SWARMLAB_ROBOT_KEY`, or a configured secret of its id),
//! its true pose published on the station's pose port. It never reads the station's master
//! secret.

use std::net::{SocketAddr, ToSocketAddrs};

use swarmlab::config::{next_port, Config, ConfigError};
use swarmlab::obs::logging::LogOptions;

use super::cli::RobotSimArgs;

/// `flag ADDR` resolved to its first address.
fn resolve(flag: &str, addr: &str) -> Result<SocketAddr, ConfigError> {
    let bad = |reason: String| ConfigError::Invalid {
        key: flag.into(),
        reason,
    };
    addr.to_socket_addrs()
        .map_err(|e| bad(format!("{addr}: {e}")))?
        .next()
        .ok_or_else(|| bad(format!("{addr}: no address")))
}

/// Where the robot publishes its pose: `--poses`, else the station's port + 1; none with
/// `--no-poses`.
fn pose_port(a: &RobotSimArgs, station: SocketAddr) -> Result<Option<SocketAddr>, ConfigError> {
    if a.no_poses {
        return Ok(None);
    }
    if let Some(p) = &a.poses {
        return resolve("--poses", p).map(Some);
    }
    match next_port(station.port()).filter(|p| *p != 0) {
        Some(port) => Ok(Some(SocketAddr::new(station.ip(), port))),
        None => Err(ConfigError::Invalid {
            key: "--poses".into(),
            reason: format!("--station {station} has no next port; give --poses or --no-poses"),
        }),
    }
}

/// Connects to `--station` and runs until the process is stopped.
pub fn run(a: &RobotSimArgs, log: &LogOptions) -> anyhow::Result<()> {
    let truth = swarmlab::station::sim_robot::servo_truth_from_args(
        [a.left_trim_us, a.right_trim_us],
        [a.left_gain, a.right_gain],
    )?;
    let addr = resolve("--station", &a.station)?;
    let poses = pose_port(a, addr)?;
    // the defaults with SWARMLAB__* applied (a configured per-robot or fleet secret)
    let cfg = Config::load(None, &[])?;
    super::logging::init(log, &cfg.log)?;
    let key = own_key(a, &cfg)?;
    let initial = initial_pose(a, &cfg)?;
    let mut opts = swarmlab::station::sim_robot::SimOptions::with_key(
        &cfg,
        a.id,
        Some(key),
        addr,
        initial,
        None,
    );
    opts.per_command = a.lockstep;
    opts.wheel_noise = a.wheel_noise;
    opts.latency_ms = a.latency_ms;
    opts.servo_truth = truth;
    opts.pose_stream = poses;
    tracing::info!(
        robot = a.id,
        station = %addr,
        poses = ?poses,
        x = initial.x,
        y = initial.y,
        theta = initial.theta,
        "robot-sim: starting"
    );
    let stop = std::sync::atomic::AtomicBool::new(false);
    swarmlab::station::sim_robot::run_sim_robot(opts, &stop);
    Ok(())
}

/// `--x/--y/--theta`, each defaulting to where the station's own simulated robot `id` would
/// start.
fn initial_pose(a: &RobotSimArgs, cfg: &Config) -> Result<swarmlab::robotics::Pose, ConfigError> {
    let start = swarmlab::station::initial_robot_poses(cfg)
        .get(&a.id)
        .copied()
        .unwrap_or_default();
    let initial = swarmlab::robotics::Pose {
        x: a.x.unwrap_or(start.x),
        y: a.y.unwrap_or(start.y),
        theta: a.theta.unwrap_or(start.theta),
    };
    if !initial.is_finite() {
        return Err(ConfigError::Invalid {
            key: "--x / --y / --theta".into(),
            reason: "must be finite".into(),
        });
    }
    Ok(initial)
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
