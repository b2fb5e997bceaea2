//! The robot link under attack, over real loopback TCP with raw sockets: a takeover attempt on
//! a default station, refused peers that never close, unauthenticated holders against a
//! restarting robot, injected and replayed lines after the handshake, a bad line counted once,
//! a burst of lines, implausible hellos and telemetry. The floods against a restarting
//! `robot-sim` are in link_flood.rs.

mod common;

use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::eventually as wait_for;
use common::link::{conn_of, key, open_fds, serial, Handshake, RawRobot};
use swarmlab::station::metrics::GetMetrics;
use swarmlab::station::time::Clock;
use swarmlab::station::trial::{BeginTrial, GetStatus, Lifecycle};
use swarmlab::station::StationHandle;
use swarmlab_protocol::{
    Pong, RejectReason, RobotState, RobotToStation, StationToRobot, Telemetry,
};

fn telemetry(ack: u32) -> RobotToStation {
    RobotToStation::Telemetry(Telemetry {
        ack_seq: ack,
        ack_epoch: 0,
        t_ms: 1,
        wheel_speed_rad_s: [0.0, 0.0],
        battery_v: 4.9,
        link_quality: 100,
        state: RobotState::Idle,
        rx_errors: 0,
    })
}

/// A loopback address other than 127.0.0.1 (the whole 127/8 is local on Linux).
fn loopback(i: u8) -> IpAddr {
    IpAddr::V4(Ipv4Addr::new(127, 0, 1, i))
}

fn connect_from(src: IpAddr, to: SocketAddr) -> std::io::Result<TcpStream> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let s = tokio::net::TcpSocket::new_v4()?;
        s.bind(SocketAddr::new(src, 0))?;
        let s = s.connect(to).await?;
        s.into_std()
    })
    .and_then(|s| {
        s.set_nonblocking(false)?;
        Ok(s)
    })
}

/// A station without simulated robots and a raw robot `id` connected to it.
fn station_with_robot(id: u16) -> (StationHandle, String, RawRobot) {
    let st =
        StationHandle::start(common::lockstep(10, &["station.spawn_sim_robots=false"])).unwrap();
    let key = key(&st, id);
    let r = RawRobot::connect(st.listen, id, &key).unwrap();
    wait_for("the robot", Duration::from_secs(5), || {
        conn_of(&st, id).is_some()
    });
    (st, key, r)
}

#[test]
fn takeover_is_refused_on_a_default_station() {
    let _serial = serial();
    // default configuration: no secret configured, simulated robots, real time
    let data = tempfile::tempdir().unwrap();
    let root = format!("station.data_root={:?}", data.path().display().to_string());
    let st = StationHandle::start(common::realtime(&[&root])).unwrap();
    assert!(
        data.path().join("master_secret").exists(),
        "a generated master secret"
    );
    wait_for("robot 1", Duration::from_secs(10), || {
        conn_of(&st, 1).is_some()
    });
    st.call(BeginTrial {
        out_dir: Some(data.path().join("t")),
    })
    .unwrap()
    .unwrap();
    wait_for("running", Duration::from_secs(10), || {
        st.call(GetStatus).unwrap().state == Lifecycle::Running
    });
    wait_for("drives", Duration::from_secs(5), || {
        st.robots[&1].probe().last_drive.is_some()
    });
    let conn = conn_of(&st, 1).unwrap();
    let t0 = Instant::now();
    let mut attempts = 0;
    while t0.elapsed() < Duration::from_secs(2) {
        attempts += 1;
        // rotating source addresses, hello as robot 1 with a guessed proof of its key
        let s = connect_from(loopback((attempts % 200 + 2) as u8), st.listen).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let mut w = s.try_clone().unwrap();
        let mut r = std::io::BufReader::new(s);
        let nonce: [u8; swarmlab_protocol::NONCE_BYTES] = rand::random();
        let guess = "ab".repeat(32);
        w.write_all(common::link::hello_with_proof(1, &nonce, &guess).as_bytes())
            .unwrap();
        let l = common::link::read(&mut r);
        assert!(
            l.contains("auth_failed") && !l.contains("challenge") && !l.contains("welcome"),
            "refused at the hello without the key: {l}"
        );
        // the real robot keeps its slot and its drive commands
        assert_eq!(conn_of(&st, 1), Some(conn), "slot taken over");
        let p = st.robots[&1].probe();
        assert!(p.link_running);
        assert!(
            p.last_drive
                .is_some_and(|t| t.elapsed() < Duration::from_millis(500)),
            "robot 1 stopped receiving drives: last {:?} ago, attempt {attempts}",
            p.last_drive.map(|t| t.elapsed())
        );
    }
    let m = st.call(GetMetrics).unwrap();
    assert!(m.rejected_count(RejectReason::AuthFailed) >= attempts);
    st.shutdown();
}

#[test]
fn refused_peers_that_never_close_release_their_fds() {
    let _serial = serial();
    let cfg = common::lockstep(10, &["station.spawn_sim_robots=false"]);
    let st = StationHandle::start_with_clock(cfg, Clock::manual()).unwrap();
    let base = open_fds();
    let mut peers = Vec::new();
    for i in 0..600 {
        let mut s = TcpStream::connect(st.listen).unwrap();
        match i % 3 {
            0 => s.write_all(b"garbage\n").unwrap(),
            1 => s.write_all(common::hello(99).as_bytes()).unwrap(),
            _ => {} // silent: the handshake deadline closes it
        }
        peers.push(s); // never closed, never read
    }
    // the station's clock passes the handshake deadline (a second at each look, for peers
    // still being accepted) until the station holds none of their fds
    let held = || open_fds().saturating_sub(peers.len());
    common::advance_until(
        st.clock(),
        Duration::from_secs(1),
        "the refused peers' fds released",
        Duration::from_secs(20),
        || held() <= base + 30,
    );
    // the station has closed every one of them
    let mut buf = [0u8; 4096];
    for s in &mut peers {
        s.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        while let Ok(n) = s.read(&mut buf) {
            if n == 0 {
                break;
            }
        }
    }
    // every one refused with a counted reason (peers from one address beyond its share of
    // the unauthenticated budget were evicted: busy)
    let m = st.call(GetMetrics).unwrap();
    let counted: u64 = [
        RejectReason::UnknownRobot,
        RejectReason::ProtocolError,
        RejectReason::Timeout,
        RejectReason::Busy,
    ]
    .into_iter()
    .map(|r| m.rejected_count(r))
    .sum();
    assert!(counted >= 600, "refusals counted: {counted}");
    st.shutdown();
}

#[test]
fn unauthenticated_holders_do_not_keep_a_restarting_robot_out() {
    let _serial = serial();
    let mut st = StationHandle::start(common::realtime(&[])).unwrap();
    wait_for("robot 1", Duration::from_secs(10), || {
        conn_of(&st, 1).is_some()
    });
    let stop = Arc::new(AtomicBool::new(false));
    let listen = st.listen;
    let attackers: Vec<_> = (0..64u8)
        .map(|i| {
            let stop = stop.clone();
            std::thread::spawn(move || {
                while !stop.load(Ordering::SeqCst) {
                    let Ok(mut s) = connect_from(loopback(i + 10), listen) else {
                        continue;
                    };
                    // half hold silently until the deadline, half send a bad line every 400 ms
                    let t0 = Instant::now();
                    while !stop.load(Ordering::SeqCst) && t0.elapsed() < Duration::from_secs(3) {
                        if i % 2 == 0 && s.write_all(b"{\"type\":\"nope\"}\n").is_err() {
                            break;
                        }
                        s.set_read_timeout(Some(Duration::from_millis(400)))
                            .unwrap();
                        let mut b = [0u8; 512];
                        if matches!(s.read(&mut b), Ok(0)) {
                            break; // closed by the station: reconnect
                        }
                    }
                }
            })
        })
        .collect();
    // the flood is on: every attacker that sends bad lines has had one refused
    wait_for(
        "the attackers' bad lines refused",
        Duration::from_secs(10),
        || {
            let m = st.call(GetMetrics).unwrap();
            m.rejected_count(RejectReason::ProtocolError) >= 32
        },
    );
    for _ in 0..3 {
        st.kill_robot(1);
        wait_for("robot 1 gone", Duration::from_secs(3), || {
            conn_of(&st, 1).is_none()
        });
        let t0 = Instant::now();
        st.spawn_robot(1);
        wait_for("the restarted robot", Duration::from_secs(3), || {
            st.robots[&1].probe().link_running
        });
        eprintln!("restarted robot in after {:?}", t0.elapsed());
    }
    stop.store(true, Ordering::SeqCst);
    for a in attackers {
        let _ = a.join();
    }
    let m = st.call(GetMetrics).unwrap();
    assert!(
        m.rejected_count(RejectReason::ProtocolError) > 0,
        "bad lines refused"
    );
    st.shutdown();
}

#[test]
fn injected_and_replayed_lines_are_dropped_counted_and_close_past_the_budget() {
    let _serial = serial();
    let (st, _, mut r) = station_with_robot(1);
    let sealed = r.seal(&telemetry(0));
    r.send_raw(sealed.as_bytes()).unwrap();
    // a forged line: right shape, wrong tag
    let forged = "{\"type\":\"telemetry\",\"ack_seq\":4000000000,\"ack_epoch\":0,\"t_ms\":1,\"wheel_speed_rad_s\":[0,0],\"battery_v\":0.123,\"link_quality\":100,\"state\":\"idle\",\"rx_errors\":0}\t99\t0123456789abcdef\n";
    r.send_raw(forged.as_bytes()).unwrap();
    // a replay of the genuine line
    r.send_raw(sealed.as_bytes()).unwrap();
    // an unsealed one
    r.send_raw(b"{\"type\":\"pong\",\"nonce\":1}\n").unwrap();
    let m = st.call(GetMetrics).unwrap();
    wait_for("drops counted", Duration::from_secs(3), || {
        m.link_dropped_count("bad_tag") == 1
            && m.link_dropped_count("replay") == 1
            && m.link_dropped_count("unsealed") == 1
    });
    let s = st.call(GetStatus).unwrap();
    let me = s.robots.iter().find(|x| x.robot_id == 1).unwrap();
    assert_eq!(me.telemetry, 1, "only the genuine line was taken");
    assert!(me.connected, "a few bad lines do not close the link");
    // still a working link: a sealed pong is fine
    r.send(&RobotToStation::Pong(Pong { nonce: 5 }));
    // past the budget the link is closed with a counted reason
    for i in 0..swarmlab_protocol::INTEGRITY_BUDGET {
        let line = format!(
            "{{\"type\":\"pong\",\"nonce\":1}}\t{}\t0000000000000000\n",
            1000 + i
        );
        // the three drops above count against the budget too: the station may close the
        // link before the last of these lines is written
        if r.send_raw(line.as_bytes()).is_err() {
            break;
        }
    }
    let mut rejected = None;
    while let Some(msg) = r.recv() {
        if let StationToRobot::Reject(j) = msg {
            rejected = Some(j.reason);
            break;
        }
    }
    assert_eq!(rejected, Some(RejectReason::Integrity));
    wait_for("counted", Duration::from_secs(2), || {
        m.rejected_count(RejectReason::Integrity) == 1
    });
    st.shutdown();
}

#[test]
fn a_burst_of_1000_lines_is_processed_or_counted() {
    let _serial = serial();
    let (st, _, mut r) = station_with_robot(1);
    let mut burst = String::new();
    for i in 0..1000 {
        burst.push_str(&r.seal(&telemetry(i)));
    }
    r.send_raw(burst.as_bytes()).unwrap();
    let m = st.call(GetMetrics).unwrap();
    let taken = || {
        st.call(GetStatus)
            .unwrap()
            .robots
            .iter()
            .find(|x| x.robot_id == 1)
            .map_or(0, |x| x.telemetry)
    };
    wait_for("1000 lines accounted for", Duration::from_secs(5), || {
        taken() == 1000 || m.rejected_count(RejectReason::Flood) == 1
    });
    assert_eq!(
        taken(),
        1000,
        "the burst fits the budget: every line processed"
    );
    assert_eq!(m.link_dropped_count("tx_full"), 0);
    st.shutdown();
}

#[test]
fn implausible_hello_is_rejected_and_implausible_telemetry_not_taken_as_fact() {
    let _serial = serial();
    let st =
        StationHandle::start(common::lockstep(10, &["station.spawn_sim_robots=false"])).unwrap();
    let key = key(&st, 1);
    for (i, bad) in [
        "\"wheel_radius_m\":-1.0,\"axle_length_m\":0.085,\"max_wheel_speed_rad_s\":14.0",
        "\"wheel_radius_m\":0.028,\"axle_length_m\":3e38,\"max_wheel_speed_rad_s\":14.0",
        "\"wheel_radius_m\":0.028,\"axle_length_m\":0.085,\"max_wheel_speed_rad_s\":0.0",
    ]
    .into_iter()
    .enumerate()
    {
        // a fresh nonce each time: a repeated one would be refused as a replayed hello
        let nonce = [i as u8 + 1; swarmlab_protocol::NONCE_BYTES];
        let proof = swarmlab_protocol::auth::hello_proof(key.as_bytes(), &nonce, 1).unwrap();
        let hex: String = nonce.iter().map(|b| format!("{b:02x}")).collect();
        let hello = format!(
            "{{\"type\":\"hello\",\"robot_id\":1,\"firmware\":\"t\",\"protocol\":{},{bad},\"nonce\":\"{hex}\",\"proof\":\"{proof}\"}}\n",
            swarmlab_protocol::PROTOCOL_VERSION,
        );
        let mut c = common::raw(st.listen, hello.as_bytes());
        let l = common::line(&mut c);
        assert!(l.contains("\"reject\"") && l.contains("implausible"), "{l}");
    }
    let mut r = RawRobot::connect(st.listen, 1, &key).unwrap();
    let mut t = telemetry(0);
    if let RobotToStation::Telemetry(x) = &mut t {
        x.battery_v = 3.4e38;
    }
    r.send(&t);
    let m = st.call(GetMetrics).unwrap();
    wait_for("counted", Duration::from_secs(3), || {
        m.link_dropped_count("implausible") == 1
    });
    let snap = st
        .call(swarmlab::station::trial::api::GetApiSnapshot)
        .unwrap();
    let shown = snap.battery.get(&1).copied();
    assert!(
        shown.is_none_or(|v| !v.is_finite()),
        "implausible battery shown as {shown:?}"
    );
    st.shutdown();
}

#[test]
fn a_wrong_secret_never_displaces_and_a_right_one_replaces_with_a_count() {
    let _serial = serial();
    let (st, key, mut first) = station_with_robot(2);
    let conn = conn_of(&st, 2);
    match RawRobot::connect(st.listen, 2, "not the secret") {
        Err(Handshake::Refused(l)) if l.contains("auth_failed") => {}
        other => panic!(
            "a wrong key must be refused at the hello: {:?}",
            other.err()
        ),
    }
    assert_eq!(conn_of(&st, 2), conn);
    first.send(&telemetry(0));
    let _second = RawRobot::connect(st.listen, 2, &key).unwrap();
    wait_for("replaced", Duration::from_secs(3), || {
        conn_of(&st, 2) != conn
    });
    let mut replaced = None;
    while let Some(m) = first.recv() {
        if let StationToRobot::Reject(j) = m {
            replaced = Some(j.reason);
            break;
        }
    }
    assert_eq!(replaced, Some(RejectReason::Replaced));
    let m = st.call(GetMetrics).unwrap();
    assert_eq!(m.robot_replaced.get(), 1);
    st.shutdown();
}

#[test]
fn a_bad_line_from_an_authenticated_robot_adds_one_to_the_counter() {
    let _serial = serial();
    let (st, _, mut r) = station_with_robot(1);
    let bad_lines = || {
        let m = st.call(GetMetrics).unwrap();
        m.gather()
            .iter()
            .find(|f| f.name() == "swarmlab_protocol_bad_lines_total")
            .map(|f| f.get_metric()[0].get_counter().get_value())
            .expect("the counter is exposed")
    };
    let before = bad_lines();
    // sealed, so it passes the integrity check, but not a message the station knows
    let line = r.seal_payload("{\"type\":\"nope\"}");
    r.send_raw(line.as_bytes()).unwrap();
    wait_for("the trial saw the bad line", Duration::from_secs(3), || {
        st.call(GetStatus).unwrap().rx_errors == 1
    });
    // a good line after it: every handler of the bad one has run
    r.send(&telemetry(0));
    wait_for("the next line", Duration::from_secs(3), || {
        st.call(GetStatus)
            .unwrap()
            .robots
            .iter()
            .any(|x| x.robot_id == 1 && x.telemetry == 1)
    });
    assert_eq!(bad_lines() - before, 1.0);
    st.shutdown();
}
