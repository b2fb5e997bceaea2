//! Robot authentication and admission over real loopback TCP: robots with the right secret run,
//! a wrong secret is refused with `auth_failed`, a station without a configured secret still
//! challenges (with its generated one), a full unauthenticated budget evicts its oldest holder,
//! and addresses with many failed handshakes cannot keep an authenticating robot out.

mod common;

use std::io::Write;
use std::net::SocketAddr;
use std::time::Duration;

use common::link::{secret, Handshake, RawRobot};
use swarmlab::station::trial::Lifecycle;
use swarmlab::station::StationHandle;
use swarmlab_protocol::codec::std_json::{from_line, to_line};
use swarmlab_protocol::{auth, secure, Auth, RobotToStation, StationToRobot, NONCE_BYTES};

const SECRET: &str = "fleet-secret-for-tests";

/// Says hello as `id` and answers the challenge with `secret` without checking the station's
/// proof (a robot with the wrong secret); returns the station's verdict line.
fn answer_with(addr: SocketAddr, id: u16, secret: &str) -> String {
    let nr = [0x33; NONCE_BYTES];
    let mut r = common::raw(addr, common::link::hello_line(id, &nr).as_bytes());
    let l = common::line(&mut r);
    let challenge = match from_line::<StationToRobot>(l.trim_end()) {
        Ok(StationToRobot::Challenge(c)) => c,
        other => panic!("expected a challenge, got {other:?} from {l:?}"),
    };
    let ns = auth::decode_nonce(&challenge.nonce).unwrap();
    let mac = secure::robot_proof(secret.as_bytes(), &ns, &nr, id).unwrap();
    let line = to_line(&RobotToStation::Auth(Auth {
        mac: auth::encode_hex(&mac),
    }))
    .unwrap();
    r.get_mut().write_all(line.as_bytes()).unwrap();
    common::line(&mut r)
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
    let l = answer_with(st.listen, 3, "not the secret");
    assert!(l.contains("\"reject\"") && l.contains("auth_failed"), "{l}");
    // robot 2 has its own secret: the fleet secret is wrong for it, and the station's proof
    // (made with robot 2's secret) does not verify for a robot holding the fleet secret
    assert!(matches!(
        RawRobot::connect(st.listen, 2, SECRET),
        Err(Handshake::BadProof)
    ));
    let l = answer_with(st.listen, 2, SECRET);
    assert!(l.contains("auth_failed"), "{l}");
    let _two = RawRobot::connect(st.listen, 2, "robot-two-own-secret").expect("own secret");
    st.shutdown();
}

#[test]
fn a_station_without_a_configured_secret_still_challenges() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("secret");
    let set = format!("link.secret_file={:?}", file.display().to_string());
    let cfg = common::lockstep(10, &["station.spawn_sim_robots=false", &set]);
    let st = StationHandle::start(cfg).unwrap();
    let mut r = common::raw(st.listen, common::hello(1).as_bytes());
    let l = common::line(&mut r);
    assert!(l.contains("\"challenge\""), "{l}");
    let key = secret(&st);
    assert_eq!(std::fs::read_to_string(&file).unwrap().trim(), key);
    let _robot = RawRobot::connect(st.listen, 1, &key).expect("the generated secret works");
    st.shutdown();
    // a second start reuses it
    let cfg = common::lockstep(10, &["station.spawn_sim_robots=false", &set]);
    let st = StationHandle::start(cfg).unwrap();
    assert_eq!(secret(&st), key);
    st.shutdown();
}

#[test]
fn a_full_unauthenticated_budget_evicts_its_oldest_holder() {
    let cfg = common::lockstep(
        10,
        &["station.spawn_sim_robots=false", "link.max_connections=2"],
    );
    let st = StationHandle::start(cfg).unwrap();
    let key = secret(&st);
    // authenticated robots do not use the budget
    let _a = RawRobot::connect(st.listen, 1, &key).unwrap();
    let _b = RawRobot::connect(st.listen, 2, &key).unwrap();
    // two silent holders fill it; a third connection evicts the oldest
    let mut h1 = common::raw(st.listen, b"");
    let _h2 = common::raw(st.listen, b"");
    std::thread::sleep(Duration::from_millis(100));
    let _c = RawRobot::connect(st.listen, 3, &key).expect("a robot always gets in");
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
        let l = answer_with(st.listen, 1, "wrong");
        assert!(l.contains("auth_failed"), "{l}");
    }
    // 127.0.0.1 is on probation now, yet a robot with the secret from it gets in
    let key = secret(&st);
    let _r = RawRobot::connect(st.listen, 1, &key).expect("not locked out");
    st.shutdown();
}
