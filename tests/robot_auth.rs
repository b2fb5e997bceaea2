//! Robot authentication and admission over real loopback TCP: robots with the right secret run,
//! a wrong secret is refused with `auth_failed`, too many connections and too fast reconnects
//! are refused.

mod common;

use std::io::{BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use swarmlab::station::trial::TrialState;
use swarmlab::station::StationHandle;
use swarmlab_protocol::codec::std_json::{from_line, to_line};
use swarmlab_protocol::{auth, RobotToStation, StationToRobot};

const SECRET: &str = "fleet-secret-for-tests";

/// Says hello as `id` and answers the challenge with `secret`; returns the station's verdict.
fn handshake(addr: SocketAddr, id: u16, secret: &str) -> (StationToRobot, BufReader<TcpStream>) {
    let mut r = common::raw(addr, common::hello(id).as_bytes());
    let l = common::line(&mut r);
    let challenge = match from_line::<StationToRobot>(l.trim_end()) {
        Ok(StationToRobot::Challenge(c)) => c,
        other => panic!("expected a challenge, got {other:?} from {l:?}"),
    };
    let answer = auth::answer_challenge(secret.as_bytes(), &challenge, id).unwrap();
    let line = to_line(&RobotToStation::Auth(answer)).unwrap();
    r.get_mut().write_all(line.as_bytes()).unwrap();
    let l = common::line(&mut r);
    let verdict = from_line::<StationToRobot>(l.trim_end())
        .unwrap_or_else(|e| panic!("bad verdict {l:?}: {e:?}"));
    (verdict, r)
}

#[test]
fn robots_with_the_fleet_secret_run_the_trial() {
    let secret = format!("link.fleet_secret=\"{SECRET}\"");
    let cfg = common::lockstep(40, &[&secret]);
    let st = StationHandle::start(cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = st.run_trial(Some(dir.path().join("t"))).unwrap();
    st.shutdown();
    assert_eq!(s.state, TrialState::Stopped, "{:?}", s.error);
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
    let (v, _keep) = handshake(st.listen, 1, SECRET);
    assert!(matches!(v, StationToRobot::Welcome(_)), "{v:?}");
    let (v, _) = handshake(st.listen, 3, "not the secret");
    match v {
        StationToRobot::Reject(r) => {
            assert_eq!(r.reason, swarmlab_protocol::RejectReason::AuthFailed)
        }
        other => panic!("expected reject, got {other:?}"),
    }
    // robot 2 has its own secret: the fleet secret is wrong for it
    let (v, _) = handshake(st.listen, 2, SECRET);
    assert!(matches!(v, StationToRobot::Reject(_)), "{v:?}");
    let (v, _keep2) = handshake(st.listen, 2, "robot-two-own-secret");
    assert!(matches!(v, StationToRobot::Welcome(_)), "{v:?}");
    // an answer for another robot id does not work either (the id is in the MAC)
    let mut r = common::raw(st.listen, common::hello(4).as_bytes());
    let l = common::line(&mut r);
    let Ok(StationToRobot::Challenge(c)) = from_line::<StationToRobot>(l.trim_end()) else {
        panic!("{l}")
    };
    let answer = auth::answer_challenge(SECRET.as_bytes(), &c, 1).unwrap();
    let line = to_line(&RobotToStation::Auth(answer)).unwrap();
    r.get_mut().write_all(line.as_bytes()).unwrap();
    let l = common::line(&mut r);
    assert!(l.contains("auth_failed"), "{l}");
    st.shutdown();
}

#[test]
fn no_secret_configured_means_no_challenge() {
    let cfg = common::lockstep(10, &["station.spawn_sim_robots=false"]);
    let st = StationHandle::start(cfg).unwrap();
    let mut r = common::raw(st.listen, common::hello(1).as_bytes());
    let l = common::line(&mut r);
    assert!(l.contains("\"welcome\""), "{l}");
    st.shutdown();
}

/// True if the station closed the connection without a word.
fn refused(addr: SocketAddr) -> bool {
    let mut r = common::raw(addr, common::hello(1).as_bytes());
    r.get_ref()
        .set_read_timeout(Some(Duration::from_millis(1500)))
        .unwrap();
    common::line(&mut r).is_empty()
}

#[test]
fn too_many_connections_are_refused() {
    let cfg = common::lockstep(
        10,
        &[
            "station.spawn_sim_robots=false",
            "link.max_connections=2",
            "link.connects_per_ip=100",
        ],
    );
    let st = StationHandle::start(cfg).unwrap();
    let mut a = common::raw(st.listen, common::hello(1).as_bytes());
    assert!(common::line(&mut a).contains("welcome"));
    let mut b = common::raw(st.listen, common::hello(2).as_bytes());
    assert!(common::line(&mut b).contains("welcome"));
    assert!(refused(st.listen), "a third connection must be refused");
    drop(a);
    std::thread::sleep(Duration::from_millis(300));
    let mut c = common::raw(st.listen, common::hello(3).as_bytes());
    assert!(
        common::line(&mut c).contains("welcome"),
        "a freed slot is reused"
    );
    st.shutdown();
}

#[test]
fn reconnecting_too_fast_is_rate_limited() {
    let cfg = common::lockstep(
        10,
        &[
            "station.spawn_sim_robots=false",
            "link.connects_per_ip=3",
            "link.rate_window_s=60",
        ],
    );
    let st = StationHandle::start(cfg).unwrap();
    for _ in 0..3 {
        let mut r = common::raw(st.listen, common::hello(1).as_bytes());
        assert!(common::line(&mut r).contains("welcome"));
    }
    assert!(
        refused(st.listen),
        "the fourth connection within the window"
    );
    st.shutdown();
}
