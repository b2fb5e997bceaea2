//! A Robot over a real loopback TCP connection against a minimal station: handshake with
//! HMAC challenge, drive commands, telemetry, watchdog stop after silence, reconnect.

use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

use swarmlab_robot_core::hal::{Clock, FixedBattery, NoLed, NoStore};
use swarmlab_robot_core::link::LinkState;
use swarmlab_robot_core::mock::MockPwm;
use swarmlab_robot_core::protocol::codec::std_json::{from_line, to_line};
use swarmlab_robot_core::protocol::*;
use swarmlab_robot_core::std_net::{StdClock, TcpByteStream};
use swarmlab_robot_core::{Hardware, Robot, RobotConfig, Secret};

const SECRET: &[u8] = b"loopback fleet secret";

fn send(s: &mut TcpStream, m: &StationToRobot) {
    s.write_all(to_line(m).unwrap().as_bytes()).unwrap();
}

/// Sends `m` sealed with the station's session.
fn send_sealed(s: &mut TcpStream, session: &mut Session, m: &StationToRobot) {
    let line = to_line(m).unwrap();
    let payload = line.trim_end();
    let trailer = session.seal(payload.as_bytes());
    s.write_all(format!("{payload}{trailer}\n").as_bytes())
        .unwrap();
}

fn recv(r: &mut BufReader<TcpStream>) -> RobotToStation {
    let mut line = String::new();
    r.read_line(&mut line).unwrap();
    from_line(&line).unwrap_or_else(|e| panic!("{e}: {line:?}"))
}

struct StationReport {
    last_drive_at: Instant,
    silence_end: Instant,
    max_ack: u32,
    telemetry: usize,
    reconnected: bool,
}

fn station(listener: TcpListener) -> StationReport {
    let (sock, _) = listener.accept().unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut w = sock.try_clone().unwrap();
    let mut r = BufReader::new(sock);
    let RobotToStation::Hello(hello) = recv(&mut r) else {
        panic!("expected hello")
    };
    assert_eq!(hello.robot_id, 7);
    assert_eq!(hello.protocol, PROTOCOL_VERSION);
    assert!(
        auth::verify_hello(SECRET, &hello).is_some(),
        "the hello proves the key"
    );
    let nonce = [0x5c; NONCE_BYTES];
    let nr = auth::decode_nonce(&hello.nonce).unwrap();
    send(
        &mut w,
        &StationToRobot::Challenge(auth::challenge(SECRET, &nonce, &nr, 7).unwrap()),
    );
    let RobotToStation::Auth(a) = recv(&mut r) else {
        panic!("expected auth")
    };
    let mut session = auth::verify_auth(SECRET, &nonce, &nr, hello.robot_id, &a).unwrap();
    let mut rx_session = session.clone();
    send_sealed(
        &mut w,
        &mut session,
        &StationToRobot::Welcome(Welcome {
            protocol: PROTOCOL_VERSION,
            tick_hz: 20,
        }),
    );

    // telemetry reader
    let reader = thread::spawn(move || {
        let mut acks = Vec::new();
        let mut line = String::new();
        while r.read_line(&mut line).map(|n| n > 0).unwrap_or(false) {
            let opened = rx_session.open(line.trim_end()).map(str::to_owned);
            if let Ok(Ok(RobotToStation::Telemetry(t))) =
                opened.map(|p| from_line::<RobotToStation>(&p))
            {
                acks.push(t.ack_seq);
            }
            line.clear();
        }
        acks
    });

    let mut last_drive_at = Instant::now();
    for seq in 1..=20 {
        let wheels = geometry_drive(0.1, 0.5);
        send_sealed(
            &mut w,
            &mut session,
            &StationToRobot::Drive(Drive {
                epoch: 0,
                seq,
                v_m_s: 0.1,
                omega_rad_s: 0.5,
                wheel_rad_s: wheels,
            }),
        );
        last_drive_at = Instant::now();
        thread::sleep(Duration::from_millis(50));
    }
    // silent, but connected, for 600 ms: the robot's watchdog must stop the wheels
    thread::sleep(Duration::from_millis(600));
    let silence_end = Instant::now();
    send_sealed(
        &mut w,
        &mut session,
        &StationToRobot::Ping(Ping { nonce: 1 }),
    );
    thread::sleep(Duration::from_millis(50));
    drop(w);
    let acks = reader.join().unwrap_or_default();
    // the station went away; the robot must come back
    let (sock2, _) = listener.accept().unwrap();
    sock2
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    let mut r2 = BufReader::new(sock2);
    let reconnected = matches!(recv(&mut r2), RobotToStation::Hello(_));
    StationReport {
        last_drive_at,
        silence_end,
        max_ack: acks.iter().copied().max().unwrap_or(0),
        telemetry: acks.len(),
        reconnected,
    }
}

fn geometry_drive(v: f32, w: f32) -> [f32; 2] {
    swarmlab_robot_core::Geometry::default().drive(v, w)
}

#[test]
fn robot_runs_against_loopback_station() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let done = Arc::new(AtomicBool::new(false));
    let done2 = done.clone();
    let station = thread::spawn(move || {
        // the listener is dropped when the station is done, so no third connection succeeds
        let report = station(listener);
        done2.store(true, Ordering::SeqCst);
        report
    });

    let mut cfg = RobotConfig::new(7);
    cfg.secret = Secret::new(SECRET);
    let mut robot = Robot::new(
        cfg,
        Hardware {
            stream: TcpByteStream::new(addr),
            left: MockPwm::new(20_000),
            right: MockPwm::new(20_000),
            battery: FixedBattery(5.0),
            led: NoLed,
            store: NoStore,
        },
    );
    let clock = StdClock::new();
    let start = Instant::now();
    let mut samples: Vec<(Instant, [f32; 2], LinkState)> = Vec::new();
    while !done.load(Ordering::SeqCst) && start.elapsed() < Duration::from_secs(20) {
        let out = robot.poll(clock.now_ms());
        samples.push((Instant::now(), out.wheel_rad_s, robot.link_state()));
        thread::sleep(Duration::from_millis(2));
    }
    let report = station.join().unwrap();

    let expected = geometry_drive(0.1, 0.5);
    let driving: Vec<_> = samples.iter().filter(|s| s.1 != [0.0, 0.0]).collect();
    assert!(!driving.is_empty(), "the wheels never turned");
    for (_, w, state) in &driving {
        assert_eq!(*state, LinkState::Running);
        assert!(
            (w[0] - expected[0]).abs() < 0.05 && (w[1] - expected[1]).abs() < 0.05,
            "{w:?}"
        );
    }
    // watchdog: stopped within 250 ms (+ scheduling slack) of the last command, while the link
    // is still up (the robot only declares the station lost after 1 s)
    let stop_deadline = report.last_drive_at + Duration::from_millis(400);
    let after: Vec<_> = samples
        .iter()
        .filter(|s| s.0 > stop_deadline && s.0 < report.silence_end)
        .collect();
    assert!(!after.is_empty());
    assert!(
        after.iter().all(|s| s.1 == [0.0, 0.0]),
        "wheels still turning after the watchdog timeout"
    );
    assert!(after.iter().any(|s| s.2 == LinkState::Running));
    assert!(
        report.telemetry >= 20,
        "telemetry count {}",
        report.telemetry
    );
    assert_eq!(report.max_ack, 20);
    assert!(report.reconnected, "robot did not reconnect");
    assert!(robot.link().connects() >= 2);
}
