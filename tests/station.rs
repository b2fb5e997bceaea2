//! Station integration tests over real loopback TCP: robots connect and drive, a robot killed
//! mid-trial and reconnected, unknown ids refused, bad lines counted, lockstep determinism.

mod common;

use std::io::Write;
use std::time::{Duration, Instant};

use swarmlab::station::trial::{BeginTrial, GetStatus, Lifecycle, WaitFinished};
use swarmlab::station::StationHandle;

#[test]
fn robots_connect_and_drive() {
    let cfg = common::lockstep(60, &[]);
    let st = StationHandle::start(cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = st.run_trial(Some(dir.path().join("t"))).unwrap();
    st.shutdown();
    assert_eq!(s.state, Lifecycle::Completed, "{:?}", s.error);
    assert_eq!(s.tick, 60);
    for r in &s.robots {
        assert!(
            r.telemetry >= 50,
            "robot {} telemetry {}",
            r.robot_id,
            r.telemetry
        );
        assert!(r.last_ack >= 55, "robot {} ack {}", r.robot_id, r.last_ack);
    }
    let cmds = std::fs::read_to_string(dir.path().join("t/commands.csv")).unwrap();
    assert!(cmds.lines().count() > 4 * 50);
}

#[test]
fn unknown_id_refused_and_bad_lines_counted() {
    let cfg = common::lockstep(
        10,
        &[
            "station.spawn_sim_robots=false",
            "station.connect_timeout_s=0.1",
        ],
    );
    let st = StationHandle::start(cfg).unwrap();
    let mut r = common::raw(st.listen, common::hello(99).as_bytes());
    let l = common::line(&mut r);
    assert!(
        l.contains("\"reject\"") && l.contains("unknown_robot"),
        "{l}"
    );
    // before authentication a malformed, oversized or wrong-type line ends the connection
    let long = [b'x'; 3000];
    for junk in [&b"not json\n"[..], &b"{\"type\":\"nope\"}\n"[..], &long[..]] {
        let mut r = common::raw(st.listen, junk);
        if junk.len() == 3000 {
            // the station may have refused the oversized line and closed before the newline
            if let Err(e) = r.get_mut().write_all(b"\n") {
                use std::io::ErrorKind::{BrokenPipe, ConnectionReset};
                assert!(matches!(e.kind(), BrokenPipe | ConnectionReset), "{e}");
            }
        }
        let l = common::line(&mut r);
        assert!(l.contains("protocol_error"), "{l}");
    }
    // a robot that authenticates still gets in
    let key = common::link::key(&st, 1);
    let _r = common::link::RawRobot::connect(st.listen, 1, &key).unwrap();
    let s = st.call(GetStatus).unwrap();
    assert_eq!(s.rejected_unknown, 1);
    st.shutdown();
}

#[test]
fn killed_robot_becomes_virtual_and_gets_its_reference_back() {
    let cfg = common::lockstep(100_000, &["station.ack_timeout_ms=50"]);
    let mut st = StationHandle::start(cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    st.call(BeginTrial {
        out_dir: Some(dir.path().join("k")),
    })
    .unwrap()
    .unwrap();
    let wait = |st: &StationHandle, f: &dyn Fn(&swarmlab::station::trial::TrialStatus) -> bool| {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(20) {
            let s = st.call(GetStatus).unwrap();
            if f(&s) {
                return s;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("timed out: {:?}", st.call(GetStatus).unwrap());
    };
    wait(&st, &|s| s.tick > 20);
    st.kill_robot(2);
    let s = wait(&st, &|s| !s.robots[1].connected);
    let at_kill = s.tick;
    wait(&st, &|s| s.tick > at_kill + 10);
    st.spawn_robot(2);
    let s = wait(&st, &|s| {
        s.robots[1].connected && s.robots[1].connects == 2 && s.robots[1].last_ack > 0
    });
    assert_eq!(s.state, Lifecycle::Running);
    wait(&st, &|s| s.tick > 0 && s.robots[1].telemetry > 5);
    st.call(swarmlab::station::trial::StopTrial::live("test"))
        .unwrap()
        .unwrap();
    let s = st.call(WaitFinished).unwrap();
    st.shutdown();
    assert_eq!(s.state, Lifecycle::Stopped);
    let ev = std::fs::read_to_string(dir.path().join("k/events.jsonl")).unwrap();
    assert!(
        ev.contains("\"robot_lost\"") && ev.contains("\"robot_found\""),
        "{ev}"
    );
}

#[test]
fn lockstep_runs_are_byte_identical() {
    let dir = tempfile::tempdir().unwrap();
    for k in 0..2 {
        let st = StationHandle::start(common::lockstep(40, &["camera.drop_prob=0.1"])).unwrap();
        let s = st
            .run_trial(Some(dir.path().join(format!("r{k}"))))
            .unwrap();
        st.shutdown();
        assert_eq!(s.state, Lifecycle::Completed, "{:?}", s.error);
        assert_eq!(s.lockstep_ack_timeouts, 0);
    }
    for f in [
        "config.toml",
        "metrics.csv",
        "positions.csv",
        "commands.csv",
        "events.jsonl",
    ] {
        let a = std::fs::read(dir.path().join("r0").join(f)).unwrap();
        let b = std::fs::read(dir.path().join("r1").join(f)).unwrap();
        assert!(a == b, "{f} differs");
    }
}

/// Robot poses per tick from a recording's `positions.csv` (`kind == "robot"`), metres.
fn robot_positions_by_tick(
    dir: &std::path::Path,
) -> std::collections::BTreeMap<u64, Vec<[f64; 2]>> {
    let text = std::fs::read_to_string(dir.join("positions.csv")).unwrap();
    let mut by_tick = std::collections::BTreeMap::<u64, Vec<[f64; 2]>>::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.get(2) == Some(&"robot") {
            let p = [f[4].parse().unwrap(), f[5].parse().unwrap()];
            by_tick.entry(f[0].parse().unwrap()).or_default().push(p);
        }
    }
    by_tick
}

#[test]
fn safety_keeps_robots_apart_and_inside_the_arena_at_every_tick() {
    // Four robots start 0.3 m from the centre facing it, where the desired density's single
    // mode pulls every reference: only the CBF QP keeps them apart.
    let initial = "robots.initial=[[0.3, 0.0, 3.14159], [-0.3, 0.0, 0.0], \
                   [0.0, 0.3, -1.5708], [0.0, -0.3, 1.5708]]";
    let cfg = common::lockstep(160, &[initial, "camera.noise_m=0.0", "control.kp=20.0"]);
    let (min_d, (hw, hh)) = (
        cfg.safety.min_distance_m,
        (cfg.arena.width_m / 2.0, cfg.arena.height_m / 2.0),
    );
    let st = StationHandle::start(cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = st.run_trial(Some(dir.path().join("s"))).unwrap();
    st.shutdown();
    assert_eq!(s.state, Lifecycle::Completed, "{:?}", s.error);
    let ticks = robot_positions_by_tick(&dir.path().join("s"));
    assert!(ticks.len() >= 150, "only {} ticks recorded", ticks.len());
    let mut closest = f64::INFINITY;
    for (tick, ps) in &ticks {
        assert_eq!(ps.len(), 4, "tick {tick}");
        for (i, p) in ps.iter().enumerate() {
            assert!(
                p[0].abs() <= hw && p[1].abs() <= hh,
                "robot at {p:?} outside the arena at tick {tick}"
            );
            for q in &ps[i + 1..] {
                let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                closest = closest.min(d);
                assert!(
                    d >= min_d,
                    "robots {d} m apart at tick {tick} (limit {min_d})"
                );
            }
        }
    }
    let closest_pair = s.min_robot_distance_m.expect("two robots were tracked");
    assert!(closest_pair >= min_d, "{closest_pair}");
    let tracking = s.mean_tracking_error_m.expect("robots were driven");
    assert!(tracking.is_finite() && tracking > 0.0);
    println!("closest robots over the trial: {closest:.4} m (limit {min_d} m)");
}

#[test]
fn a_second_trial_in_the_same_station_starts_without_safety_stops() {
    use swarmlab::station::trial::api::PrepareTrial;
    let cfg = common::lockstep(40, &[]);
    let st = StationHandle::start(cfg.clone()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = st.run_trial(Some(dir.path().join("first"))).unwrap();
    assert_eq!(s.state, Lifecycle::Completed, "{:?}", s.error);
    st.call(PrepareTrial {
        id: "second".into(),
        cfg: Box::new(cfg),
    })
    .unwrap()
    .unwrap();
    let s = st.run_trial(Some(dir.path().join("second"))).unwrap();
    st.shutdown();
    assert_eq!(s.state, Lifecycle::Completed, "{:?}", s.error);
    assert_eq!(s.safety_stops, 0, "{s:?}");
    let ev = std::fs::read_to_string(dir.path().join("second/events.jsonl")).unwrap();
    assert!(!ev.contains("safety_stop"), "{ev}");
    // the robots were tracked where they are, not predicted far away
    for r in &s.robots {
        let p = r.pose.unwrap();
        assert!(
            p.x.abs() < 1.0 && p.y.abs() < 1.0,
            "robot {} at {p:?}",
            r.robot_id
        );
    }
}
