//! `swarmlab calibrate motors`: the station with its configured (simulated) robots, one motor
//! calibration of the chosen robot, the fit printed as JSON.

use std::time::{Duration, Instant};

use super::cli::MotorsArgs;
use swarmlab::config::{Config, ConfigError};
use swarmlab::obs::logging::LogOptions;
use swarmlab::station::calibration::{CalibrateMotors, CalibrationPlan};
use swarmlab::station::trial::GetStatus;
use swarmlab::station::StationHandle;

/// Runs the calibration; the error says what failed (a bad robot id or plan is exit 2).
pub fn run(args: &MotorsArgs, log: &LogOptions) -> anyhow::Result<()> {
    let cfg = Config::load(None, &args.set)?;
    super::logging::init(log, &cfg.log)?;
    if !cfg.robots.ids.contains(&args.robot) {
        return Err(ConfigError::Invalid {
            key: "--robot".into(),
            reason: format!("{} is not in robots.ids {:?}", args.robot, cfg.robots.ids),
        }
        .into());
    }
    let plan = CalibrationPlan {
        pulses_us: args.pulses.clone(),
        duration_ms: args.duration_ms,
        settle_ms: args.settle_ms,
        store: !args.no_store,
    };
    plan.validate().map_err(|e| ConfigError::Invalid {
        key: "--pulses/--duration-ms/--settle-ms".into(),
        reason: e.to_string(),
    })?;
    let wait = Duration::from_secs_f64(cfg.station.connect_timeout_s);
    let st = StationHandle::start(cfg)?;
    let res = (|| {
        let t0 = Instant::now();
        loop {
            let s = st.call(GetStatus)?;
            if s.robots
                .iter()
                .any(|r| r.robot_id == args.robot && r.connected)
            {
                break;
            }
            if t0.elapsed() > wait {
                anyhow::bail!(
                    "robot {} did not connect to {} within {:.1} s (station.connect_timeout_s)",
                    args.robot,
                    st.listen,
                    wait.as_secs_f64()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        eprintln!(
            "calibrating robot {}: {} spins of {} ms",
            args.robot,
            2 * plan.pulses_us.len(),
            plan.duration_ms
        );
        let r = st.call(CalibrateMotors {
            robot_id: args.robot,
            plan,
        })??;
        let out = serde_json::json!({
            "robot_id": r.robot_id,
            "fit": r.fit,
            "stored": r.stored,
            "spins": r.spins,
            "file": r.file,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        Ok(())
    })();
    st.shutdown();
    res
}
