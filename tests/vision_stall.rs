//! Camera stall policy (feature `vision`): a station on the synthetic camera in real time,
//! the simulated world's camera blocked mid-trial (`SimWorld::set_camera_blocked`). The stall
//! is detected within the 250 ms timeout, logged in events.jsonl with its tick, the policy is
//! applied (robots stopped; the trial paused, or continuing with virtual agents only), and the
//! recovery is logged when frames return.
#![cfg(feature = "vision")]

mod common;

use common::wait_for;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::Value;
use swarmlab::config::Config;
use swarmlab::station::estimator::TrackStatus;
use swarmlab::station::trial::{BeginTrial, GetStatus, StopTrial, TrialStatus};
use swarmlab::station::StationHandle;

fn station(policy: &str) -> StationHandle {
    let sets: Vec<String> = [
        "station.mode=\"realtime\"",
        "station.listen=\"127.0.0.1:0\"",
        "grid.mesh=64",
        "agents.count=50",
        "sim.duration=1000",
        "output.plots=false",
        "robots.ids=[1,2]",
        "robots.initial=[]",
        "camera.source=\"synthetic\"",
        "camera.synthetic_resolution=[1600,1200]",
        "camera.stall_timeout_ms=250",
        "camera.view_fps=0",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([format!("camera.stall_policy=\"{policy}\"")])
    .collect();
    StationHandle::start(Config::from_layers(None, &sets).unwrap()).unwrap()
}

fn status(st: &StationHandle) -> TrialStatus {
    st.call(GetStatus).unwrap()
}

fn events(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// The first `kind` event at or after tick `from`.
fn event(dir: &Path, kind: &str, from: u64) -> Option<Value> {
    events(dir)
        .into_iter()
        .find(|e| e["event"] == kind && e["tick"].as_u64().unwrap_or(0) >= from)
}

/// Blocks the camera; returns the tick it happened at.
fn block(st: &StationHandle) -> u64 {
    let t = status(st).tick;
    st.world.set_camera_blocked(true);
    t
}

/// Starts a trial and waits until both robots are tracked by the camera.
fn running(st: &StationHandle, dir: &Path) {
    st.call(BeginTrial {
        out_dir: Some(dir.to_path_buf()),
    })
    .unwrap()
    .unwrap();
    wait_for("robots tracked", 60, || {
        let s = status(st);
        (s.tick > 10
            && s.robots.len() == 2
            && s.robots
                .iter()
                .all(|r| r.connected && r.track == Some(TrackStatus::Tracked)))
        .then_some(())
    });
}

/// True robot positions of the simulated world.
fn poses(st: &StationHandle) -> BTreeMap<u16, [f64; 2]> {
    st.world
        .snapshot()
        .into_iter()
        .map(|(id, p)| (id, [p.pose.x, p.pose.y]))
        .collect()
}

/// The robots do not move over 300 ms.
fn assert_robots_still(st: &StationHandle) {
    std::thread::sleep(Duration::from_millis(100)); // the stop is on its way
    let a = poses(st);
    std::thread::sleep(Duration::from_millis(300));
    let b = poses(st);
    assert_eq!(a.len(), 2);
    for (id, p) in &a {
        let q = b[id];
        assert!((p[0] - q[0]).hypot(p[1] - q[1]) < 1e-9, "robot {id} moved");
    }
}

/// Checks the stall event after tick `from`; returns its tick.
fn check_stall(dir: &Path, policy: &str, from: u64) -> u64 {
    let e = wait_for("camera_stall event", 10, || {
        event(dir, "camera_stall", from)
    });
    let d = &e["detail"];
    let waited = d["waited_ms"].as_f64().unwrap();
    // detected when the frame is 250 ms overdue (plus scheduling slack), not later
    assert!((250.0..450.0).contains(&waited), "{e}");
    assert_eq!(d["timeout_ms"], 250);
    assert_eq!(d["policy"], policy);
    assert_eq!(d["robots_stopped"], serde_json::json!([1, 2]), "{e}");
    e["tick"].as_u64().unwrap()
}

/// Rows of commands.csv by tick.
fn command_ticks(dir: &Path) -> Vec<u64> {
    std::fs::read_to_string(dir.join("commands.csv"))
        .unwrap_or_default()
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').next()?.parse().ok())
        .collect()
}

fn finish(st: StationHandle) {
    st.call(StopTrial).unwrap();
    st.shutdown();
}

#[test]
fn stop_and_pause_stops_the_robots_and_holds_the_trial_until_frames_return() {
    let st = station("stop_and_pause");
    let tmp = tempfile::tempdir().unwrap();
    let dir: PathBuf = tmp.path().join("t");
    running(&st, &dir);
    let from = block(&st);
    let stall_tick = check_stall(&dir, "stop_and_pause", from);
    let s = status(&st);
    assert!(s.camera_stalled && s.camera_stalls >= 1, "{s:?}");
    // paused: the held tick is the stalled one and no tick completes
    assert_robots_still(&st);
    let held = status(&st).tick;
    assert_eq!(held, stall_tick);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(status(&st).tick, held, "the trial does not advance");
    assert!(event(&dir, "camera_recovered", from).is_none());

    st.world.set_camera_blocked(false);
    let e = wait_for("camera_recovered event", 10, || {
        event(&dir, "camera_recovered", from)
    });
    assert_eq!(e["tick"].as_u64().unwrap(), stall_tick, "{e}");
    assert!(e["detail"]["stalled_ms"].as_f64().unwrap() >= 700.0, "{e}");
    wait_for("ticks again", 10, || {
        (status(&st).tick > held + 5).then_some(())
    });
    assert!(!status(&st).camera_stalled);
    finish(st);
}

#[test]
fn continue_virtual_takes_the_robots_out_and_keeps_the_virtual_swarm_going() {
    let st = station("continue_virtual");
    let tmp = tempfile::tempdir().unwrap();
    let dir: PathBuf = tmp.path().join("t");
    running(&st, &dir);
    let from = block(&st);
    let stall_tick = check_stall(&dir, "continue_virtual", from);
    // the virtual agents go on at the tick rate while the robots stand still
    let t1 = status(&st).tick;
    assert_robots_still(&st);
    wait_for("ticks during the stall", 10, || {
        (status(&st).tick > t1 + 5).then_some(())
    });
    assert!(status(&st).camera_stalled);
    let lost: Vec<Value> = events(&dir)
        .into_iter()
        .filter(|e| e["event"] == "robot_lost" && e["tick"].as_u64() >= Some(stall_tick))
        .collect();
    assert_eq!(lost.len(), 2, "both robots leave the swarm: {lost:?}");

    st.world.set_camera_blocked(false);
    let e = wait_for("camera_recovered event", 10, || {
        event(&dir, "camera_recovered", from)
    });
    let rec_tick = e["tick"].as_u64().unwrap();
    assert!(rec_tick > stall_tick + 5, "{e}");
    wait_for("robots back", 10, || {
        let found = events(&dir)
            .iter()
            .filter(|e| e["event"] == "robot_found" && e["tick"].as_u64() >= Some(rec_tick))
            .count();
        (found == 2 && command_ticks(&dir).iter().any(|t| *t > rec_tick + 2)).then_some(())
    });
    // no drive commands while the camera was stalled
    let during: Vec<u64> = command_ticks(&dir)
        .into_iter()
        .filter(|t| *t > stall_tick + 1 && *t < rec_tick)
        .collect();
    assert!(
        during.is_empty(),
        "commands during the stall at ticks {during:?}"
    );
    finish(st);
}
