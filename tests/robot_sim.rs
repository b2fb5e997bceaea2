//! Robots in other processes, observed and steered in closed loop, over real TCP: `swarmlab
//! serve` with `station.spawn_sim_robots=false` and four `swarmlab robot-sim` processes that
//! publish their true poses on the station's pose port. Every robot is commanded in at least
//! 90 % of the ticks and moves at least 0.1 m, final E is within 1.5 points of the in-process
//! trial of the same scenario and seed; a killed robot-sim is lost (its reference goes on as
//! a virtual agent) and, restarted, observed and steered again. A connected robot that
//! publishes no pose is reported (status, event, metric) within the stall timeout and holds
//! the trial under `stop_and_pause` until it is seen. `tests/vision_robot_sim.rs` runs the
//! closed loop on the synthetic camera.

mod common;

use common::procs::*;

#[test]
#[cfg(unix)]
fn robot_sims_are_observed_and_steered_like_in_process_robots() {
    closed_loop(&[]);
}

#[test]
#[cfg(unix)]
fn a_connected_robot_without_a_pose_is_unobserved_and_holds_the_trial() {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let (port, api) = (free_pair(), format!("127.0.0.1:{}", common::free_port()));
    let scenario = common::scenario("monomodal-regulation");
    let sets = ["grid.mesh=64", "sim.duration=1000", "robots.ids=[1,2]"];
    let _station = serve(dir.path(), &api, port, &scenario, &sets);
    wait_for("the API answers", 60, || http_get_ok(&api));
    let _one = robot_sim(dir.path(), 1, port, &[]);
    let _two = robot_sim(dir.path(), 2, port, &["--no-poses"]);
    // robot 2 is connected but nothing shows it to the camera
    let st = wait_for("robot 2 reported unobserved", 30, || {
        let st = status(&api);
        (st["state"] == "running"
            && robot(&st, 2)["connected"] == true
            && robot(&st, 2)["observed"] == false
            && robot(&st, 1)["observed"] == true)
            .then_some(st)
    });
    assert_eq!(robot(&st, 2)["observed"], false, "{st}");
    let rec = only_recording(dir.path());
    let unseen = wait_for("a robot_unobserved event", 10, || {
        events(&rec)
            .into_iter()
            .find(|e| e["event"] == "robot_unobserved" && e["detail"]["robot"] == 2)
    });
    let d = &unseen["detail"];
    // at the first tick past the stall timeout (250 ms of trial time; ticks of 50 ms, of
    // which a loaded machine may skip a few)
    let ms = d["unseen_ms"].as_f64().unwrap();
    assert!((250.0..=450.0).contains(&ms), "{unseen}");
    assert_eq!(d["timeout_ms"], 250);
    assert_eq!(d["policy"], "stop_and_pause");
    assert_eq!(d["robots_stopped"], serde_json::json!([1, 2]), "{unseen}");
    let metrics = wait_for("the metrics", 10, || metrics(&api));
    assert_eq!(
        metric(&metrics, "swarmlab_robot_unobserved_total"),
        Some(1.0),
        "{metrics}"
    );
    assert_eq!(
        metric(&metrics, "swarmlab_robots_unobserved"),
        Some(1.0),
        "{metrics}"
    );
    // stop_and_pause: the trial holds, no robot is commanded
    let held = status(&api)["tick"].as_u64().unwrap();
    std::thread::sleep(std::time::Duration::from_millis(600));
    assert_eq!(
        status(&api)["tick"].as_u64().unwrap(),
        held,
        "the trial holds"
    );
    let after = commands(&rec);
    assert!(
        after.values().flatten().all(|(t, _)| *t <= held),
        "no command while held"
    );
    // robot 2's pose arrives (published from here): observed, the trial goes on
    let poses = std::net::SocketAddr::from(([127, 0, 0, 1], port + 1));
    let publisher =
        swarmlab::station::camera::pose_stream::publisher::PosePublisher::start(poses, 2, SECRET);
    // where robot 2 started (the robot-sim's default)
    let start = swarmlab::station::initial_robot_poses(
        &swarmlab::config::Config::load(None, &["robots.ids=[1,2]".into()]).unwrap(),
    )[&2];
    publisher.publish(swarmlab::station::camera::TruePose {
        pose: start,
        applied_seq: u32::MAX,
    });
    wait_for("robot 2 observed and the trial on", 30, || {
        let st = status(&api);
        (robot(&st, 2)["observed"] == true && st["tick"].as_u64() > Some(held + 20)).then_some(())
    });
    let seen = event_tick(&rec, "robot_observed", 2, 0).expect("robot_observed");
    assert!(seen >= held, "{seen} {held}");
    wait_for("robot 2 commanded again", 30, || {
        commands(&rec)
            .get(&2)
            .is_some_and(|c| c.iter().filter(|(t, _)| *t > seen).count() >= 10)
            .then_some(())
    });
}

fn metrics(addr: &str) -> Option<String> {
    common::http_get(addr, "/metrics").map(|r| r.split("\r\n\r\n").nth(1).unwrap_or("").into())
}

/// The value of an unlabelled sample of `text`.
fn metric(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
}

/// `camera.source = "poses"` (motion capture): the poses a stream publishes are the camera's
/// detections as received, and robot-sims publishing there are steered in closed loop.
#[test]
#[cfg(unix)]
fn with_the_poses_camera_received_poses_are_the_detections() {
    use swarmlab::robotics::Pose;
    use swarmlab::station::camera::pose_stream::publisher::PosePublisher;
    use swarmlab::station::camera::TruePose;
    use swarmlab::station::trial::{BeginTrial, GetStatus, StopTrial};
    let _one = one_at_a_time();
    // a bridge's pose, taken as measured (alpha = 1, beta = 0: the estimate is the detection)
    let dir = tempfile::tempdir().unwrap();
    let secret = format!("link.fleet_secret={SECRET:?}");
    let cfg = common::realtime(&[
        "camera.source=\"poses\"",
        "camera.alpha=1.0",
        "camera.beta=0.0",
        "robots.ids=[1]",
        "robots.initial=[]",
        "station.spawn_sim_robots=false",
        "station.connect_timeout_s=0.1",
        &secret,
    ]);
    let st = swarmlab::station::StationHandle::start(cfg).unwrap();
    let poses = st.poses.as_ref().expect("the pose port").addr();
    let bridge = PosePublisher::start(poses, 1, SECRET);
    let p = TruePose {
        pose: Pose {
            x: 0.31,
            y: -0.27,
            theta: 0.5,
        },
        applied_seq: 0,
    };
    bridge.publish(p);
    st.call(BeginTrial {
        out_dir: Some(dir.path().join("bridge")),
    })
    .unwrap()
    .unwrap();
    let seen = wait_for("the bridge's pose is the robot's", 20, || {
        let s = st.call(GetStatus).unwrap();
        let r = s.robots[0].clone();
        (r.observed && r.pose.is_some()).then_some(r)
    });
    let q = seen.pose.unwrap();
    let d = (q.x - p.pose.x).abs() + (q.y - p.pose.y).abs() + (q.theta - p.pose.theta).abs();
    assert!(d < 1e-12, "{q:?} != {:?}", p.pose);
    assert!(
        !seen.connected,
        "observed without a link: a measurement, not a robot"
    );
    assert_eq!(
        bridge.role(),
        Some(swarmlab::station::camera::pose_stream::PoseRole::Detections)
    );
    st.call(StopTrial::live("test")).unwrap().unwrap();
    drop(bridge);
    st.shutdown();
    // robot-sims publishing to a poses camera are observed and steered
    let (port, api) = (free_pair(), format!("127.0.0.1:{}", common::free_port()));
    let scenario = common::scenario("monomodal-regulation");
    let sets = [
        "grid.mesh=64",
        "sim.duration=3",
        "output.plots=false",
        "robots.ids=[1,2]",
        "camera.source=\"poses\"",
    ];
    let (rec, _station, _sims) = first_trial(dir.path(), &api, port, &scenario, &sets, 2);
    steered(&rec, 2);
}

#[test]
fn robot_sim_help_says_how_it_is_observed_and_bad_flags_are_errors() {
    let o = common::run(&["robot-sim", "--help"]);
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for s in [
        "--poses",
        "--no-poses",
        "pose port",
        "port + 1",
        "docs/deployment.md",
        "key",
    ] {
        assert!(help.contains(s), "robot-sim --help lacks {s:?}:\n{help}");
    }
    let o = common::run(&["robot-sim", "--id", "1", "--station", "127.0.0.1:65535"]);
    assert_eq!(o.status.code(), Some(2), "{}", common::stderr(&o));
    assert!(
        common::stderr(&o).contains("--poses"),
        "{}",
        common::stderr(&o)
    );
    let o = common::run(&[
        "robot-sim",
        "--id",
        "1",
        "--station",
        "nowhere.invalid:7400",
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", common::stderr(&o));
    assert!(
        common::stderr(&o).contains("--station"),
        "{}",
        common::stderr(&o)
    );
}

/// `continue_virtual`: the unobserved robot alone leaves the swarm (stopped, its reference
/// virtual); the trial and the observed robot go on.
#[test]
fn under_continue_virtual_an_unobserved_robot_leaves_the_swarm_and_the_trial_goes_on() {
    use swarmlab::station::sim_robot::{spawn_sim_robot, SimOptions};
    use swarmlab::station::trial::{BeginTrial, GetStatus, StopTrial};
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let secret = format!("link.fleet_secret={SECRET:?}");
    let cfg = common::realtime(&[
        "robots.ids=[1,2]",
        "robots.initial=[]",
        "station.spawn_sim_robots=false",
        "camera.stall_policy=\"continue_virtual\"",
        &secret,
    ]);
    let mut st = swarmlab::station::StationHandle::start(cfg.clone()).unwrap();
    st.spawn_robot(1); // observed: it writes the station's simulated world
    let start = swarmlab::station::initial_robot_poses(&cfg)[&2];
    let unseen = spawn_sim_robot(SimOptions::from_config(&cfg, 2, st.listen, start, None));
    let rec = dir.path().join("trial");
    st.call(BeginTrial {
        out_dir: Some(rec.clone()),
    })
    .unwrap()
    .unwrap();
    let e = wait_for("robot 2 unobserved", 20, || {
        events(&rec)
            .into_iter()
            .find(|e| e["event"] == "robot_unobserved")
    });
    assert_eq!(e["detail"]["robot"], 2, "{e}");
    assert_eq!(e["detail"]["policy"], "continue_virtual", "{e}");
    assert_eq!(e["detail"]["robots_stopped"], serde_json::json!([2]), "{e}");
    let ms = e["detail"]["unseen_ms"].as_f64().unwrap();
    assert!((250.0..=450.0).contains(&ms), "{e}");
    let at = e["tick"].as_u64().unwrap();
    let s = wait_for("the trial goes on", 20, || {
        let s = st.call(GetStatus).unwrap();
        (s.tick > at + 40).then_some(s)
    });
    assert!(
        s.robots[0].observed && !s.robots[1].observed,
        "{:?}",
        s.robots
    );
    assert!(s.robots[1].connected);
    let cmds = commands(&rec);
    assert!(
        cmds[&1].iter().filter(|c| c.0 > at).count() >= 30,
        "robot 1 is steered"
    );
    assert!(
        !cmds.get(&2).is_some_and(|c| c.iter().any(|c| c.0 > at)),
        "robot 2 is not"
    );
    // one count per robot_unobserved event (robot 2 again only if its link dropped meanwhile)
    let metrics = st.call(swarmlab::station::metrics::GetMetrics).unwrap();
    let n = events(&rec)
        .iter()
        .filter(|e| e["event"] == "robot_unobserved")
        .count() as u64;
    assert!(
        n >= 1 && metrics.robots_unobserved.get() == n,
        "{:#?}",
        events(&rec)
    );
    st.call(StopTrial::live("test")).unwrap().unwrap();
    unseen.kill();
    st.shutdown();
}
