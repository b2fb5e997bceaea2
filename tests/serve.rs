//! The default `cargo run` path: the `swarmlab` binary with no arguments serves the API on
//! `$SWARMLAB_BIND`, runs the default trial with its simulated robots, and exits cleanly on
//! SIGTERM within 2 s.

use std::io::Read;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::{free_port, http_get as get};

#[test]
#[cfg(unix)]
fn default_path_serves_runs_and_stops_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let addr = format!("127.0.0.1:{}", free_port());
    let mut child = Command::new(env!("CARGO_BIN_EXE_swarmlab"))
        .current_dir(dir.path())
        .env("SWARMLAB_BIND", &addr)
        .env("SWARMLAB_ROBOT_LISTEN", "127.0.0.1:0")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let health = loop {
        if let Some(r) = get(&addr, "/api/v1/health") {
            break r;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "no health answer");
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(health.starts_with("HTTP/1.1 200"), "{health}");
    assert!(health.contains("\"ok\""), "{health}");
    // the default trial runs with the four simulated robots
    let t1 = Instant::now();
    loop {
        let st = get(&addr, "/api/v1/status").unwrap_or_default();
        let body = st.split("\r\n\r\n").nth(1).unwrap_or("");
        let v: serde_json::Value = serde_json::from_str(body).unwrap_or_default();
        let connected = v["robots"]
            .as_array()
            .map(|r| r.iter().filter(|r| r["connected"] == true).count())
            .unwrap_or(0);
        if v["state"] == "running" && v["tick"].as_u64().unwrap_or(0) > 40 && connected == 4 {
            break;
        }
        assert!(
            t1.elapsed() < Duration::from_secs(20),
            "trial not running: {v}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(child.try_wait().unwrap().is_none(), "exited early");
    // SIGTERM: clean exit within 2 s
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .unwrap()
        .success());
    let t2 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t2.elapsed() > Duration::from_secs(2) {
            let _ = child.kill();
            panic!("still running 2 s after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    let _ = child.stderr.take().unwrap().read_to_string(&mut err);
    assert!(status.success(), "{status}: {err}");
    // its recording is complete: summary written, stop logged
    let trials = dir.path().join("data/trials");
    let rec = std::fs::read_dir(&trials)
        .unwrap()
        .flatten()
        .find(|e| e.path().is_dir()) // the station's master_secret file lives here too
        .unwrap()
        .path();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["reason"], "interrupted");
    let events = std::fs::read_to_string(rec.join("events.jsonl")).unwrap();
    assert!(
        events.lines().last().unwrap().contains("\"stop\""),
        "{events}"
    );
}
