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
use swarmlab::recording;
use swarmlab::station::faults::{Fault, InjectFault};
use swarmlab::station::sim_robot::{spawn_sim_robot, SimOptions, SimRobotHandle};
use swarmlab::station::trial::{
    BeginTrial, GetStatus, Lifecycle, StopTrial, Supervisor, TrialStatus, WaitFinished,
};
use swarmlab::station::{block_on, initial_robot_poses, StationHandle};
use swarmlab_protocol::RobotState;

fn status(trial: &Addr<Supervisor>) -> TrialStatus {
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

/// When a robot's wheels stopped after an instant: at the poll of its core `at` later; the
/// poll before was `before` later (so the robot could not have seen a change any earlier).
#[derive(Debug, Clone, Copy)]
struct Stop {
    at: Duration,
    before: Duration,
}

#[derive(Debug, Default)]
struct CutReport {
    /// Closed links, from the cut.
    closed_stop: Vec<Stop>,
    /// Silent links, from the cut.
    silent_stop: Vec<Stop>,
    /// Silent links, from the robot's last drive command.
    silent_watchdog: Vec<Stop>,
}

/// One robot's run of cuts: wait until it is driven, cut, wait for it to stop and for the
/// station to drop it, restore, again.
fn cut_and_restore(
    id: u16,
    trial: Addr<Supervisor>,
    proxy: &proxy::LinkProxy,
    robot: &SimRobotHandle,
) -> CutReport {
    let slot = usize::from(id - 1);
    let driven = |k: usize| {
        until(
            Duration::from_secs(10),
            &format!("robot {id} driven (cut {k})"),
            || {
                let p = robot.probe();
                let st = status(&trial);
                assert!(
                    matches!(st.state, Lifecycle::Starting | Lifecycle::Running),
                    "{:?}: {:?}",
                    st.state,
                    st.error
                );
                // driven: the station has it back in the swarm (`robot_found` recorded)
                (p.link_running
                    && p.state == RobotState::Running
                    && !p.stopped()
                    && st.robots[slot].connected)
                    .then_some(())
            },
        )
    };
    let mut rep = CutReport::default();
    for k in 0..CUTS_PER_ROBOT {
        driven(k);
        let silent = k % 5 == 4;
        let cut_at = if silent {
            proxy.go_silent()
        } else {
            proxy.cut()
        };
        let p = until(Duration::from_secs(2), &format!("robot {id} stops"), || {
            let p = robot.probe();
            p.stopped().then_some(p)
        });
        let after = |t: Instant| {
            let at = p.since.saturating_duration_since(t);
            Stop {
                at,
                before: at.saturating_sub(p.since_gap),
            }
        };
        if silent {
            rep.silent_watchdog.push(after(p.last_drive.unwrap()));
            rep.silent_stop.push(after(cut_at));
        } else {
            rep.closed_stop.push(after(cut_at));
        }
        // restore only once the station has dropped the robot and a tick has taken its
        // reference virtual (`robot_lost`): on a loaded machine a tick can come late, and a
        // reconnect before it would leave no loss to count
        until(
            Duration::from_secs(3),
            &format!("station drops robot {id}"),
            || {
                let r = &status(&trial).robots[slot];
                (!r.connected && r.losses as usize == k + 1).then_some(())
            },
        );
        proxy.restore();
    }
    driven(CUTS_PER_ROBOT);
    assert_eq!(proxy.accepted(), CUTS_PER_ROBOT as u64 + 1);
    rep
}

#[test]
fn robot_links_cut_and_restored_100_times_during_a_trial() {
    // four robots reconnecting from one address: above the default per-IP rate limit
    let cfg = common::realtime(&[
        "station.spawn_sim_robots=false",
        "link.connects_per_ip=1000",
    ]);
    let st = StationHandle::start(cfg.clone()).unwrap();
    let poses = initial_robot_poses(&cfg);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cuts");
    let mut robots = Vec::new();
    for &id in &cfg.robots.ids {
        let proxy = proxy::LinkProxy::start(st.listen);
        let opts =
            SimOptions::from_config(&cfg, id, proxy.addr(), poses[&id], Some(st.world.clone()));
        robots.push((id, proxy, spawn_sim_robot(opts)));
    }
    st.call(BeginTrial {
        out_dir: Some(out.clone()),
    })
    .unwrap()
    .unwrap();
    let workers: Vec<_> = robots
        .into_iter()
        .map(|(id, proxy, robot)| {
            let trial = st.trial.clone();
            std::thread::spawn(move || {
                let rep = cut_and_restore(id, trial, &proxy, &robot);
                ((id, rep), (proxy, robot))
            })
        })
        .collect();
    let (reports, robots): (BTreeMap<u16, CutReport>, Vec<_>) =
        workers.into_iter().map(|w| w.join().unwrap()).unzip();
    let before_stop = st.call(GetStatus).unwrap();
    assert_eq!(
        before_stop.state,
        Lifecycle::Running,
        "the station stayed up"
    );
    st.call(StopTrial::live("test")).unwrap().unwrap();
    let s = st.call(WaitFinished).unwrap();
    for (_proxy, robot) in robots {
        robot.kill();
    }
    st.shutdown();
    assert_eq!(s.state, Lifecycle::Stopped, "{:?}", s.error);

    let all = |f: fn(&CutReport) -> &Vec<Stop>| -> Vec<Stop> {
        reports
            .values()
            .flat_map(|r| f(r).iter().copied())
            .collect()
    };
    let (closed, silent) = (all(|r| &r.closed_stop), all(|r| &r.silent_stop));
    let watchdog = all(|r| &r.silent_watchdog);
    assert_eq!(closed.len() + silent.len(), 4 * CUTS_PER_ROBOT);
    let max = |v: &[Stop], f: fn(&Stop) -> Duration| v.iter().map(f).max().unwrap_or_default();
    println!(
        "robot stopped after the cut: closed link max {:?}; silent link max {:?} ({:?} after its last command)",
        max(&closed, |s| s.at),
        max(&silent, |s| s.at),
        max(&watchdog, |s| s.at),
    );
    // A closed socket stops the wheels at once; a silent link is left to the firmware
    // watchdog: 250 ms after the last command the wheels stop at the robot's next poll of its
    // core. The poll before the stop must come before that deadline (a loaded host can hold
    // the robot's thread for tens of ms between polls, a robot's own loop would not); 1 ms for
    // the core's millisecond clock.
    let ms = Duration::from_millis;
    assert!(max(&closed, |s| s.at) <= ms(250), "{closed:?}");
    assert!(
        watchdog
            .iter()
            .all(|s| s.at >= ms(249) && s.before <= ms(251)),
        "the watchdog stops the wheels 250 ms after the last command: {watchdog:?}"
    );
    assert!(
        silent.iter().all(|s| s.before <= ms(251)),
        "stopped at the first poll 250 ms after the cut: {silent:?}"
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
    st.call(BeginTrial {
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
    assert_eq!(s.state, Lifecycle::Failed);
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
    // a gain the ranges accept (finite, positive) but the field overflows with; the stability
    // guard, which would refuse it at the start (Kp dt far beyond 2), only watches here
    let st = StationHandle::start(common::lockstep(
        100,
        &["control.kp=1.7e308", "sim.stability=\"watch\""],
    ))
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = st.run_trial(Some(dir.path().join("kp"))).unwrap();
    st.shutdown();
    assert_eq!(s.state, Lifecycle::Failed);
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
    assert_eq!(s.state, Lifecycle::Completed, "{:?}", s.error);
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
        .find(|e| e.path().is_dir()) // the station's master_secret file lives here too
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
