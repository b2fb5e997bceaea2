//! `swarmlab sweep` end to end through the built binary: a 2 x 2 sweep against single trial
//! runs, resume (finished skipped, failed retried), bad input refused with exit 2, the Slurm
//! array script with `run-one` and `collect`, lockstep robot trials, and the sweeps API.

#[path = "common/api.rs"]
mod api_common;
mod common;

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use common::{bin, read_json, scenario, stderr};

/// A small, quick trial: 30 ticks on a 32-node mesh.
const SMALL: [&str; 4] = [
    "sim.duration=0.3",
    "grid.mesh=32",
    "agents.count=30",
    "output.plots=false",
];

fn sweep(out: &Path, vary: &[&str], extra: &[&str]) -> std::process::Output {
    let mut c = bin();
    c.arg("sweep").arg(scenario("monomodal-regulation"));
    for v in vary {
        c.args(["--vary", v]);
    }
    for s in SMALL {
        c.args(["--set", s]);
    }
    c.args(extra)
        .arg("--out")
        .arg(out)
        .args(["--jobs", "2", "--quiet"]);
    c.output().expect("the binary runs")
}

/// sweep.csv as a header and rows of fields (the tests' values hold no commas).
fn csv(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
    let mut lines = text
        .lines()
        .map(|l| l.split(',').map(String::from).collect::<Vec<_>>());
    let head = lines.next().unwrap();
    (head, lines.collect())
}

fn col(head: &[String], name: &str) -> usize {
    head.iter()
        .position(|h| h == name)
        .unwrap_or_else(|| panic!("no column {name}"))
}

fn mtime(p: &Path) -> SystemTime {
    std::fs::metadata(p).unwrap().modified().unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-12)
}

#[test]
fn two_by_two_sweep_matches_single_trial_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sw");
    let o = sweep(
        &out,
        &["control.kp=10,30", "density.bandwidth=0.3,0.5"],
        &[],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let (head, rows) = csv(&out);
    assert_eq!(
        head.join(","),
        "index,control.kp,density.bandwidth,seed,final_ebar_pct,min_ebar_pct,final_kl,max_kl,ticks,wall_time_s,dir,status"
    );
    assert_eq!(rows.len(), 4);
    let expect = [("10", "0.3"), ("10", "0.5"), ("30", "0.3"), ("30", "0.5")];
    for (i, r) in rows.iter().enumerate() {
        assert_eq!((r[1].as_str(), r[2].as_str()), expect[i], "row {i}");
        assert_eq!(r[col(&head, "status")], "done");
        assert_eq!(r[col(&head, "seed")], "1");
        let single = tmp.path().join(format!("single-{i}"));
        let mut c = bin();
        c.args(["trial", "run"])
            .arg(scenario("monomodal-regulation"));
        for s in SMALL {
            c.args(["--set", s]);
        }
        let t = c
            .args(["--set", &format!("control.kp={}", r[1])])
            .args(["--set", &format!("density.bandwidth={}", r[2])])
            .arg("--out")
            .arg(&single)
            .arg("--quiet")
            .output()
            .unwrap();
        assert!(t.status.success(), "{}", stderr(&t));
        let s = read_json(&single.join("summary.json"));
        for key in ["final_ebar_pct", "min_ebar_pct", "final_kl", "max_kl"] {
            let got: f64 = r[col(&head, key)].parse().unwrap();
            let want = s[key].as_f64().unwrap();
            assert!(
                close(got, want),
                "row {i} {key}: sweep {got}, trial run {want}"
            );
        }
        assert_eq!(r[col(&head, "ticks")], s["ticks"].to_string());
        assert!(r[col(&head, "wall_time_s")].parse::<f64>().unwrap() > 0.0);
        let dir = out.join(&r[col(&head, "dir")]);
        let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
        assert_eq!(
            cfg,
            std::fs::read_to_string(single.join("config.toml")).unwrap()
        );
    }
    // the values differ between combinations (the sweep did vary them)
    assert_ne!(
        rows[0][col(&head, "final_ebar_pct")],
        rows[3][col(&head, "final_ebar_pct")]
    );
    let spec = read_json(&out.join("sweep.json"));
    assert_eq!(spec["vary"][0]["key"], "control.kp");
    assert_eq!(spec["trials"].as_array().unwrap().len(), 4);
    let png = std::fs::read(out.join("sweep-heatmap.png")).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");
}

#[test]
fn resume_skips_finished_trials_and_retries_failed_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sw");
    let vary = ["control.kp=10,20"];
    // trial 1 cannot write its metrics: a directory stands where the file goes
    let blocked = out.join("0001-control.kp=20-seed=1");
    std::fs::create_dir_all(blocked.join("metrics.csv")).unwrap();
    let o = sweep(&out, &vary, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("trial 1 failed"), "{}", stderr(&o));
    let (head, rows) = csv(&out);
    let st = col(&head, "status");
    assert_eq!(
        (rows[0][st].as_str(), rows[1][st].as_str()),
        ("done", "failed")
    );
    let first = out.join(&rows[0][col(&head, "dir")]).join("summary.json");
    let t0 = mtime(&first);

    std::fs::remove_dir(blocked.join("metrics.csv")).unwrap();
    let o = sweep(&out, &vary, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("retrying trial 1"), "{err}");
    assert!(err.contains("1 of 2 trials finished before"), "{err}");
    let (_, rows) = csv(&out);
    assert!(rows.iter().all(|r| r[st] == "done"));
    assert_eq!(mtime(&first), t0, "a finished trial was run again");
    let second = blocked.join("summary.json");
    let t1 = mtime(&second);

    let o = sweep(&out, &vary, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("2 of 2 trials finished before"));
    assert_eq!((mtime(&first), mtime(&second)), (t0, t1));

    // another sweep in the same directory is refused
    let o = sweep(&out, &["control.kp=10,40"], &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("holds a different sweep"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn bad_keys_and_values_are_refused_before_anything_runs() {
    let tmp = tempfile::tempdir().unwrap();
    let cases: [(&[&str], &[&str], &str); 6] = [
        (&["control.kpp=1,2"], &[], "control.kpp"),
        (&["control.kp=10,abc"], &[], "control.kp"),
        (&["control.kp=5:1:1"], &[], "control.kp"),
        (&["seed=1,2"], &[], "--seeds"),
        (&["control.kp=1,2", "control.kp=3"], &[], "varied twice"),
        (&["control.kp=1,2"], &["--set", "nosuch.key=1"], "nosuch"),
    ];
    for (i, (vary, extra, needle)) in cases.iter().enumerate() {
        let out = tmp.path().join(format!("bad-{i}"));
        let o = sweep(&out, vary, extra);
        assert_eq!(o.status.code(), Some(2), "{vary:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{vary:?}: {}", stderr(&o));
        assert!(!out.exists(), "{vary:?}: something was written");
    }
}

#[test]
fn slurm_script_run_one_and_collect_share_the_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sw");
    let o = sweep(
        &out,
        &["control.kp=10,20"],
        &[
            "--slurm",
            "--slurm-opt=--time=00:05:00",
            "--slurm-opt",
            "mem=500M",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let script = std::fs::read_to_string(out.join("sweep.sbatch")).unwrap();
    assert!(script.contains("#SBATCH --array=0-1\n"), "{script}");
    assert!(
        script.contains("#SBATCH --time=00:05:00\n#SBATCH --mem=500M\n"),
        "{script}"
    );
    assert!(script.contains("sweep run-one"), "{script}");
    assert!(
        !out.join("0000-control.kp=10-seed=1").exists(),
        "--slurm ran a trial"
    );

    let one = |i: &str| {
        bin()
            .args(["sweep", "run-one"])
            .arg(&out)
            .arg(i)
            .output()
            .unwrap()
    };
    let o = one("1");
    assert!(o.status.success(), "{}", stderr(&o));
    let o = one("1");
    assert!(String::from_utf8_lossy(&o.stdout).contains("skipped"));
    let o = one("2");
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("out of range"), "{}", stderr(&o));

    let o = bin().args(["sweep", "collect"]).arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let (head, rows) = csv(&out);
    let st = col(&head, "status");
    assert_eq!(
        (rows[0][st].as_str(), rows[1][st].as_str()),
        ("pending", "done")
    );
    assert!(rows[0][col(&head, "final_ebar_pct")].is_empty());
    assert!(rows[1][col(&head, "final_ebar_pct")].parse::<f64>().is_ok());
    for png in ["sweep-ebar.png", "sweep-kl.png"] {
        assert!(out.join(png).is_file(), "{png}");
    }
    // the rest of the sweep finishes locally with the same command
    let o = sweep(&out, &["control.kp=10,20"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (_, rows) = csv(&out);
    assert!(rows.iter().all(|r| r[st] == "done"));

    let o = bin()
        .args(["sweep", "collect"])
        .arg(tmp.path())
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "collect of a non-sweep");
}

#[test]
fn robots_sweep_runs_lockstep_station_trials() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sw");
    let o = sweep(&out, &["control.kp=10,20"], &["--robots", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (head, rows) = csv(&out);
    assert_eq!(rows.len(), 2);
    for r in &rows {
        assert_eq!(r[col(&head, "status")], "done");
        assert_eq!(r[col(&head, "ticks")], "30");
        assert!(r[col(&head, "final_ebar_pct")].parse::<f64>().is_ok());
        let dir = out.join(&r[col(&head, "dir")]);
        let cfg: toml::Value = std::fs::read_to_string(dir.join("config.toml"))
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(cfg["robots"]["ids"].as_array().map(|a| a.len()), Some(2));
        assert_eq!(cfg["station"]["mode"].as_str(), Some("lockstep"));
    }
}

#[tokio::test]
async fn api_lists_and_serves_sweeps() {
    let server = api_common::Server::start().await;
    let out: PathBuf = server.data.path().join("kp-sweep");
    let o = tokio::task::spawn_blocking({
        let out = out.clone();
        move || sweep(&out, &["control.kp=10,20"], &[])
    })
    .await
    .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let get = |p: &str| server.client.get(server.url(p)).send();
    let list: serde_json::Value = get("/sweeps").await.unwrap().json().await.unwrap();
    assert_eq!(list[0]["id"], "kp-sweep");
    assert_eq!(list[0]["done"], 2);
    assert_eq!(list[0]["keys"][0], "control.kp");
    let d: serde_json::Value = get("/sweeps/kp-sweep").await.unwrap().json().await.unwrap();
    assert_eq!(d["rows"].as_array().unwrap().len(), 2);
    assert_eq!(d["rows"][1]["values"][0], "20");
    assert!(d["rows"][1]["final_ebar_pct"].as_f64().is_some());
    let csv = get("/sweeps/kp-sweep/files/sweep.csv").await.unwrap();
    assert_eq!(csv.status(), 200);
    assert!(csv
        .text()
        .await
        .unwrap()
        .starts_with("index,control.kp,seed,"));
    let png = get("/sweeps/kp-sweep/files/sweep-ebar.png").await.unwrap();
    assert_eq!(png.headers()["content-type"], "image/png");
    assert_eq!(&png.bytes().await.unwrap()[..4], b"\x89PNG");
    let s = get("/sweeps/kp-sweep/trials/1/files/summary.json")
        .await
        .unwrap();
    let s: serde_json::Value = s.json().await.unwrap();
    assert_eq!(s["kp"], 20.0);
    for bad in [
        "/sweeps/nope",
        "/sweeps/kp-sweep/files/notes.txt",
        "/sweeps/kp-sweep/trials/9/files/summary.json",
        "/sweeps/..%2Fetc/files/sweep.csv",
    ] {
        assert_eq!(get(bad).await.unwrap().status(), 404, "{bad}");
    }
}
