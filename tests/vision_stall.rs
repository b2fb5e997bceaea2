//! Camera stall policy (feature `vision`): a station on the synthetic camera in real time,
//! the simulated world's camera blocked mid-trial (`SimWorld::set_camera_blocked`). The stall
//! is detected within the 250 ms timeout, logged in events.jsonl with its tick, the policy is
//! applied (robots stopped; the trial paused, or continuing with virtual agents only), and the
//! recovery is logged when frames return. The station runs on a manual clock: the test
//! advances it a period at a time ([`common::advance_ticks_until`]), so the stall fires when
//! the clock passes the timeout, not after a sleep.
#![cfg(feature = "vision")]

mod common;

use common::{advance_ticks_until, eventually};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::Value;
use swarmlab::config::Config;
use swarmlab::station::estimator::TrackStatus;
use swarmlab::station::time::Clock;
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
    let cfg = Config::from_layers(None, &sets).unwrap();
    StationHandle::start_with_clock(cfg, Clock::manual()).unwrap()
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
    advance_ticks_until(st, "robots tracked", Duration::from_secs(60), || {
        let s = status(st);
        s.tick > 10
            && s.robots.len() == 2
            && s.robots
                .iter()
                .all(|r| r.connected && r.track == Some(TrackStatus::Tracked))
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

/// When each simulated robot's wheels last started or stopped, if both are at rest.
fn at_rest_since(st: &StationHandle) -> Option<BTreeMap<u16, std::time::Instant>> {
    st.robots
        .iter()
        .map(|(id, r)| {
            let p = r.probe();
            p.stopped().then_some((*id, p.since))
        })
        .collect()
}

/// The robots stop, and stay at rest (their wheels never turn again) while 300 ms of the
/// station's clock pass.
fn assert_robots_still(st: &StationHandle) {
    eventually("the robots stopped", Duration::from_secs(5), || {
        at_rest_since(st).is_some()
    });
    let (rest, a) = (at_rest_since(st), poses(st));
    let until = st.clock().now() + Duration::from_millis(300);
    advance_ticks_until(st, "300 ms of the clock", Duration::from_secs(10), || {
        st.clock().now() >= until
    });
    assert_eq!(at_rest_since(st), rest, "a robot's wheels turned");
    let b = poses(st);
    assert_eq!(a.len(), 2);
    for (id, p) in &a {
        let q = b[id];
        assert!((p[0] - q[0]).hypot(p[1] - q[1]) < 1e-9, "robot {id} moved");
    }
}

/// Checks the stall event after tick `from`; returns its tick.
fn check_stall(st: &StationHandle, dir: &Path, policy: &str, from: u64) -> u64 {
    advance_ticks_until(st, "camera_stall event", Duration::from_secs(10), || {
        event(dir, "camera_stall", from).is_some()
    });
    let e = event(dir, "camera_stall", from).unwrap();
    let d = &e["detail"];
    let waited = d["waited_ms"].as_f64().unwrap();
    // detected in the period the clock passes the 250 ms timeout, not later
    assert!((250.0..300.0).contains(&waited), "{e}");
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

/// Advances the clock until the `camera_recovered` event after tick `from`; the event.
fn recovered(st: &StationHandle, dir: &Path, from: u64) -> Value {
    advance_ticks_until(
        st,
        "camera_recovered event",
        Duration::from_secs(10),
        || event(dir, "camera_recovered", from).is_some(),
    );
    event(dir, "camera_recovered", from).unwrap()
}

fn finish(st: StationHandle) {
    st.call(StopTrial::live("test")).unwrap().unwrap();
    st.shutdown();
}

#[test]
fn stop_and_pause_stops_the_robots_and_holds_the_trial_until_frames_return() {
    let st = station("stop_and_pause");
    let tmp = tempfile::tempdir().unwrap();
    let dir: PathBuf = tmp.path().join("t");
    running(&st, &dir);
    let from = block(&st);
    let stall_tick = check_stall(&st, &dir, "stop_and_pause", from);
    let s = status(&st);
    assert!(s.camera_stalled && s.camera_stalls >= 1, "{s:?}");
    // paused: the held tick is the stalled one and no tick completes
    assert_robots_still(&st);
    let held = status(&st).tick;
    assert_eq!(held, stall_tick);
    let until = st.clock().now() + Duration::from_millis(300);
    advance_ticks_until(&st, "300 ms more", Duration::from_secs(10), || {
        assert_eq!(status(&st).tick, held, "the trial does not advance");
        st.clock().now() >= until
    });
    assert!(event(&dir, "camera_recovered", from).is_none());

    st.world.set_camera_blocked(false);
    let e = recovered(&st, &dir, from);
    assert_eq!(e["tick"].as_u64().unwrap(), stall_tick, "{e}");
    assert!(e["detail"]["stalled_ms"].as_f64().unwrap() >= 700.0, "{e}");
    advance_ticks_until(&st, "ticks again", Duration::from_secs(10), || {
        status(&st).tick > held + 5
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
    let stall_tick = check_stall(&st, &dir, "continue_virtual", from);
    // the virtual agents go on at the tick rate while the robots stand still
    let t1 = status(&st).tick;
    assert_robots_still(&st);
    advance_ticks_until(
        &st,
        "ticks during the stall",
        Duration::from_secs(10),
        || status(&st).tick > t1 + 5,
    );
    assert!(status(&st).camera_stalled);
    let lost: Vec<Value> = events(&dir)
        .into_iter()
        .filter(|e| e["event"] == "robot_lost" && e["tick"].as_u64() >= Some(stall_tick))
        .collect();
    assert_eq!(lost.len(), 2, "both robots leave the swarm: {lost:?}");

    st.world.set_camera_blocked(false);
    let e = recovered(&st, &dir, from);
    let rec_tick = e["tick"].as_u64().unwrap();
    assert!(rec_tick > stall_tick + 5, "{e}");
    advance_ticks_until(&st, "robots back", Duration::from_secs(10), || {
        let found = events(&dir)
            .iter()
            .filter(|e| e["event"] == "robot_found" && e["tick"].as_u64() >= Some(rec_tick))
            .count();
        found == 2 && command_ticks(&dir).iter().any(|t| *t > rec_tick + 2)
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
