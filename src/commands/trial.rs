//! `swarmlab trial`: a headless trial (`run`), a lockstep station trial with simulated robots
//! (`run --robots K`), and the check of a recording (`check`).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use swarmlab::config::Config;
use swarmlab::headless::{run_headless, HeadlessOptions};
use swarmlab::obs::logging::LogOptions;
use swarmlab::recording::Summary;

use super::cli::TrialAction;

/// Runs one `trial` action.
pub fn run(action: TrialAction, log: &LogOptions) -> anyhow::Result<()> {
    match action {
        TrialAction::Run {
            scenario,
            out,
            set,
            quiet,
            robots,
        } => match robots {
            Some(k) => {
                // lockstep on a free port with robots 1..=K on a circle, unless --set says
                // otherwise (e.g. station.mode="realtime")
                let mut all = vec![
                    "station.mode=\"lockstep\"".to_string(),
                    "station.listen=\"127.0.0.1:0\"".to_string(),
                    format!(
                        "robots.ids=[{}]",
                        (1..=k).map(|i| i.to_string()).collect::<Vec<_>>().join(",")
                    ),
                    "robots.initial=[]".to_string(),
                ];
                all.extend(set);
                let set = all;
                let cfg = Config::load(Some(&scenario), &set)?;
                super::logging::init(log, &cfg.log)?;
                station_trial(cfg, Some(out))
            }
            None => {
                let cfg = Config::load(Some(&scenario), &set)?;
                super::logging::init(log, &cfg.log)?;
                let progress = std::io::stderr().is_terminal() && !quiet;
                let s = run_headless(&cfg, &out, HeadlessOptions { progress })?;
                print_summary(&s, &out);
                Ok(())
            }
        },
        TrialAction::Check { dir } => check(&dir),
    }
}

/// `trial check DIR`: one JSON line (for scripts and jq); fails if ticks are missing.
fn check(dir: &Path) -> anyhow::Result<()> {
    let c = swarmlab::recording::check(dir)?;
    println!("{}", serde_json::to_string(&c)?);
    if !c.contiguous() {
        anyhow::bail!("{}: ticks missing from the recording", dir.display());
    }
    Ok(())
}

fn print_summary(s: &Summary, out: &Path) {
    println!(
        "{}: final E {:.2} % (min {:.2} %), final KL {:.4}, {} ticks in {:.2} s (tick p50 {:.0} us, p99 {:.0} us)\nrecording: {}",
        s.name,
        s.final_ebar_pct,
        s.min_ebar_pct,
        s.final_kl,
        s.ticks,
        s.wall_time_s,
        s.tick_compute_us.p50,
        s.tick_compute_us.p99,
        out.display()
    );
}

/// `trial run --robots K`: one trial of the station to its end, no HTTP.
fn station_trial(cfg: Config, out: Option<PathBuf>) -> anyhow::Result<()> {
    let station = swarmlab::station::StationHandle::start(cfg)?;
    tracing::info!(listen = %station.listen, "station: robots connect here");
    let st = station.run_trial(out)?;
    station.shutdown();
    let metres = |m: Option<f64>| m.map_or("n/a".to_string(), |m| format!("{m:.3} m"));
    println!(
        "{}: {} after {} ticks, final E {:.2} % (arena), mean tracking error {}, min robot distance {}, robot-ticks outside arena {}, safety clamps {}, rx errors {}, tick latency p99 {:.0} us",
        st.name, st.state.as_str(), st.tick, st.ebar_pct, metres(st.mean_tracking_error_m),
        metres(st.min_robot_distance_m), st.robot_ticks_outside_arena, st.safety_clamps,
        st.rx_errors, st.tick_latency_p99_us
    );
    let opt = |v: Option<f64>, d: usize| v.map_or("n/a".to_string(), |v| format!("{v:.d$}"));
    for r in &st.robots {
        let f = r.figures;
        println!(
            "robot {}: settled from t {}, tracking error {} m (median of the last 2 time units), clamped {} % of the last 2 time units ({} % of the trial)",
            r.robot_id,
            opt(f.settled_t, 2),
            opt(f.recent_tracking_error_m, 3),
            opt(f.recent_clamped_pct, 1),
            opt(f.clamped_pct, 1)
        );
    }
    if let Some(d) = &st.out_dir {
        println!("recording: {}", d.display());
    }
    if let Some(e) = st.error {
        anyhow::bail!("trial failed: {e}");
    }
    Ok(())
}
