//! `swarmlab robot-sim`: one simulated robot process running the firmware core over TCP, its
//! true pose published on the station's pose port.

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
    // the defaults with SWARMLAB__* applied: the link secrets reach the robot this way
    let cfg = Config::load(None, &[])?;
    super::logging::init(log, &cfg.log)?;
    // where the station's own simulated robot `id` would start
    let start = swarmlab::station::initial_robot_poses(&cfg)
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
        }
        .into());
    }
    let mut opts =
        swarmlab::station::sim_robot::SimOptions::from_config(&cfg, a.id, addr, initial, None);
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
