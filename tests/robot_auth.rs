//! Robot authentication and admission over real loopback TCP: robots with the right key run, a
//! wrong key is refused with `auth_failed` at the hello, every robot's key is derived from the
//! station's (generated or configured) master secret for its id alone, robot 3's key is refused
//! for id 4, simulated robots and `robot-sim` hold only their own key (`swarmlab link key`), a
//! replayed hello is refused, a full unproven budget evicts its oldest holder, and addresses with
//! many failed handshakes cannot keep an authenticating robot out.

mod common;

use std::net::SocketAddr;
use std::time::Duration;

use common::link::{key, Handshake, RawRobot};
use swarmlab::station::sim_robot::SimOptions;
use swarmlab::station::trial::Lifecycle;
use swarmlab::station::StationHandle;
use swarmlab_protocol::codec::std_json::from_line;
use swarmlab_protocol::{StationToRobot, NONCE_BYTES};

const SECRET: &str = "fleet-secret-for-tests";

/// Says hello as `id` proving `secret` (a robot with that key, right or wrong); returns the
/// station's answer line.
fn hello_with(addr: SocketAddr, id: u16, secret: &str) -> String {
    let nr: [u8; NONCE_BYTES] = rand::random();
    let mut r = common::raw(addr, common::link::keyed_hello(id, &nr, secret).as_bytes());
    common::line(&mut r)
}

fn refused(l: &str, reason: &str) -> bool {
    matches!(
        from_line::<StationToRobot>(l.trim_end()),
        Ok(StationToRobot::Reject(_))
    ) && l.contains(reason)
}

/// A station without simulated robots, its master secret generated under a temporary root.
fn default_station(extra: &[&str]) -> (StationHandle, tempfile::TempDir) {
    let data = tempfile::tempdir().unwrap();
    let root = format!("station.data_root={:?}", data.path().display().to_string());
    let mut sets = vec!["station.spawn_sim_robots=false", root.as_str()];
    sets.extend_from_slice(extra);
    (
        StationHandle::start(common::lockstep(10, &sets)).unwrap(),
        data,
    )
}

#[test]
fn robots_with_the_fleet_secret_run_the_trial() {
    let secret = format!("link.fleet_secret=\"{SECRET}\"");
    let cfg = common::lockstep(40, &[&secret]);
    let st = StationHandle::start(cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = st.run_trial(Some(dir.path().join("t"))).unwrap();
    st.shutdown();
    assert_eq!(s.state, Lifecycle::Completed, "{:?}", s.error);
    assert_eq!(s.tick, 40);
    assert_eq!(s.robots.len(), 4);
    for r in &s.robots {
        assert!(
            r.telemetry >= 30,
            "robot {} telemetry {}",
            r.robot_id,
            r.telemetry
        );
    }
}

#[test]
fn right_secret_is_welcomed_and_wrong_secret_refused() {
    let cfg = common::lockstep(
        10,
        &[
            "station.spawn_sim_robots=false",
            &format!("link.fleet_secret=\"{SECRET}\""),
            "link.secrets.2=\"robot-two-own-secret\"",
        ],
    );
    let st = StationHandle::start(cfg).unwrap();
    let _one = RawRobot::connect(st.listen, 1, SECRET).expect("right secret welcomed");
    let l = hello_with(st.listen, 3, "not the secret");
    assert!(refused(&l, "auth_failed"), "{l}");
    // robot 2 has its own secret: the fleet secret is wrong for it
    assert!(matches!(
        RawRobot::connect(st.listen, 2, SECRET),
        Err(Handshake::Refused(l)) if l.contains("auth_failed")
    ));
    let _two = RawRobot::connect(st.listen, 2, "robot-two-own-secret").expect("own secret");
    st.shutdown();
}

#[test]
fn a_station_without_a_configured_secret_derives_keys_from_its_generated_master() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("master");
    let set = format!("link.secret_file={:?}", file.display().to_string());
    let cfg = common::lockstep(10, &["station.spawn_sim_robots=false", &set]);
    let st = StationHandle::start(cfg).unwrap();
    let master = std::fs::read_to_string(&file).unwrap().trim().to_owned();
    let k1 = key(&st, 1);
    assert_eq!(
        k1,
        swarmlab_protocol::keys::robot_key(master.as_bytes(), 1)
            .unwrap()
            .as_str()
    );
    assert_ne!(k1, master, "a robot's key is not the master");
    // a hello without the key is refused at once, one with it challenged
    let l = common::line(&mut common::raw(st.listen, common::hello(1).as_bytes()));
    assert!(refused(&l, "auth_failed"), "{l}");
    let _robot = RawRobot::connect(st.listen, 1, &k1).expect("the derived key works");
    st.shutdown();
    // a second start reuses the master, so the keys stay
    let cfg = common::lockstep(10, &["station.spawn_sim_robots=false", &set]);
    let st = StationHandle::start(cfg).unwrap();
    assert_eq!(key(&st, 1), k1);
    st.shutdown();
}

#[test]
fn robot_3s_key_is_refused_for_id_4() {
    let (st, _data) = default_station(&[]);
    let (k3, k4) = (key(&st, 3), key(&st, 4));
    assert_ne!(k3, k4);
    match RawRobot::connect(st.listen, 4, &k3) {
        Err(Handshake::Refused(l)) => assert!(refused(&l, "auth_failed"), "{l}"),
        Ok(_) => panic!("robot 3's key authenticated robot 4"),
        Err(e) => panic!("{e:?}"),
    }
    let _three = RawRobot::connect(st.listen, 3, &k3).expect("robot 3's key for robot 3");
    let _four = RawRobot::connect(st.listen, 4, &k4).expect("robot 4's key for robot 4");
    st.shutdown();
}

#[test]
fn a_replayed_hello_is_refused() {
    let (st, _data) = default_station(&[]);
    let nr = [0x5a; NONCE_BYTES];
    let hello = common::link::keyed_hello(2, &nr, &key(&st, 2));
    let l = common::line(&mut common::raw(st.listen, hello.as_bytes()));
    assert!(l.contains("\"challenge\""), "{l}");
    // the same line again (recorded from the network): its proof verifies, its nonce is spent
    let l = common::line(&mut common::raw(st.listen, hello.as_bytes()));
    assert!(refused(&l, "auth_failed") && l.contains("replayed"), "{l}");
    st.shutdown();
}

#[test]
fn simulated_robots_and_robot_sim_hold_only_their_own_key() {
    let (st, data) = default_station(&[]);
    let master = std::fs::read_to_string(data.path().join("master_secret")).unwrap();
    let opts = SimOptions::from_config(&st.cfg, 2, st.listen, Default::default(), None);
    assert_eq!(opts.secret, Some(key(&st, 2)));
    assert_ne!(opts.secret.as_deref(), Some(master.trim()));
    // `swarmlab link key` prints the station's key of that robot, nothing else on stdout
    let root = format!("station.data_root={:?}", data.path().display().to_string());
    let link_key = |id: &str| {
        common::bin()
            .args(["link", "key", "--id", id, "--set", &root])
            .output()
            .unwrap()
    };
    let o = link_key("3");
    assert!(o.status.success(), "{}", common::stderr(&o));
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), key(&st, 3));
    let o = link_key("9");
    assert_eq!(o.status.code(), Some(2));
    assert!(
        common::stderr(&o).contains("--id"),
        "{}",
        common::stderr(&o)
    );
    // robot-sim without a key says where to get it, and never reads the master
    let o = common::bin()
        .args(["robot-sim", "--id", "3", "--station"])
        .arg(st.listen.to_string())
        .env("SWARMLAB__STATION__DATA_ROOT", data.path())
        .env_remove("SWARMLAB_ROBOT_KEY")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        common::stderr(&o).contains("link key --id 3"),
        "{}",
        common::stderr(&o)
    );
    // robot-sim with robot 3's key file is welcomed as robot 3
    let file = data.path().join("robot-3.key");
    std::fs::write(&file, key(&st, 3)).unwrap();
    let mut child = common::bin()
        .args(["robot-sim", "--id", "3", "--station"])
        .arg(st.listen.to_string())
        .arg("--key-file")
        .arg(&file)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    let connected = || {
        st.call(swarmlab::station::trial::GetStatus)
            .unwrap()
            .robots
            .iter()
            .any(|r| r.robot_id == 3 && r.connected)
    };
    let mut got_in = connected();
    while !got_in && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
        got_in = connected();
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(got_in, "robot-sim 3 with its own key got in");
    st.shutdown();
}

#[test]
fn a_full_unauthenticated_budget_evicts_its_oldest_holder() {
    let cfg = common::lockstep(
        10,
        &["station.spawn_sim_robots=false", "link.max_connections=2"],
    );
    let st = StationHandle::start(cfg).unwrap();
    let key = key(&st, 1);
    let key2 = common::link::key(&st, 2);
    let key3 = common::link::key(&st, 3);
    // authenticated robots do not use the budget
    let _a = RawRobot::connect(st.listen, 1, &key).unwrap();
    let _b = RawRobot::connect(st.listen, 2, &key2).unwrap();
    // two silent holders fill it; a third connection evicts the oldest. Their connects have
    // returned, so they wait in the listener's accept queue ahead of the third, and the
    // listener admits in that order: no wait is needed between them
    let mut h1 = common::raw(st.listen, b"");
    let _h2 = common::raw(st.listen, b"");
    let _c = RawRobot::connect(st.listen, 3, &key3).expect("a robot always gets in");
    let l = common::line(&mut h1);
    assert!(l.contains("busy"), "the oldest holder is evicted: {l:?}");
    st.shutdown();
}

#[test]
fn failed_handshakes_do_not_lock_out_an_authenticating_robot() {
    let cfg = common::lockstep(
        10,
        &[
            "station.spawn_sim_robots=false",
            "link.connects_per_ip=3",
            "link.rate_window_s=60",
        ],
    );
    let st = StationHandle::start(cfg).unwrap();
    for _ in 0..10 {
        let l = hello_with(st.listen, 1, "wrong");
        assert!(l.contains("auth_failed"), "{l}");
    }
    // 127.0.0.1 is on probation now, yet a robot with its key from it gets in
    let key = key(&st, 1);
    let _r = RawRobot::connect(st.listen, 1, &key).expect("not locked out");
    st.shutdown();
}
