//! `swarmlab robot-sim`: one simulated robot process running the firmware core over TCP.

use swarmlab::config::Config;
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
    // the defaults with SWARMLAB__* applied: the link secrets reach the robot this way
    let cfg = Config::load(None, &[])?;
    super::logging::init(log, &cfg.log)?;
    let mut opts = swarmlab::station::sim_robot::SimOptions::from_config(
        &cfg,
        a.id,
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
