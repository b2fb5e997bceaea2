//! The supervisor's safety invariants over the real API, with in-process simulated robots over
//! loopback TCP: a hold lasts across trials until resume (the held robot's own telemetry shows
//! its wheels still for a whole trial while the others drive), an e-stop's holds outlive its
//! reset, a latched e-stop refuses calibration, a held robot is not calibrated, a calibration
//! and a trial start exclude each other with 409 and a refused start leaves nothing in the
//! history; a recorder failure in one trial does not appear in the next one's status.

#[path = "common/api.rs"]
mod api_common;
mod common;

use std::path::Path;
use std::time::{Duration, Instant};

use api_common::{held, Server};
use reqwest::Method;
use serde_json::{json, Value};

/// A short trial (about 2 s of real time) and its id.
async fn start_short(s: &Server) -> String {
    let r = s
        .post(
            "/trials",
            json!({ "scenario": "monomodal-regulation",
                    "overrides": ["grid.mesh=64", "agents.count=40", "sim.duration=0.4"] }),
        )
        .await;
    let code = r.status().as_u16();
    let v: Value = r.json().await.unwrap();
    assert_eq!(code, 201, "{v}");
    v["id"].as_str().unwrap().to_string()
}

/// Waits until trial `id` has its summary (it ended) and returns it.
async fn wait_summary(s: &Server, id: &str) -> Value {
    let path = s.data.path().join(id).join("summary.json");
    let t0 = Instant::now();
    while !path.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "trial {id} never ended"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // the summary is written whole; a moment for the recorder to close its files
    tokio::time::sleep(Duration::from_millis(200)).await;
    common::read_json(&path)
}

/// Per robot: (telemetry rows, rows with a wheel turning).
fn wheel_rows(dir: &Path) -> std::collections::BTreeMap<u16, (usize, usize)> {
    let csv = swarmlab::recording::reader::read_csv(&dir.join("telemetry.csv")).unwrap();
    let (r, l, w) = (
        csv.column("robot").unwrap(),
        csv.column("wheel_l").unwrap(),
        csv.column("wheel_r").unwrap(),
    );
    let mut out = std::collections::BTreeMap::new();
    for row in &csv.rows {
        let id: u16 = row[r].parse().unwrap();
        let turning = [l, w]
            .iter()
            .any(|&c| row[c].parse::<f64>().unwrap().abs() > 1e-9);
        let e = out.entry(id).or_insert((0, 0));
        e.0 += 1;
        e.1 += usize::from(turning);
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_held_robot_stays_still_in_the_next_trial_until_resumed() {
    let s = Server::start_with_robots(3).await;
    let first = start_short(&s).await;
    let (code, v) = s.json(Method::POST, "/robots/2/stop", json!({})).await;
    assert_eq!(code, 200, "{v}");
    let summary = wait_summary(&s, &first).await;
    assert_eq!(summary["reason"], "completed", "{summary}");
    assert_eq!(summary["state"], "completed", "{summary}");

    // the next trial: robot 2 is still held, gets only `stop`, and its own wheels say so
    let second = start_short(&s).await;
    let robots: Value = s.get("/robots").await.json().await.unwrap();
    assert!(held(&robots, "2") && !held(&robots, "1"), "{robots}");
    wait_summary(&s, &second).await;
    let wheels = wheel_rows(&s.data.path().join(&second));
    let (rows2, turning2) = wheels[&2];
    assert!(rows2 > 10, "robot 2 reported telemetry: {wheels:?}");
    assert_eq!(turning2, 0, "held robot 2 never turned a wheel: {wheels:?}");
    for id in [1, 3] {
        assert!(wheels[&id].1 > 0, "robot {id} drove: {wheels:?}");
    }
    let events = std::fs::read_to_string(s.data.path().join(&second).join("events.jsonl")).unwrap();
    assert!(events.contains("\"robots_held\""), "{events}");

    // resumed, it drives in the trial after
    let (code, v) = s.json(Method::POST, "/robots/2/resume", json!({})).await;
    assert_eq!((code, v["held"].as_bool()), (200, Some(false)), "{v}");
    let third = start_short(&s).await;
    wait_summary(&s, &third).await;
    let wheels = wheel_rows(&s.data.path().join(&third));
    assert!(wheels[&2].1 > 0, "robot 2 drove again: {wheels:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_refuses_motion_and_its_holds_outlive_the_reset() {
    let s = Server::start_with_robots(2).await;
    let id = s.start_small(&[]).await;
    s.wait_tick(3).await;
    let (code, e) = s.json(Method::POST, "/estop", json!({})).await;
    assert_eq!(
        (code, e["trial_stopped"].as_str()),
        (200, Some(id.as_str())),
        "{e}"
    );
    let summary = wait_summary(&s, &id).await;
    assert_eq!(summary["reason"], "estopped", "{summary}");
    // latched: calibration, resume and trial start are conflicts
    let plan = json!({"pulses_us": [1300, 1450, 1700], "duration_ms": 700, "settle_ms": 100});
    let (code, v) = s
        .json(Method::POST, "/robots/1/calibrate", plan.clone())
        .await;
    assert_eq!(code, 409, "calibration under a latched e-stop: {v}");
    assert!(
        v["detail"].as_str().unwrap().contains("emergency stop"),
        "{v}"
    );
    let (code, _) = s.json(Method::POST, "/robots/1/resume", json!({})).await;
    assert_eq!(code, 409);
    let r = s
        .post("/trials", json!({ "scenario": "monomodal-regulation" }))
        .await;
    assert_eq!(r.status().as_u16(), 409);
    let jobs: Value = s.get("/jobs").await.json().await.unwrap();
    assert_eq!(
        jobs.as_array().map(Vec::len),
        Some(0),
        "no job started: {jobs}"
    );

    let (code, v) = s.json(Method::POST, "/estop/reset", json!({})).await;
    assert_eq!((code, v["latched"].as_bool()), (200, Some(false)), "{v}");
    // the reset keeps the robots held, each until its own resume
    let robots: Value = s.get("/robots").await.json().await.unwrap();
    assert!(held(&robots, "1") && held(&robots, "2"), "{robots}");
    let (code, v) = s.json(Method::POST, "/robots/1/calibrate", plan).await;
    assert_eq!(code, 409, "calibration of a held robot: {v}");
    assert!(v["detail"].as_str().unwrap().contains("held"), "{v}");
    let next = start_short(&s).await;
    wait_summary(&s, &next).await;
    let wheels = wheel_rows(&s.data.path().join(&next));
    for id in [1, 2] {
        assert_eq!(wheels[&id].1, 0, "robot {id} stayed held: {wheels:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn calibration_and_trial_start_exclude_each_other_and_leave_no_phantom_trial() {
    let s = Server::start_with_robots(1).await;
    let t0 = Instant::now();
    while s.get("/robots").await.json::<Value>().await.unwrap()[0]["connected"] != true {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "robot never connected"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let plan = json!({"pulses_us": [1300, 1450, 1550, 1700], "duration_ms": 700, "settle_ms": 100});
    let (code, job) = s.json(Method::POST, "/robots/1/calibrate", plan).await;
    assert_eq!(code, 202, "{job}");
    for _ in 0..3 {
        let r = s
            .post("/trials", json!({ "scenario": "monomodal-regulation" }))
            .await;
        let code = r.status().as_u16();
        let p: Value = r.json().await.unwrap();
        assert_eq!(code, 409, "a trial start during a calibration: {p}");
        assert!(p["detail"].as_str().unwrap().contains("calibrated"), "{p}");
    }
    let trials: Value = s.get("/trials").await.json().await.unwrap();
    assert_eq!(
        trials.as_array().map(Vec::len),
        Some(0),
        "no phantom trial: {trials}"
    );
    let dirs: Vec<_> = std::fs::read_dir(s.data.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("trial.json").exists())
        .collect();
    assert!(dirs.is_empty(), "nothing on disk: {dirs:?}");
    // once the calibration is done, a trial starts and is listed with its files
    let url = format!("/jobs/{}", job["job"].as_str().unwrap());
    let t0 = Instant::now();
    while s.get(&url).await.json::<Value>().await.unwrap()["state"] == "running" {
        assert!(t0.elapsed() < Duration::from_secs(60));
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let id = start_short(&s).await;
    wait_summary(&s, &id).await;
    let trials: Value = s.get("/trials").await.json().await.unwrap();
    let list = trials.as_array().unwrap();
    assert_eq!(list.len(), 1, "{trials}");
    assert_eq!(list[0]["state"], "completed", "{trials}");
    assert!(!list[0]["files"].as_array().unwrap().is_empty(), "{trials}");
}

#[test]
#[cfg(unix)]
fn a_recording_failure_stays_with_its_own_trial() {
    use swarmlab::station::trial::api::PrepareTrial;
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::lockstep(20, &[]);
    let st = swarmlab::station::StationHandle::start(cfg.clone()).unwrap();
    let bad = dir.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    std::os::unix::fs::symlink("/dev/full", bad.join("metrics.csv")).unwrap();
    let first = st.run_trial(Some(bad)).unwrap();
    assert!(first.recording_error.is_some(), "{first:?}");
    st.call(PrepareTrial {
        id: "second".into(),
        cfg: Box::new(cfg),
    })
    .unwrap()
    .unwrap();
    let good = dir.path().join("good");
    let second = st.run_trial(Some(good.clone())).unwrap();
    st.shutdown();
    assert_eq!(second.recording_error, None, "{second:?}");
    let summary = common::read_json(&good.join("summary.json"));
    assert_eq!(summary["recording_error"], Value::Null, "{summary}");
    assert_eq!(summary["state"], "completed", "{summary}");
}
