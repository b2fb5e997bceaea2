//! Robots settle: one lockstep station trial per scenario with 4 simulated robots (the
//! station's own actors, robots over real TCP), as `swarmlab trial run SCENARIO --robots 4`
//! runs it. Asserts the mixed swarm's final E and its mean over the last time unit, each
//! robot's median tracking error and share of clamped commands over the last two time units,
//! and that the safety distance held.

use std::path::Path;

use swarmlab::config::Config;
use swarmlab::station::trial::TrialStatus;

/// One lockstep trial of `scenario` with robots 1..=k; its status and metrics.csv's (t, E).
fn trial(scenario: &str, k: u16, out: &Path) -> (TrialStatus, Vec<(f64, f64)>) {
    let ids: Vec<String> = (1..=k).map(|i| i.to_string()).collect();
    let set = [
        "station.mode=\"lockstep\"".to_string(),
        "station.listen=\"127.0.0.1:0\"".to_string(),
        format!("robots.ids=[{}]", ids.join(",")),
        "robots.initial=[]".to_string(),
        "log.level=\"warn\"".to_string(),
    ];
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config/scenarios")
        .join(format!("{scenario}.toml"));
    let cfg = Config::load(Some(&path), &set).unwrap();
    let station = swarmlab::station::StationHandle::start(cfg).unwrap();
    let st = station.run_trial(Some(out.to_path_buf())).unwrap();
    station.shutdown();
    let dir = st.out_dir.clone().expect("a recording");
    let csv = swarmlab::recording::read_csv(&dir.join("metrics.csv")).unwrap();
    let (t, e) = (csv.column("t").unwrap(), csv.column("ebar_pct").unwrap());
    let rows = csv
        .rows
        .iter()
        .map(|r| (r[t].parse().unwrap(), r[e].parse().unwrap()))
        .collect();
    (st, rows)
}

/// Checks one scenario's figures: E at most `e_pct` at the end and on average over the last
/// time unit; each robot's median tracking error over the last two time units at most
/// `track_m`, and its clamped share at most `clamped_pct` (when given).
fn settles(scenario: &str, e_pct: f64, track_m: f64, clamped_pct: Option<f64>) {
    let dir = tempfile::tempdir().unwrap();
    let (st, rows) = trial(scenario, 4, dir.path());
    let end = rows.last().expect("metrics rows").0;
    let last: Vec<f64> = rows
        .iter()
        .filter(|r| r.0 > end - 1.0)
        .map(|r| r.1)
        .collect();
    let mean = last.iter().sum::<f64>() / last.len() as f64;
    let report = format!(
        "{scenario}: final E {:.2} %, mean of the last time unit {mean:.2} %, robots {:?}",
        st.ebar_pct,
        st.robots.iter().map(|r| r.figures).collect::<Vec<_>>()
    );
    eprintln!("{report}");
    assert_eq!(st.state.as_str(), "completed", "{report}");
    assert!(st.ebar_pct <= e_pct, "{report}");
    assert!(mean <= e_pct, "{report}");
    let min_d = st.min_robot_distance_m.expect("robots tracked together");
    assert!(min_d >= 0.15 - 1e-3, "{report}: closest robots {min_d} m");
    for r in &st.robots {
        let f = r.figures;
        let err = f.recent_tracking_error_m.expect("robot driven");
        assert!(err <= track_m, "robot {}: {report}", r.robot_id);
        if let Some(c) = clamped_pct {
            let got = f.recent_clamped_pct.expect("robot driven");
            assert!(got <= c, "robot {}: {report}", r.robot_id);
        }
    }
}

#[test]
fn monomodal_regulation_settles() {
    settles("monomodal-regulation", 5.0, 0.05, Some(20.0));
}

#[test]
fn multimodal_regulation_settles() {
    settles("multimodal-regulation", 5.0, 0.05, Some(20.0));
}

#[test]
fn monomodal_tracking_converges() {
    settles("monomodal-tracking", 5.0, 0.10, None);
}

#[test]
fn multimodal_tracking_converges() {
    settles("multimodal-tracking", 5.0, 0.10, None);
}
