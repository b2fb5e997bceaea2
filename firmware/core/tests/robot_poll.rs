//! `Robot::poll` driven through mocks: handshake, drive, watchdog, saturation, auth,
//! calibration, bad input, loss and reconnect.

use swarmlab_robot_core::link::LinkState;
use swarmlab_robot_core::mock::{MockBattery, MockLed, MockPwm, MockStore, MockStream};
use swarmlab_robot_core::protocol::*;
use swarmlab_robot_core::{Hardware, Robot, RobotConfig, Secret};

type TestRobot = Robot<MockStream, MockPwm, MockPwm, MockBattery, MockLed, MockStore>;

const SECRET: &[u8] = b"fleet secret";

fn robot(secret: Option<&[u8]>) -> TestRobot {
    let mut cfg = RobotConfig::new(3);
    cfg.secret = secret.and_then(Secret::new);
    cfg.nonce_seed = [5; 32];
    Robot::new(
        cfg,
        Hardware {
            stream: MockStream::new(),
            left: MockPwm::new(20_000),
            right: MockPwm::new(20_000),
            battery: MockBattery::new(4.9),
            led: MockLed::default(),
            store: MockStore::default(),
        },
    )
}

fn push(r: &mut TestRobot, m: StationToRobot) {
    r.hardware_mut().stream.push_msg(&m);
}

fn out(r: &mut TestRobot) -> Vec<RobotToStation> {
    r.hardware_mut().stream.take_msgs()
}

fn drive(seq: u32, wheels: [f32; 2]) -> StationToRobot {
    StationToRobot::Drive(Drive {
        epoch: 0,
        seq,
        v_m_s: 0.0,
        omega_rad_s: 0.0,
        wheel_rad_s: wheels,
    })
}

fn duties(r: &TestRobot) -> [u16; 2] {
    [r.hardware().left.duty, r.hardware().right.duty]
}

/// The station's side of the handshake after the robot's `hello` was sent at `now`: challenge,
/// check the answer, start sealing, welcome. Returns what the robot sent besides.
fn handshake(r: &mut TestRobot, now: u64) {
    let hello = hello_of(&out(r));
    handshake_with(r, now, &hello);
}

fn handshake_with(r: &mut TestRobot, now: u64, hello: &Hello) {
    let nr = auth::decode_nonce(&hello.nonce).unwrap();
    let ns = [0x42; NONCE_BYTES];
    push(
        r,
        StationToRobot::Challenge(auth::challenge(SECRET, &ns, &nr, 3).unwrap()),
    );
    r.poll(now + 1);
    assert_eq!(r.link_state(), LinkState::Authenticating);
    let a = out(r)
        .into_iter()
        .find_map(|m| match m {
            RobotToStation::Auth(a) => Some(a),
            _ => None,
        })
        .expect("an auth");
    let session = auth::verify_auth(SECRET, &ns, &nr, 3, &a).expect("valid answer");
    r.hardware_mut().stream.station = Some(session);
    push(
        r,
        StationToRobot::Welcome(Welcome {
            protocol: PROTOCOL_VERSION,
            tick_hz: 20,
        }),
    );
    r.poll(now + 2);
    assert_eq!(r.link_state(), LinkState::Running);
}

/// Connects and completes the handshake at t = 0.
fn running() -> TestRobot {
    let mut r = robot(Some(SECRET));
    r.poll(0);
    handshake(&mut r, 0);
    out(&mut r);
    r
}

/// Pushes `line` sealed as the station would.
fn push_sealed(r: &mut TestRobot, line: &[u8]) {
    let s = r.hardware_mut().stream.station.as_mut().unwrap();
    let trailer = s.seal(line);
    let mut bytes = line.to_vec();
    bytes.extend_from_slice(trailer.as_bytes());
    bytes.push(b'\n');
    r.hardware_mut().stream.push_bytes(&bytes);
}

fn telemetry(msgs: &[RobotToStation]) -> Vec<Telemetry> {
    msgs.iter()
        .filter_map(|m| match m {
            RobotToStation::Telemetry(t) => Some(*t),
            _ => None,
        })
        .collect()
}

#[test]
fn boot_stopped_hello_then_welcome() {
    let mut r = robot(Some(SECRET));
    // PWM at stop before anything happens
    assert_eq!(duties(&r), [1500, 1500]);
    let o = r.poll(0);
    assert_eq!(o.wheel_rad_s, [0.0, 0.0]);
    assert_eq!(o.pulse_us, [1500, 1500]);
    assert_eq!(r.link_state(), LinkState::HelloSent);
    let msgs = out(&mut r);
    match &msgs[..] {
        [RobotToStation::Hello(h)] => {
            assert_eq!(h.robot_id, 3);
            assert_eq!(h.protocol, PROTOCOL_VERSION);
            assert_eq!(h.max_wheel_speed_rad_s, 14.0);
            assert!(h.firmware.starts_with("swarmlab-robot-core"));
            assert_eq!(h.nonce.len(), 2 * NONCE_BYTES);
        }
        other => panic!("{other:?}"),
    }
    // a welcome without authentication is refused: the station must prove the secret
    let mut u = robot(Some(SECRET));
    u.poll(0);
    push(
        &mut u,
        StationToRobot::Welcome(Welcome {
            protocol: PROTOCOL_VERSION,
            tick_hz: 20,
        }),
    );
    u.poll(1);
    assert_eq!(u.link_state(), LinkState::Lost);
    // drive before welcome is refused and does not move the wheels
    push(&mut r, drive(1, [5.0, 5.0]));
    assert_eq!(r.poll(10).wheel_rad_s, [0.0, 0.0]);
    assert!(
        matches!(&out(&mut r)[..], [RobotToStation::Error(e)] if e.code == ErrorCode::Unexpected)
    );
    let hello = hello_of(&msgs);
    handshake_with(&mut r, 20, &hello);
    let t = telemetry(&out(&mut r));
    assert_eq!(t.len(), 1);
    assert_eq!(t[0].state, RobotState::Idle);
    assert_eq!(t[0].ack_seq, 0);
    assert_eq!(
        duties(&r),
        [1500, 1500],
        "still stopped until the first drive"
    );
}

#[test]
fn drive_sets_pwm_and_acknowledges() {
    let mut r = running();
    push(&mut r, drive(1, [7.0, 7.0]));
    let o = r.poll(50);
    // left normal, right servo mirrored
    assert_eq!(o.pulse_us, [1750, 1250]);
    assert_eq!(duties(&r), [1750, 1250]);
    assert!((o.wheel_rad_s[0] - 7.0).abs() < 0.03 && (o.wheel_rad_s[1] - 7.0).abs() < 0.03);
    let t = telemetry(&out(&mut r));
    assert_eq!(t.len(), 1);
    assert_eq!(t[0].ack_seq, 1);
    assert_eq!(t[0].state, RobotState::Running);
    assert_eq!(t[0].wheel_speed_rad_s, o.wheel_rad_s);
    assert!((t[0].battery_v - 4.9).abs() < 1e-6);
    assert!(r.hardware().led.on, "solid LED while driving");

    // stale and repeated sequence numbers are ignored
    push(&mut r, drive(1, [-7.0, -7.0]));
    push(&mut r, drive(0, [-7.0, -7.0]));
    assert_eq!(r.poll(60).pulse_us, [1750, 1250]);
    assert_eq!(r.stats().stale_drives, 2);

    // saturation keeps the curvature: [28, 14] -> [14, 7]
    push(&mut r, drive(2, [28.0, 14.0]));
    let o = r.poll(70);
    assert_eq!(o.pulse_us, [2000, 1250]);
    assert!((o.wheel_rad_s[0] - 14.0).abs() < 0.03 && (o.wheel_rad_s[1] - 7.0).abs() < 0.03);
}

#[test]
fn watchdog_stops_wheels_after_250ms_silence() {
    let mut r = running();
    push(&mut r, drive(1, [3.5, -3.5]));
    r.poll(100);
    assert_eq!(r.pulses_us(), [1625, 1625]);
    assert_ne!(r.poll(349).wheel_rad_s, [0.0, 0.0]);
    let o = r.poll(350);
    assert_eq!(o.wheel_rad_s, [0.0, 0.0]);
    assert_eq!(o.pulse_us, [1500, 1500]);
    assert_eq!(duties(&r), [1500, 1500]);
    assert_eq!(r.watchdog().trips(), 1);
    out(&mut r);
    // periodic telemetry reports the watchdog stop
    r.poll(600);
    let t = telemetry(&out(&mut r));
    assert_eq!(t.last().map(|t| t.state), Some(RobotState::WatchdogStop));
    // the next drive resumes
    push(&mut r, drive(2, [3.5, -3.5]));
    assert_eq!(r.poll(700).pulse_us, [1625, 1625]);
}

#[test]
fn stop_command_stops_until_next_drive() {
    let mut r = running();
    push(&mut r, drive(1, [5.0, 5.0]));
    r.poll(10);
    push(&mut r, StationToRobot::Stop);
    assert_eq!(r.poll(20).wheel_rad_s, [0.0, 0.0]);
    assert_eq!(
        telemetry(&out(&mut r)).last().map(|t| t.state),
        Some(RobotState::Stopped)
    );
    push(&mut r, drive(2, [5.0, 5.0]));
    assert_ne!(r.poll(30).wheel_rad_s, [0.0, 0.0]);
}

fn hello_of(msgs: &[RobotToStation]) -> Hello {
    msgs.iter()
        .find_map(|m| match m {
            RobotToStation::Hello(h) => Some(h.clone()),
            _ => None,
        })
        .unwrap()
}

#[test]
fn challenge_is_answered_only_for_a_station_with_the_secret() {
    let mut r = robot(Some(SECRET));
    r.poll(0);
    let hello = hello_of(&out(&mut r));
    let nr = auth::decode_nonce(&hello.nonce).unwrap();
    let ns = [0x42; NONCE_BYTES];
    // a station that does not know the secret gets no answer, and the robot backs off
    push(
        &mut r,
        StationToRobot::Challenge(auth::challenge(b"guess", &ns, &nr, 3).unwrap()),
    );
    r.poll(5);
    assert!(out(&mut r)
        .iter()
        .all(|m| !matches!(m, RobotToStation::Auth(_))));
    assert_eq!(r.link_state(), LinkState::Lost);
    assert_eq!(r.stats().auth_failures, 1);
    assert_eq!(r.link().retry_at_ms(), 5 + 8000);
    // the next connection uses a fresh nonce
    r.poll(5 + 8000);
    let again = hello_of(&out(&mut r));
    assert_ne!(again.nonce, hello.nonce);
}

#[test]
fn sealed_lines_replays_and_forgeries_after_the_handshake() {
    let mut r = running();
    push(&mut r, drive(1, [5.0, 5.0]));
    r.poll(10);
    assert_ne!(r.outputs().wheel_rad_s, [0.0, 0.0]);
    // an unsealed drive (an injector without the key) is dropped and counted
    r.hardware_mut().stream.push_bytes(
        codec::std_json::to_line(&drive(4_000_000_000, [-5.0, -5.0]))
            .unwrap()
            .as_bytes(),
    );
    // so is a replay of a sealed line
    let line = codec::std_json::to_line(&drive(2, [6.0, 6.0])).unwrap();
    let payload = line.trim_end().as_bytes().to_vec();
    let s = r.hardware_mut().stream.station.as_mut().unwrap();
    let trailer = s.seal(&payload);
    let mut sealed = payload.clone();
    sealed.extend_from_slice(trailer.as_bytes());
    sealed.push(b'\n');
    r.hardware_mut().stream.push_bytes(&sealed);
    r.hardware_mut().stream.push_bytes(&sealed);
    r.poll(20);
    assert_eq!(r.last_seq(), Some(2));
    assert_eq!(r.stats().integrity_drops, 2);
    // a drive seq from the forged line was never accepted: the next real drive works
    push(&mut r, drive(3, [5.0, 5.0]));
    r.poll(30);
    assert_eq!(r.last_seq(), Some(3));
    // telemetry the robot sends is sealed, and opens on the station side
    let t = telemetry(&out(&mut r));
    assert_eq!(t.last().unwrap().ack_seq, 3);
    // past the budget the link is closed
    for _ in 0..=INTEGRITY_BUDGET {
        r.hardware_mut()
            .stream
            .push_bytes(b"{\"type\":\"stop\"}\t1\t0000000000000000\n");
    }
    r.poll(40);
    assert_eq!(r.link_state(), LinkState::Lost);
}

#[test]
fn a_new_epoch_restarts_seq_on_the_same_connection() {
    let mut r = running();
    for seq in 1..=5 {
        push(&mut r, drive(seq, [5.0, 5.0]));
    }
    r.poll(10);
    assert_eq!(r.last_drive(), Some((0, 5)));
    let mut d = drive(1, [6.0, 6.0]);
    push(&mut r, d.clone());
    r.poll(20);
    assert_eq!(
        r.last_drive(),
        Some((0, 5)),
        "seq 1 of the same epoch is stale"
    );
    if let StationToRobot::Drive(x) = &mut d {
        x.epoch = 1;
    }
    push(&mut r, d);
    r.poll(30);
    assert_eq!(r.last_drive(), Some((1, 1)));
    let t = telemetry(&out(&mut r));
    let last = t.last().unwrap();
    assert_eq!((last.ack_epoch, last.ack_seq), (1, 1));
}

#[test]
fn hello_proves_the_robots_key_for_its_own_id_only() {
    let mut r = robot(Some(SECRET));
    r.poll(0);
    let hello = hello_of(&out(&mut r));
    assert_eq!(hello.protocol, PROTOCOL_VERSION);
    assert!(auth::verify_hello(SECRET, &hello).is_some());
    assert!(auth::verify_hello(b"another key", &hello).is_none());
    let mut as_four = hello.clone();
    as_four.robot_id = 4;
    assert!(auth::verify_hello(SECRET, &as_four).is_none());
    // without a key the proof proves nothing
    let mut r = robot(None);
    r.poll(0);
    let hello = hello_of(&out(&mut r));
    assert!(auth::verify_hello(SECRET, &hello).is_none());
}

#[test]
fn busy_is_retried_soon_jittered_and_leaves_the_backoff() {
    let mut r = robot(Some(SECRET));
    let mut now = 0;
    let mut delays = Vec::new();
    r.poll(now);
    for _ in 0..20 {
        assert_eq!(r.link_state(), LinkState::HelloSent);
        out(&mut r);
        push(
            &mut r,
            StationToRobot::Reject(Reject {
                reason: RejectReason::Busy,
                detail: bounded("evicted"),
            }),
        );
        now += 3;
        r.poll(now);
        assert_eq!(r.link_state(), LinkState::Lost);
        let delay = r.link().retry_at_ms() - now;
        assert!((100..=300).contains(&delay), "busy retry after {delay} ms");
        assert_eq!(
            r.link().backoff().peek(),
            250,
            "the backoff is not advanced"
        );
        delays.push(delay);
        now = r.link().retry_at_ms();
        r.poll(now);
    }
    delays.sort_unstable();
    delays.dedup();
    assert!(delays.len() > 5, "jittered: {delays:?}");
}

#[test]
fn challenge_without_secret_reports_error() {
    let mut r = robot(None);
    r.poll(0);
    let hello = hello_of(&out(&mut r));
    let nr = auth::decode_nonce(&hello.nonce).unwrap();
    push(
        &mut r,
        StationToRobot::Challenge(auth::challenge(SECRET, &[1; NONCE_BYTES], &nr, 3).unwrap()),
    );
    r.poll(5);
    assert!(
        matches!(&out(&mut r)[..], [RobotToStation::Error(e)] if e.code == ErrorCode::AuthUnavailable)
    );
    // the station rejects: the robot backs off the maximum delay
    push(
        &mut r,
        StationToRobot::Reject(Reject {
            reason: RejectReason::AuthFailed,
            detail: bounded(""),
        }),
    );
    r.poll(6);
    assert_eq!(r.link_state(), LinkState::Lost);
    assert_eq!(r.link().retry_at_ms(), 6 + 8000);
}

#[test]
fn bad_input_is_reported_and_survived() {
    let mut r = running();
    r.hardware_mut().stream.max_read = 7; // lines arrive in small pieces
    push_sealed(&mut r, b"{not json}");
    r.hardware_mut().stream.push_bytes(b"\xff\xfe\n");
    let mut long = vec![b'x'; MAX_LINE + 10];
    long.push(b'\n');
    r.hardware_mut().stream.push_bytes(&long);
    push_sealed(&mut r, b"{\"type\":\"ping\",\"nonce\":77}");
    for t in 0..400 {
        r.poll(10 + t);
    }
    let msgs = out(&mut r);
    let codes: Vec<ErrorCode> = msgs
        .iter()
        .filter_map(|m| match m {
            RobotToStation::Error(e) => Some(e.code),
            _ => None,
        })
        .collect();
    assert_eq!(
        codes,
        vec![
            ErrorCode::Malformed,
            ErrorCode::InvalidUtf8,
            ErrorCode::LineTooLong
        ]
    );
    assert!(msgs.contains(&RobotToStation::Pong(Pong { nonce: 77 })));
    assert_eq!(r.link_state(), LinkState::Running);
    assert_eq!(r.stats().rx_errors, 3);
    assert_eq!(r.poll(500).wheel_rad_s, [0.0, 0.0]);
}

#[test]
fn calibration_spin_report_and_store() {
    let mut r = running();
    push(
        &mut r,
        StationToRobot::Calibrate(Calibrate {
            wheel: Wheel::Left,
            pulse_us: 1600,
            duration_ms: 2000,
        }),
    );
    r.poll(100);
    assert_eq!(r.pulses_us(), [1600, 1500]);
    // no watchdog stop during the spin; the station keeps the link alive with pings
    push(&mut r, StationToRobot::Ping(Ping { nonce: 1 }));
    r.poll(800);
    push(&mut r, StationToRobot::Ping(Ping { nonce: 2 }));
    assert_eq!(r.poll(1500).pulse_us, [1600, 1500]);
    assert!(telemetry(&out(&mut r))
        .iter()
        .all(|t| t.state == RobotState::Calibrating));
    r.poll(2100);
    assert_eq!(r.pulses_us(), [1500, 1500]);
    let msgs = out(&mut r);
    assert!(
        msgs.contains(&RobotToStation::CalibrationReport(CalibrationReport {
            wheel: Wheel::Left,
            pulse_us: 1600,
            duration_ms: 2000,
            aborted: false
        }))
    );

    // out-of-range request refused
    push(
        &mut r,
        StationToRobot::Calibrate(Calibrate {
            wheel: Wheel::Left,
            pulse_us: 2500,
            duration_ms: 2000,
        }),
    );
    r.poll(2200);
    assert_eq!(r.pulses_us(), [1500, 1500]);
    assert!(out(&mut r)
        .iter()
        .any(|m| matches!(m, RobotToStation::Error(e) if e.code == ErrorCode::InvalidValue)));

    let trim = StoreCalibration {
        left: WheelTrim {
            trim_us: 12.0,
            gain: 1.1,
        },
        right: WheelTrim {
            trim_us: -8.0,
            gain: 0.9,
        },
    };
    push(&mut r, StationToRobot::StoreCalibration(trim));
    r.poll(2300);
    let stored = out(&mut r);
    assert!(
        stored.contains(&RobotToStation::CalibrationStored(CalibrationStored {
            ok: true,
            left: trim.left,
            right: trim.right
        }))
    );
    assert_eq!(r.hardware().store.writes, 1);
    assert_eq!(r.pulses_us(), [1512, 1492], "stop pulses now trimmed");

    // invalid trim is refused and nothing changes
    push(
        &mut r,
        StationToRobot::StoreCalibration(StoreCalibration {
            left: WheelTrim {
                trim_us: 900.0,
                gain: 1.0,
            },
            right: trim.right,
        }),
    );
    r.poll(2400);
    assert!(out(&mut r)
        .iter()
        .any(|m| matches!(m, RobotToStation::CalibrationStored(s) if !s.ok)));
    assert_eq!(r.hardware().store.writes, 1);
}

#[test]
fn silence_loses_link_and_reconnects_with_backoff() {
    let mut r = running();
    push(&mut r, drive(1, [5.0, 5.0]));
    r.poll(10);
    out(&mut r);
    r.poll(1009);
    assert_eq!(r.link_state(), LinkState::Running);
    let o = r.poll(1010);
    assert_eq!(r.link_state(), LinkState::Lost);
    assert_eq!(o.wheel_rad_s, [0.0, 0.0]);
    assert_eq!(r.link().retry_at_ms(), 1010 + 250);
    r.poll(1259);
    assert_eq!(r.hardware().stream.connect_calls, 1);
    r.poll(1260);
    assert_eq!(r.hardware().stream.connect_calls, 2);
    assert_eq!(r.link_state(), LinkState::HelloSent);
    // a new connection starts sequence numbers afresh and is stopped until the first drive
    r.hardware_mut().stream.station = None;
    handshake(&mut r, 1260);
    assert_eq!(r.poll(1270).wheel_rad_s, [0.0, 0.0]);
    push(&mut r, drive(1, [5.0, 5.0]));
    assert_ne!(r.poll(1280).wheel_rad_s, [0.0, 0.0]);
}

#[test]
fn peer_close_and_wrong_protocol() {
    let mut r = running();
    r.hardware_mut().stream.peer_close();
    r.poll(100);
    assert_eq!(r.link_state(), LinkState::Lost);
    r.poll(350);
    assert_eq!(r.link_state(), LinkState::HelloSent);
    r.hardware_mut().stream.station = None; // a new connection has no session yet
    push(
        &mut r,
        StationToRobot::Welcome(Welcome {
            protocol: PROTOCOL_VERSION + 1,
            tick_hz: 20,
        }),
    );
    r.poll(360);
    assert_eq!(r.link_state(), LinkState::Lost);
    assert_eq!(r.link().retry_at_ms(), 360 + 8000);
}

#[test]
fn pwm_errors_are_counted_not_fatal() {
    let mut r = running();
    r.hardware_mut().left.fail = true;
    push(&mut r, drive(1, [5.0, 5.0]));
    r.poll(10);
    assert!(r.stats().pwm_errors >= 1);
    assert_eq!(r.link_state(), LinkState::Running);
}
