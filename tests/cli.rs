//! The binary end to end: short scenario runs, their recordings, snapshots, bench and errors.

mod common;

use common::*;

/// `trial run SCENARIO --out OUT --quiet EXTRA...` through the binary.
fn trial_run(
    scenario: &std::path::Path,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    let mut args = vec![
        "trial",
        "run",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ];
    args.extend_from_slice(extra);
    run(&args)
}

fn short_run(name: &str, extra: &[&str]) -> (tempfile::TempDir, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let mut args = vec!["--set", "grid.mesh=64", "--set", "sim.duration=1.5"];
    args.extend_from_slice(extra);
    let o = trial_run(&scenario(name), &out, &args);
    assert!(o.status.success(), "{name}: {}", stderr(&o));
    let summary = read_json(&out.join("summary.json"));
    (dir, summary)
}

#[test]
fn short_scenarios_reduce_the_error_and_write_every_file() {
    for name in [
        "monomodal-regulation",
        "multimodal-regulation",
        "monomodal-tracking",
        "multimodal-tracking",
    ] {
        let (dir, s) = short_run(name, &[]);
        let out = dir.path().join("run");
        for f in [
            "metrics.csv",
            "positions.csv",
            "config.toml",
            "summary.json",
            "ebar.png",
            "kl.png",
            "positions.png",
        ] {
            assert!(out.join(f).is_file(), "{name}: missing {f}");
        }
        assert_eq!(s["ticks"], 150);
        let final_e = s["final_ebar_pct"].as_f64().unwrap();
        assert!(
            final_e < 40.0,
            "{name}: E after 1.5 time units is {final_e}"
        );
        for key in [
            "min_ebar_pct",
            "final_kl",
            "max_kl",
            "sim_time",
            "wall_time_s",
        ] {
            assert!(s[key].is_number(), "{name}: {key}");
        }
        assert!(s["tick_compute_us"]["p50"].is_number() && s["tick_compute_us"]["p99"].is_number());
        let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
        assert!(metrics.starts_with("tick,t,l2_error_sq,ebar_pct,kl"));
        assert_eq!(metrics.lines().count(), 151);
        let resolved = std::fs::read_to_string(out.join("config.toml")).unwrap();
        assert!(
            resolved.contains("mesh = 64"),
            "the resolved config records the override"
        );
    }
}

#[test]
fn the_stability_guard_refuses_or_watches_an_unstable_trial() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let sc = scenario("monomodal-regulation");
    let args = |extra: &[&'static str]| {
        let mut a = vec![
            "--set",
            "grid.mesh=64",
            "--set",
            "sim.duration=2",
            // the interaction of 10^4 agents without the mean-field normalisation
            "--set",
            "kernel.strength=100",
        ];
        a.extend_from_slice(extra);
        trial_run(&sc, &out, &a)
    };
    // refused at the start: exit status 2, the keys named, nothing written
    let o = args(&[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("kernel.reference_agents"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists());
    // run anyway and watched: it ends early as unstable, not with a high E
    let o = args(&["--set", "sim.stability=\"watch\""]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = read_json(&out.join("summary.json"));
    assert_eq!(s["reason"], "unstable", "{s}");
    assert_eq!(s["instability"]["cause"], "step", "{s}");
    assert!(s["ticks"].as_u64().unwrap() < 200, "{s}");
    assert!(s["max_step"].as_f64().unwrap() > s["step_limit"].as_f64().unwrap());
    // a stable trial says so
    let (_, s) = short_run("monomodal-regulation", &[]);
    assert_eq!(s["reason"], "completed");
    assert!(
        s["instability"].is_null() && s["step_limit"].as_f64() == Some(0.4),
        "{s}"
    );
}

#[test]
fn runs_are_deterministic() {
    let (a, _) = short_run("monomodal-tracking", &["--set", "agents.init=random"]);
    let (b, _) = short_run("monomodal-tracking", &["--set", "agents.init=random"]);
    let read = |d: &tempfile::TempDir| {
        std::fs::read_to_string(d.path().join("run/positions.csv")).unwrap()
    };
    assert_eq!(read(&a), read(&b));
}

#[test]
fn one_and_three_dimensional_trials_run() {
    let dir = tempfile::tempdir().unwrap();
    for (dim, mesh, mean) in [(1, 64, "[0.5]"), (3, 16, "[0.0, 0.0, 0.0]")] {
        let out = dir.path().join(format!("d{dim}"));
        let toml = format!(
            "name = \"d{dim}\"\n[grid]\ndim = {dim}\nmesh = {mesh}\n[agents]\ncount = 64\ninit = \"lattice\"\n[[desired.modes]]\nmean = {mean}\nkappa = {mean}\n"
        )
        .replace("kappa = [0.5]", "kappa = [2.0]")
        .replace("kappa = [0.0, 0.0, 0.0]", "kappa = [1.0, 1.0, 1.0]");
        let file = dir.path().join(format!("d{dim}.toml"));
        std::fs::write(&file, toml).unwrap();
        let o = trial_run(&file, &out, &["--set", "sim.duration=1"]);
        assert!(o.status.success(), "dim {dim}: {}", stderr(&o));
        let s = read_json(&out.join("summary.json"));
        assert!(
            s["final_ebar_pct"].as_f64().unwrap() < 60.0,
            "dim {dim}: {s}"
        );
    }
}

#[test]
fn bad_input_is_a_one_line_error_with_status_2_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    let sc = scenario("monomodal-regulation");
    let cases: &[(&[&str], &str)] = &[
        (&["--set", "control.kp=0"], "control.kp"),
        (&["--set", "control.kp=-3"], "control.kp"),
        (&["--set", "density.bandwidth=-1"], "density.bandwidth"),
        (&["--set", "grid.mesh=2000"], "grid.mesh"),
        (&["--set", "grid.dim=5"], "grid.dim"),
        (&["--set", "agents.count=0"], "agents.count"),
        (&["--set", "sim.dt=-0.1"], "sim.dt"),
        (&["--set", "control.kp=nan"], "control.kp"),
        (&["--set", "control.kpp=1"], "control.kpp"),
        (&["--set", "novalue"], "novalue"),
    ];
    for (extra, key) in cases {
        let mut args = vec![
            "trial",
            "run",
            sc.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ];
        args.extend_from_slice(extra);
        let o = run(&args);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {}", stderr(&o));
        let err = stderr(&o);
        assert_eq!(err.trim().lines().count(), 1, "{extra:?}: {err}");
        assert!(err.contains(key), "{extra:?}: {err}");
        assert!(!out.exists(), "{extra:?} wrote output");
    }
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[grid]\nmesh = 64\nbogus = 1\n").unwrap();
    let o = run(&[
        "trial",
        "run",
        bad.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("grid.bogus"), "{}", stderr(&o));
    let o = run(&["config", "check", bad.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn snapshot_evaluates_and_rejects_bad_documents() {
    let dir = tempfile::tempdir().unwrap();
    // the kernel's strength for these 4 agents themselves (reference_agents = N)
    let good = r#"{"dim": 2, "mesh": 64, "kp": 10.0, "law": "tracking", "bandwidth": 0.3,
        "kernel": {"kind": "repulsive", "length": 1.0, "strength": 1.0, "images": 2,
                   "reference_agents": 4},
        "desired": {"modes": [{"mean": [0.0, 0.0], "kappa": [1.5, 1.5], "weight": 1.0}]},
        "positions": [[1.0, 1.0], [-1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]]}"#;
    let f = dir.path().join("snap.json");
    std::fs::write(&f, good).unwrap();
    let o = run(&["control", "--snapshot", f.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let u = v["velocities"].as_array().unwrap();
    assert_eq!(u.len(), 4);
    // symmetric agents around a mode at the origin are pulled inwards, repelled outwards
    let ux = u[0][0].as_f64().unwrap();
    let vx = v["interaction"][0][0].as_f64().unwrap();
    assert!(ux < 0.0, "control pulls agent 0 towards the mode: {ux}");
    assert!(
        vx > 0.0,
        "repulsion pushes agent 0 away from the others: {vx}"
    );
    assert!((u[0][0].as_f64().unwrap() + u[3][0].as_f64().unwrap()).abs() < 1e-9);
    assert!(v["l2_error_sq"].as_f64().unwrap() > 0.0 && v["kl"].as_f64().unwrap() > 0.0);

    for (bad, key) in [
        (good.replace("\"kp\": 10.0", "\"kp\": 0.0"), "kp"),
        (
            good.replace("[1.0, 1.0], [-1.0", "[1.0], [-1.0"),
            "positions[0]",
        ),
        (good.replace("\"dim\": 2", "\"dim\": 0"), "dim"),
        (
            good.replace("\"bandwidth\": 0.3", "\"bandwidth\": -0.3"),
            "bandwidth",
        ),
        (
            good.replace("\"kp\": 10.0", "\"kp\": 10.0, \"rho_floor\": 0"),
            "rho_floor",
        ),
        (
            good.replace("\"kp\": 10.0", "\"kp\": 10.0, \"speed_limit\": 0"),
            "speed_limit",
        ),
        (
            good.replace("\"kp\": 10.0", "\"kp\": 10.0, \"sampling\": \"nearest\""),
            "sampling",
        ),
    ] {
        std::fs::write(&f, bad).unwrap();
        let o = run(&["control", "--snapshot", f.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(2), "{key}");
        assert!(stderr(&o).contains(key), "{key}: {}", stderr(&o));
    }
}

#[test]
fn snapshot_takes_every_control_key() {
    let dir = tempfile::tempdir().unwrap();
    let doc = r#"{"dim": 3, "mesh": 16, "kp": 10.0, "law": "tracking", "bandwidth": 0.5,
        "rho_floor": 0.01, "speed_limit": LIMIT, "sampling": "SAMPLING",
        "kernel": {"kind": "repulsive", "length": 1.0, "strength": 1.0, "images": 1,
                   "reference_agents": 100},
        "desired": {"modes": [{"mean": [0.0, 0.0, 0.0], "kappa": [1.5, 1.5, 1.5], "weight": 1.0}]},
        "positions": [[1.0, 1.0, 0.5], [-1.0, 1.0, 0.0], [1.0, -1.0, -0.5], [-1.0, -1.0, 0.2]]}"#;
    let f = dir.path().join("snap.json");
    let speeds = |sampling: &str, limit: f64| {
        let text = doc
            .replace("SAMPLING", sampling)
            .replace("LIMIT", &limit.to_string());
        std::fs::write(&f, text).unwrap();
        let o = run(&["control", "--snapshot", f.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        v["velocities"]
            .as_array()
            .unwrap()
            .iter()
            .map(|u| {
                let u: Vec<f64> = u
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                u.iter().map(|x| x * x).sum::<f64>().sqrt()
            })
            .collect::<Vec<f64>>()
    };
    let cubic = speeds("cubic", 1e3);
    let slowest = cubic.iter().cloned().fold(f64::INFINITY, f64::min);
    let limit = 0.5 * slowest;
    let capped = speeds("cubic", limit);
    assert!(
        capped.iter().all(|s| (s - limit).abs() < 1e-9),
        "speed limit {limit}: {capped:?}"
    );
    // d = 3 on a coarse grid: auto samples cubically
    assert_eq!(speeds("auto", 1e3), cubic);
    assert_ne!(speeds("linear", 1e3), cubic);
}

#[test]
fn bench_prints_json_with_stages() {
    let o = run(&[
        "bench", "--dim", "2", "--mesh", "32", "--agents", "50", "--ticks", "5", "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for k in ["dim", "mesh", "agents", "threads"] {
        assert!(v[k].is_number(), "{k}");
    }
    assert!(v["tick_us"]["p50"].as_f64().unwrap() > 0.0);
    assert!(v["stages_us"]["field"]["p50"].is_number());
    let o = run(&["bench", "--mesh", "4"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--mesh"));
}

#[test]
fn bench_paces_ticks_like_the_station() {
    let t0 = std::time::Instant::now();
    let o = run(&[
        "bench",
        "--mesh",
        "32",
        "--agents",
        "20",
        "--ticks",
        "6",
        "--period-ms",
        "20",
        "--warm-us",
        "2000",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // six paced ticks (after the unpaced warm-up ticks) take at least six periods
    assert!(t0.elapsed() >= std::time::Duration::from_millis(120));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["period_ms"].as_f64(), Some(20.0));
    assert_eq!(v["warm_us"].as_u64(), Some(2000));
    for (args, key) in [
        (&["--warm-us", "100"][..], "--warm-us"),
        (&["--period-ms", "0"][..], "--period-ms"),
        (&["--period-ms", "1", "--warm-us", "5000"][..], "--warm-us"),
    ] {
        let mut all = vec!["bench", "--mesh", "32", "--ticks", "2"];
        all.extend_from_slice(args);
        let o = run(&all);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(stderr(&o).contains(key), "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn parquet_recordings_hold_the_csv_rows_and_pass_trial_check() {
    let set = ["--set", "agents.init=random"];
    let (csv, _) = short_run("monomodal-tracking", &set);
    let parquet_set = [&set[..], &["--set", "recording.format=\"parquet\""]].concat();
    let (pq, summary) = short_run("monomodal-tracking", &parquet_set);
    let (again, _) = short_run("monomodal-tracking", &parquet_set);
    let (csv, pq, again) = (
        csv.path().join("run"),
        pq.path().join("run"),
        again.path().join("run"),
    );
    for t in ["metrics", "positions", "timings"] {
        assert!(pq.join(format!("{t}.parquet")).is_file(), "{t}.parquet");
        assert!(!pq.join(format!("{t}.csv")).exists(), "{t}.csv");
    }
    // the same values (timings are wall-clock figures)
    for t in ["metrics", "positions"] {
        let read = |d: &std::path::Path| swarmlab::recording::read_table(d, t).unwrap().unwrap();
        let (a, b) = (read(&csv), read(&pq));
        assert_eq!(a.rows, b.rows, "{t}");
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "{t}");
    }
    // deterministic files, byte for byte
    for f in ["metrics.parquet", "positions.parquet"] {
        let read = |d: &std::path::Path| std::fs::read(d.join(f)).unwrap();
        assert!(read(&pq) == read(&again), "{f} differs between two runs");
    }
    let o = run(&["trial", "check", pq.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let c: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(c["metrics"]["ticks"], summary["ticks"], "{c}");
    assert_eq!(c["timings"]["ticks"], summary["ticks"], "{c}");
    assert_eq!(c["torn"], serde_json::json!([]), "{c}");
    // a corrupt table is an error naming its file
    std::fs::write(pq.join("metrics.parquet"), b"PAR1 not a footer").unwrap();
    let o = run(&["trial", "check", pq.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("metrics.parquet: not a readable Parquet file"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn an_unknown_recording_format_is_an_error_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let sc = scenario("monomodal-regulation");
    let o = run(&[
        "trial",
        "run",
        sc.to_str().unwrap(),
        "--out",
        dir.path().join("x").to_str().unwrap(),
        "--quiet",
        "--set",
        "recording.format=\"xml\"",
    ]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("recording.format") && e.contains("parquet"),
        "{e}"
    );
}
