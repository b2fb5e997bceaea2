//! The pose stream over real loopback TCP: a publisher's poses reach the world and leave it
//! with the stream; wrong keys, unknown ids, a station with its own robots and bad lines are
//! refused; a real camera takes no streams.

use std::time::{Duration, Instant};

use super::publisher::PosePublisher;
use super::server::PoseServer;
use super::*;
use crate::config::Config;
use crate::robotics::Pose;
use crate::station::camera::{SimWorld, TruePose};

const SECRET: &str = "pose-stream-test-secret";

fn config(extra: &[&str]) -> Config {
    let mut sets: Vec<String> = vec![
        "robots.ids=[1,2]".into(),
        "station.listen=\"127.0.0.1:0\"".into(),
        "station.spawn_sim_robots=false".into(),
        format!("link.fleet_secret={SECRET:?}"),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    Config::from_layers(None, &sets).unwrap()
}

fn start(cfg: &Config) -> (PoseServer, SimWorld) {
    let world = SimWorld::default();
    let server = PoseServer::start(cfg, world.clone()).unwrap().unwrap();
    (server, world)
}

fn until(what: &str, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < Duration::from_secs(5), "timed out: {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn next_line(lines: &mut Lines) -> Option<String> {
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        match lines.next() {
            Ok(Read::Line(l)) => return Some(l),
            Ok(Read::Pending) => {}
            _ => return None,
        }
    }
    None
}

/// A raw publisher up to the station's answer to its hello.
fn hello(addr: std::net::SocketAddr, id: u16) -> (TcpStream, Lines, [u8; 16], String) {
    let s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
    let mut lines = Lines::new(s.try_clone().unwrap());
    let nonce = [7u8; 16];
    let hex: swarmlab_protocol::NonceHex = swarmlab_protocol::auth::encode_hex(&nonce);
    let msg = PublisherLine::PoseHello {
        version: VERSION,
        robot_id: id,
        nonce: hex.to_string(),
    };
    write_line(&s, &msg, None).unwrap();
    let answer = next_line(&mut lines).unwrap();
    (s, lines, nonce, answer)
}

/// The challenge in the station's answer.
fn challenge(answer: &str) -> swarmlab_protocol::Challenge {
    let Ok(StationLine::Challenge { nonce, proof }) = serde_json::from_str(answer) else {
        panic!("not a challenge: {answer}")
    };
    swarmlab_protocol::Challenge {
        nonce: swarmlab_protocol::bounded(&nonce),
        proof: swarmlab_protocol::bounded(&proof),
    }
}

fn refusal(line: &str) -> String {
    match serde_json::from_str(line) {
        Ok(StationLine::Refused { reason }) => reason,
        other => panic!("not a refusal: {line} ({other:?})"),
    }
}

#[test]
fn the_stream_key_is_per_robot_and_not_the_link_key() {
    let a = stream_key(b"k", 1);
    assert_eq!(a, stream_key(b"k", 1));
    assert_ne!(a, stream_key(b"k", 2));
    assert_ne!(a, stream_key(b"other", 1));
    assert_ne!(&a[..1], b"k");
}

#[test]
fn published_poses_reach_the_world_and_leave_with_the_stream() {
    let (server, world) = start(&config(&[]));
    let publisher = PosePublisher::start(server.addr(), 2, SECRET);
    let p = TruePose {
        pose: Pose {
            x: 0.25,
            y: -0.5,
            theta: 1.0,
        },
        applied_seq: 7,
    };
    publisher.publish(p);
    until("the pose arrives", || world.get(2) == Some(p));
    assert_eq!(publisher.role(), Some(PoseRole::Truth));
    assert!(world.streamed().contains_key(&2));
    // a newer pose replaces it
    let q = TruePose {
        applied_seq: 8,
        ..p
    };
    publisher.publish(q);
    until("the next pose arrives", || world.get(2) == Some(q));
    drop(publisher);
    until("the robot leaves the world", || world.get(2).is_none());
    server.stop();
}

#[test]
fn wrong_keys_unknown_ids_and_a_station_with_its_own_robots_are_refused() {
    let (server, world) = start(&config(&[]));
    // the station's proof does not verify under another key; a made-up answer is refused
    let (s, mut lines, nonce, answer) = hello(server.addr(), 1);
    let ch = challenge(&answer);
    let wrong = stream_key(b"not the secret", 1);
    assert!(swarmlab_protocol::auth::answer_challenge(&wrong, &ch, &nonce, 1).is_err());
    // the link key itself is not the stream key either
    assert!(
        swarmlab_protocol::auth::answer_challenge(SECRET.as_bytes(), &ch, &nonce, 1).is_err(),
        "the link key does not answer the pose stream's challenge"
    );
    let mac = PublisherLine::Auth {
        mac: "00".repeat(32),
    };
    write_line(&s, &mac, None).unwrap();
    let reason = refusal(&next_line(&mut lines).unwrap());
    assert!(reason.contains("authentication failed"), "{reason}");
    // unknown id
    let (_s, _, _, answer) = hello(server.addr(), 9);
    assert!(refusal(&answer).contains("robots.ids"), "{answer}");
    assert!(world.snapshot().is_empty());
    server.stop();
    // a station that simulates its robots itself takes no truth streams
    let (server, _) = start(&config(&["station.spawn_sim_robots=true"]));
    let (_s, _, _, answer) = hello(server.addr(), 1);
    assert!(refusal(&answer).contains("spawn_sim_robots"), "{answer}");
    server.stop();
}

#[test]
fn bad_lines_close_an_authenticated_stream() {
    let (server, world) = start(&config(&[]));
    let (s, mut lines, nonce, answer) = hello(server.addr(), 1);
    let ch = challenge(&answer);
    let key = stream_key(SECRET.as_bytes(), 1);
    let (auth, mut session) =
        swarmlab_protocol::auth::answer_challenge(&key, &ch, &nonce, 1).unwrap();
    let reply = PublisherLine::Auth {
        mac: auth.mac.to_string(),
    };
    write_line(&s, &reply, None).unwrap();
    let welcome = next_line(&mut lines).unwrap();
    let payload = session.open(&welcome).unwrap();
    assert!(payload.contains("welcome"), "{payload}");
    // an unsealed pose is not taken
    let pose = PublisherLine::Pose {
        x_m: 0.1,
        y_m: 0.1,
        theta: 0.0,
        applied_seq: None,
    };
    write_line(&s, &pose, None).unwrap();
    // a sealed, implausible one neither; a sealed plausible one is
    let far = PublisherLine::Pose {
        x_m: f64::MAX,
        y_m: 0.1,
        theta: 0.0,
        applied_seq: None,
    };
    write_line(&s, &far, Some(&mut session)).unwrap();
    write_line(&s, &pose, Some(&mut session)).unwrap();
    until("the sealed pose arrives", || world.get(1).is_some());
    assert_eq!(world.get(1).unwrap().applied_seq, u32::MAX);
    for _ in 0..=BAD_LINE_BUDGET {
        let _ = write_line(&s, &pose, None);
    }
    assert_eq!(
        next_line(&mut lines),
        None,
        "closed after too many bad lines"
    );
    until("the robot leaves the world", || world.get(1).is_none());
    server.stop();
}

#[test]
fn a_real_camera_takes_no_pose_streams() {
    let cfg = config(&["camera.source=\"device\""]);
    assert!(PoseServer::start(&cfg, SimWorld::default())
        .unwrap()
        .is_none());
    let e = Config::from_layers(
        None,
        &[
            "camera.source=\"file\"".into(),
            "camera.path=\"v.mp4\"".into(),
            "camera.pose_listen=\"127.0.0.1:0\"".into(),
        ],
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("camera.pose_listen") && e.contains("real"),
        "{e}"
    );
    // unset, it follows the robot port
    let c = config(&["station.listen=\"0.0.0.0:7400\""]);
    assert_eq!(
        crate::config::pose_listen(&c).unwrap().as_deref(),
        Some("0.0.0.0:7401")
    );
}
