//! Fault injection over real loopback TCP: robot links cut and restored 100 times during a
//! real-time trial, a numeric failure in the controller, the data disk full, the process
//! killed mid-trial.

mod common;
#[path = "common/proxy.rs"]
mod proxy;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use actix::Addr;
use swarmlab::robot_sim::{spawn_sim_robot, SimOptions, SimRobotHandle};
use swarmlab::station::faults::{Fault, InjectFault};
use swarmlab::station::recording;
use swarmlab::station::trial::{
    GetStatus, StartTrial, StopTrial, Trial, TrialState, TrialStatus, WaitFinished,
};
use swarmlab::station::{block_on, initial_robot_poses, StationHandle};
use swarmlab_protocol::RobotState;

fn status(trial: &Addr<Trial>) -> TrialStatus {
    block_on(trial.send(GetStatus)).unwrap()
}

/// Polls `f` every 2 ms until it returns `Some`, at most `limit`.
fn until<T>(limit: Duration, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t0.elapsed() < limit, "timed out after {limit:?}: {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn events(path: &Path) -> Vec<serde_json::Value> {
    recording::read_jsonl(path).unwrap().0
}

fn count(evs: &[serde_json::Value], kind: &str, robot: u16) -> usize {
    evs.iter()
        .filter(|e| e["event"] == kind && e["detail"]["robot"] == robot)
        .count()
}

/// Cuts per robot; every fifth one is silent (sockets open, nothing delivered).
const CUTS_PER_ROBOT: usize = 25;

#[derive(Debug, Default)]
struct CutReport {
    /// Closed links: robot stopped this long after the cut.
    closed_stop: Vec<Duration>,
    /// Silent links: robot stopped this long after the last bytes it received.
    silent_stop: Vec<Duration>,
}

/// One robot's run of cuts: wait until it is driven, cut, wait for it to stop and for the
/// station to drop it, restore, again.
fn cut_and_restore(
    id: u16,
    trial: Addr<Trial>,
    proxy: proxy::LinkProxy,
    robot: SimRobotHandle,
) -> CutReport {
    let slot = usize::from(id - 1);
    let mut rep = CutReport::default();
    for k in 0..CUTS_PER_ROBOT {
        until(Duration::from_secs(10), &format!("robot {id} driven again (cut {k})"), || {
            let p = robot.probe();
            let st = status(&trial);
            assert_eq!(st.state, TrialState::Running, "{:?}", st.error);
            (p.link_running && p.state == RobotState::Running && !p.stopped()
                && st.robots[slot].connected)
                .then_some(())
        });
        let silent = k % 5 == 4;
        let cut_at = if silent { proxy.go_silent() } else { proxy.cut() };
        let stopped_at = until(Duration::from_secs(2), &format!("robot {id} stops"), || {
            let p = robot.probe();
            p.stopped().then_some(p.since)
        });
        if silent {
            let last = proxy.last_to_robot().unwrap().min(cut_at);
            rep.silent_stop
                .push(stopped_at.saturating_duration_since(last));
        } else {
            rep.closed_stop
                .push(stopped_at.saturating_duration_since(cut_at));
        }
        until(Duration::from_secs(3), &format!("station drops robot {id}"), || {
            (!status(&trial).robots[slot].connected).then_some(())
        });
        proxy.restore();
    }
    robot.kill();
    rep
}

#[test]
fn robot_links_cut_and_restored_100_times_during_a_trial() {
    let cfg = common::realtime(&["station.spawn_sim_robots=false"]);
    let st = StationHandle::start(cfg.clone()).unwrap();
    let poses = initial_robot_poses(&cfg);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cuts");
    let mut robots = Vec::new();
    for &id in &cfg.robots.ids {
        let proxy = proxy::LinkProxy::start(st.listen);
        let opts = SimOptions::from_config(&cfg, id, proxy.addr(), poses[&id], Some(st.world.clone()));
        robots.push((id, proxy, spawn_sim_robot(opts)));
    }
    st.call(StartTrial {
        out_dir: Some(out.clone()),
    })
    .unwrap()
    .unwrap();
    let workers: Vec<_> = robots
        .into_iter()
        .map(|(id, proxy, robot)| {
            let trial = st.trial.clone();
            std::thread::spawn(move || (id, cut_and_restore(id, trial, proxy, robot)))
        })
        .collect();
    let reports: BTreeMap<u16, CutReport> =
        workers.into_iter().map(|w| w.join().unwrap()).collect();
    let before_stop = st.call(GetStatus).unwrap();
    assert_eq!(before_stop.state, TrialState::Running, "the station stayed up");
    st.call(StopTrial).unwrap();
    let s = st.call(WaitFinished).unwrap();
    st.shutdown();
    assert_eq!(s.state, TrialState::Stopped, "{:?}", s.error);

    let all = |f: fn(&CutReport) -> &Vec<Duration>| -> Vec<Duration> {
        reports.values().flat_map(|r| f(r).iter().copied()).collect()
    };
    let (closed, silent) = (all(|r| &r.closed_stop), all(|r| &r.silent_stop));
    assert_eq!(closed.len() + silent.len(), 4 * CUTS_PER_ROBOT);
    let max = |v: &[Duration]| v.iter().max().copied().unwrap_or_default();
    println!(
        "robot stopped after a closed link: max {:?}; after a silent link (from its last command): max {:?}",
        max(&closed),
        max(&silent)
    );
    // the firmware watchdog stops the wheels 250 ms after the last command; the simulated
    // robot polls its core every 2 ms
    assert!(max(&closed) <= Duration::from_millis(250), "{closed:?}");
    assert!(
        max(&silent) <= Duration::from_millis(250 + 10),
        "{silent:?}"
    );
    assert!(
        silent.iter().all(|d| *d >= Duration::from_millis(240)),
        "a silent link is only noticed by the watchdog: {silent:?}"
    );

    // every cut: the reference went virtual and came back, in the recording and the summary
    let evs = events(&out.join("events.jsonl"));
    let links = events(&out.join("links.jsonl"));
    let summary = common::read_json(&out.join("summary.json"));
    for (i, &id) in cfg.robots.ids.iter().enumerate() {
        let n = CUTS_PER_ROBOT;
        assert_eq!(count(&evs, "robot_lost", id), n, "robot {id} lost");
        assert_eq!(count(&evs, "robot_found", id), n, "robot {id} found");
        assert_eq!(count(&links, "robot_disconnected", id), n, "robot {id}");
        let r = &summary["robots"][i];
        assert_eq!(r["robot_id"], id);
        assert_eq!(r["losses"], n as u64, "{r}");
        assert_eq!(r["connects"], n as u64 + 1, "{r}");
    }
    // and the recording has every tick
    let c = recording::check(&out).unwrap();
    assert!(c.contiguous(), "{c:?}");
    assert!(c.torn.is_empty(), "{:?}", c.torn);
}

#[test]
fn nan_position_stops_the_robots_and_fails_the_trial() {
    let mut st = StationHandle::start(common::lockstep(100_000, &[])).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("nan");
    st.call(StartTrial {
        out_dir: Some(out.clone()),
    })
    .unwrap()
    .unwrap();
    until(Duration::from_secs(20), "trial running", || {
        (st.call(GetStatus).unwrap().tick > 20).then_some(())
    });
    st.call(InjectFault(Fault::NanRobotPosition { robot: 3 }))
        .unwrap();
    let s = st.call(WaitFinished).unwrap();
    assert_eq!(s.state, TrialState::Failed);
    let err = s.error.clone().unwrap();
    assert!(
        err.contains("non-finite controller input") && err.contains("= NaN"),
        "{err}"
    );
    // every robot is told to stop (not left to its watchdog)
    until(Duration::from_secs(2), "robots stopped", || {
        st.robots
            .values()
            .all(|r| r.probe().state == RobotState::Stopped && r.probe().stopped())
            .then_some(())
    });
    for id in [1, 2, 3, 4] {
        st.kill_robot(id);
    }
    st.shutdown();
    let summary = common::read_json(&out.join("summary.json"));
    assert_eq!(summary["state"], "failed");
    assert_eq!(summary["reason"], "failed");
    assert_eq!(summary["error"], err.as_str());
    let evs = events(&out.join("events.jsonl"));
    let last = evs.last().unwrap();
    assert_eq!(last["event"], "failed");
    assert_eq!(last["detail"]["error"], err.as_str());
    // no command of the failed tick, and none that was not finite
    let cmds = recording::read_csv(&out.join("commands.csv")).unwrap();
    let fail_tick = last["tick"].as_u64().unwrap();
    for r in &cmds.rows {
        assert!(r[0].parse::<u64>().unwrap() < fail_tick, "{r:?}");
        for v in &r[2..7] {
            assert!(v.parse::<f64>().unwrap().is_finite(), "{r:?}");
        }
    }
}

#[test]
fn non_finite_controller_output_fails_the_trial_before_any_command() {
    // a gain the configuration accepts (finite, positive) but the field overflows with
    let st = StationHandle::start(common::lockstep(100, &["control.kp=1.7e308"])).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = st.run_trial(Some(dir.path().join("kp"))).unwrap();
    st.shutdown();
    assert_eq!(s.state, TrialState::Failed);
    let err = s.error.unwrap();
    assert!(err.contains("non-finite controller output"), "{err}");
    let cmds = recording::read_csv(&dir.path().join("kp/commands.csv")).unwrap();
    assert!(cmds.rows.is_empty(), "{:?}", cmds.rows);
}

#[test]
#[cfg(unix)]
fn a_full_disk_is_reported_once_and_the_trial_goes_on() {
    let st = StationHandle::start(common::lockstep(60, &[])).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("full");
    std::fs::create_dir_all(&out).unwrap();
    for f in [
        "metrics.csv",
        "positions.csv",
        "commands.csv",
        "timings.csv",
        "telemetry.csv",
        "links.jsonl",
    ] {
        // every write to these answers ENOSPC, as on a full disk
        std::os::unix::fs::symlink("/dev/full", out.join(f)).unwrap();
    }
    let s = st.run_trial(Some(out.clone())).unwrap();
    st.shutdown();
    assert_eq!(s.state, TrialState::Stopped, "{:?}", s.error);
    assert_eq!(s.tick, 60, "the trial ran to its end");
    let e = s.recording_error.unwrap();
    assert!(e.contains("No space left on device"), "{e}");
    let summary = common::read_json(&out.join("summary.json"));
    assert_eq!(summary["recording_error"], e.as_str());
    let evs = events(&out.join("events.jsonl"));
    let failed: Vec<_> = evs
        .iter()
        .filter(|e| e["event"] == "recording_failed")
        .collect();
    assert_eq!(failed.len(), 1, "reported once: {evs:?}");
    assert_eq!(failed[0]["tick"], 0);
}

#[test]
#[cfg(unix)]
fn killed_mid_trial_leaves_a_readable_recording() {
    let dir = tempfile::tempdir().unwrap();
    let addr = format!("127.0.0.1:{}", common::free_port());
    let mut child = common::bin()
        .args([
            "serve",
            "--bind",
            &addr,
            "--set",
            "station.listen=\"127.0.0.1:0\"",
            "--set",
            "grid.mesh=64",
        ])
        .current_dir(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let tick = until(Duration::from_secs(30), "trial past tick 60", || {
        let v = common::http_get_json(&addr, "/api/v1/status")?;
        let t = v["tick"].as_u64()?;
        (v["state"] == "running" && t > 60).then_some(t)
    });
    child.kill().unwrap(); // SIGKILL
    let _ = child.wait();
    let rec = std::fs::read_dir(dir.path().join("data/trials"))
        .unwrap()
        .flatten()
        .next()
        .unwrap()
        .path();
    let c = recording::check(&rec).unwrap();
    assert!(c.summary.is_none(), "killed: no summary");
    assert!(c.contiguous(), "{c:?}");
    assert!(c.metrics.ticks > tick.saturating_sub(5), "{c:?} vs {tick}");
    // the CLI check reads it the same way
    let o = common::bin()
        .args(["trial", "check", rec.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", common::stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["metrics"]["ticks"], c.metrics.ticks);
}
