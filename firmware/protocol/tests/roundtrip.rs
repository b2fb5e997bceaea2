//! Round trips of every message between the no_std codec (serde-json-core) and serde_json,
//! and rejection of malformed, oversized and truncated input.

use swarmlab_protocol::codec::std_json::{from_line, to_line};
use swarmlab_protocol::*;

fn station_messages() -> Vec<StationToRobot> {
    vec![
        StationToRobot::Welcome(Welcome {
            protocol: PROTOCOL_VERSION,
            tick_hz: 20,
        }),
        StationToRobot::Challenge(
            auth::challenge(b"k", &[0xab; NONCE_BYTES], &[1; NONCE_BYTES], 3).unwrap(),
        ),
        StationToRobot::Drive(Drive {
            epoch: 2,
            seq: 4_000_000_000,
            v_m_s: 0.25,
            omega_rad_s: -1.5,
            wheel_rad_s: [7.125, -0.000_123_4],
        }),
        StationToRobot::Stop,
        StationToRobot::Ping(Ping { nonce: u32::MAX }),
        StationToRobot::Calibrate(Calibrate {
            wheel: Wheel::Right,
            pulse_us: 1750,
            duration_ms: 3000,
        }),
        StationToRobot::StoreCalibration(StoreCalibration {
            left: WheelTrim {
                trim_us: -12.5,
                gain: 1.05,
            },
            right: WheelTrim {
                trim_us: 3.0,
                gain: 0.97,
            },
        }),
        StationToRobot::Reject(Reject {
            reason: RejectReason::UnknownRobot,
            detail: bounded("robot 9 is not \"configured\"\n"),
        }),
    ]
}

fn robot_messages() -> Vec<RobotToStation> {
    vec![
        RobotToStation::Hello(Hello {
            robot_id: 3,
            firmware: bounded("swarmlab-fw 0.1.0"),
            protocol: PROTOCOL_VERSION,
            wheel_radius_m: 0.028,
            axle_length_m: 0.085,
            max_wheel_speed_rad_s: 14.0,
            nonce: auth::encode_hex(&[0x11; NONCE_BYTES]),
            proof: auth::encode_hex(&[0x22; MAC_BYTES]),
        }),
        RobotToStation::Auth(Auth {
            mac: auth::encode_hex(&[0x5a; MAC_BYTES]),
        }),
        RobotToStation::Telemetry(Telemetry {
            ack_seq: 17,
            ack_epoch: 1,
            t_ms: 123_456,
            wheel_speed_rad_s: [1.0e-3, -13.99],
            battery_v: 4.93,
            link_quality: 100,
            state: RobotState::WatchdogStop,
            rx_errors: 2,
        }),
        RobotToStation::Pong(Pong { nonce: 7 }),
        RobotToStation::CalibrationReport(CalibrationReport {
            wheel: Wheel::Left,
            pulse_us: 1000,
            duration_ms: 2999,
            aborted: true,
        }),
        RobotToStation::CalibrationStored(CalibrationStored {
            ok: true,
            left: WheelTrim::default(),
            right: WheelTrim {
                trim_us: 1.0,
                gain: 2.0,
            },
        }),
        RobotToStation::Error(ErrorReport {
            code: ErrorCode::LineTooLong,
            detail: bounded("ünïcode \\ and \t tab"),
        }),
    ]
}

fn core_to_std<T>(msgs: &[T])
where
    T: serde::Serialize + serde::de::DeserializeOwned + PartialEq + core::fmt::Debug,
{
    for m in msgs {
        let line = encode_line(m).expect("encode");
        assert_eq!(line.last(), Some(&b'\n'));
        let text = std::str::from_utf8(&line).expect("utf8");
        assert!(text.starts_with("{\"type\":"), "{text}");
        let back: T = from_line(text).unwrap_or_else(|e| panic!("{e}: {text}"));
        assert_eq!(&back, m, "{text}");
        // and the core decoder reads its own output
        let again: T = decode(&line).expect("core decode");
        assert_eq!(&again, m);
    }
}

fn std_to_core<T>(msgs: &[T])
where
    T: serde::Serialize + serde::de::DeserializeOwned + PartialEq + core::fmt::Debug,
{
    for m in msgs {
        let line = to_line(m).expect("encode");
        assert!(line.ends_with('\n'));
        let back: T = decode(line.as_bytes()).unwrap_or_else(|e| panic!("{e}: {line}"));
        assert_eq!(&back, m, "{line}");
        let again: T = from_line(&line).expect("std decode");
        assert_eq!(&again, m);
    }
}

#[test]
fn every_station_message_round_trips_core_to_std() {
    core_to_std(&station_messages());
}

#[test]
fn every_station_message_round_trips_std_to_core() {
    std_to_core(&station_messages());
}

#[test]
fn every_robot_message_round_trips_core_to_std() {
    core_to_std(&robot_messages());
}

#[test]
fn every_robot_message_round_trips_std_to_core() {
    std_to_core(&robot_messages());
}

#[test]
fn wire_format_is_tagged_snake_case() {
    let line = encode_line(&StationToRobot::Stop).unwrap();
    assert_eq!(&line[..], b"{\"type\":\"stop\"}\n");
    let line = to_line(&StationToRobot::Ping(Ping { nonce: 5 })).unwrap();
    assert_eq!(line, "{\"type\":\"ping\",\"nonce\":5}\n");
    let m: StationToRobot =
        decode(br#"{"type":"store_calibration","left":{"trim_us":1,"gain":1},"right":{"trim_us":-2.5,"gain":0.5}}"#)
            .unwrap();
    assert!(matches!(m, StationToRobot::StoreCalibration(_)));
}

#[test]
fn unknown_fields_are_ignored_by_both_decoders() {
    let line = br#"{"type":"ping","nonce":9,"extra":{"a":[1,2,{"b":"c"}]},"x":1.5e3}"#;
    let a: StationToRobot = decode(line).unwrap();
    let b: StationToRobot = from_line(std::str::from_utf8(line).unwrap()).unwrap();
    assert_eq!(a, StationToRobot::Ping(Ping { nonce: 9 }));
    assert_eq!(a, b);
}

#[test]
fn malformed_input_is_a_typed_error() {
    let bad: &[&[u8]] = &[
        b"",
        b"{}",
        b"null",
        b"[]",
        b"{\"type\":\"warp_drive\"}",
        b"{\"nonce\":1,\"type\":\"ping\"}",
        b"{\"type\":\"ping\"}",
        b"{\"type\":\"ping\",\"nonce\":-1}",
        b"{\"type\":\"ping\",\"nonce\":99999999999}",
        b"{\"type\":\"ping\",\"nonce\":\"1\"}",
        b"{\"type\":\"drive\",\"seq\":1,\"v_m_s\":null,\"omega_rad_s\":0,\"wheel_rad_s\":[0,0]}",
        b"{\"type\":\"drive\",\"seq\":1,\"v_m_s\":0,\"omega_rad_s\":0,\"wheel_rad_s\":[0]}",
        b"{\"type\":\"drive\",\"seq\":1,\"v_m_s\":0,\"omega_rad_s\":0,\"wheel_rad_s\":[0,0,0]}",
        b"{\"type\":\"ping\",\"nonce\":1} trailing",
        b"{\"type\":\"ping\",\"nonce\":1",
        b"{\"type\":\"reject\",\"reason\":\"unknown_robot\",\"detail\":\"\\ud800\"}",
        b"\xff\xfe{\"type\":\"stop\"}",
        b"{\"type\":\"challenge\",\"nonce\":\"00000000000000000000000000000000ff\"}",
        b"{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{{",
    ];
    for b in bad {
        let r = decode::<StationToRobot>(b);
        assert!(
            r.is_err(),
            "{:?} decoded to {r:?}",
            String::from_utf8_lossy(b)
        );
        if let Ok(s) = std::str::from_utf8(b) {
            assert!(from_line::<StationToRobot>(s).is_err(), "std accepted {s}");
        }
    }
    assert_eq!(
        decode::<StationToRobot>(b"\xff\xfe{}"),
        Err(CodecError::InvalidUtf8)
    );
}

#[test]
fn truncated_lines_never_decode_and_never_panic() {
    for m in station_messages() {
        let line = encode_line(&m).unwrap();
        let body = &line[..line.len() - 1];
        for cut in 0..body.len() {
            assert!(decode::<StationToRobot>(&body[..cut]).is_err(), "cut {cut}");
        }
    }
    for m in robot_messages() {
        let line = encode_line(&m).unwrap();
        let body = &line[..line.len() - 1];
        for cut in 0..body.len() {
            assert!(decode::<RobotToStation>(&body[..cut]).is_err(), "cut {cut}");
        }
    }
}

#[test]
fn oversized_lines_are_rejected() {
    let mut long = String::from("{\"type\":\"ping\",\"nonce\":1,\"pad\":\"");
    long.push_str(&"x".repeat(MAX_LINE));
    long.push_str("\"}");
    assert_eq!(
        decode::<StationToRobot>(long.as_bytes()),
        Err(CodecError::LineTooLong)
    );
    assert!(matches!(
        from_line::<StationToRobot>(&long),
        Err(codec::std_json::StdCodecError::LineTooLong)
    ));

    let mut framer: LineFramer = LineFramer::new();
    let mut events = Vec::new();
    let mut input = long.into_bytes();
    input.extend_from_slice(b"\n{\"type\":\"stop\"}\n");
    framer.feed(&input, |e| events.push(e.map(str::to_owned)));
    assert_eq!(
        events,
        vec![
            Err(FrameError::LineTooLong),
            Ok("{\"type\":\"stop\"}".to_owned())
        ]
    );
}

#[test]
fn encode_reports_small_buffers() {
    let mut buf = [0u8; 8];
    assert_eq!(
        encode(&StationToRobot::Stop, &mut buf),
        Err(CodecError::BufferTooSmall)
    );
    let mut buf = [0u8; 15];
    // exactly the JSON, no room for the newline
    assert_eq!(
        encode(&StationToRobot::Stop, &mut buf),
        Err(CodecError::BufferTooSmall)
    );
}

#[test]
fn mutual_challenge_response() {
    let secret = b"fleet secret";
    let (ns, nr) = ([7u8; NONCE_BYTES], [9u8; NONCE_BYTES]);
    let ch = auth::challenge(secret, &ns, &nr, 3).unwrap();
    let (answer, mut robot) = auth::answer_challenge(secret, &ch, &nr, 3).unwrap();
    assert_eq!(answer.mac.len(), MAC_HEX_LEN);
    let mut station = auth::verify_auth(secret, &ns, &nr, 3, &answer).expect("valid answer");
    assert!(auth::verify_auth(secret, &ns, &nr, 4, &answer).is_none());
    assert!(auth::verify_auth(b"other", &ns, &nr, 3, &answer).is_none());
    assert!(auth::verify_auth(secret, &[8u8; NONCE_BYTES], &nr, 3, &answer).is_none());
    assert!(auth::verify_auth(secret, &ns, &[8u8; NONCE_BYTES], 3, &answer).is_none());
    let garbage = Auth { mac: bounded("zz") };
    assert!(auth::verify_auth(secret, &ns, &nr, 3, &garbage).is_none());
    // a station without the secret cannot make a proof the robot accepts
    let fake = auth::challenge(b"guess", &ns, &nr, 3).unwrap();
    assert_eq!(
        auth::answer_challenge(secret, &fake, &nr, 3).map(|_| ()),
        Err(auth::AuthError::StationProof)
    );
    let bad_nonce = Challenge {
        nonce: bounded("xyz"),
        proof: ch.proof.clone(),
    };
    assert_eq!(
        auth::answer_challenge(secret, &bad_nonce, &nr, 3).map(|_| ()),
        Err(auth::AuthError::BadHex)
    );
    // both sides derived the same session key
    let line = to_line(&StationToRobot::Stop).unwrap();
    let payload = line.trim_end();
    let sealed = format!("{payload}{}", station.seal(payload.as_bytes()));
    assert_eq!(robot.open(&sealed), Ok(payload));
}

#[test]
fn station_proof_matches_a_direct_hmac() {
    use hmac::{Hmac, Mac};
    let (ns, nr) = ([1u8; NONCE_BYTES], [2u8; NONCE_BYTES]);
    let mut mac = <Hmac<sha2::Sha256> as Mac>::new_from_slice(b"Jefe").unwrap();
    mac.update(b"swarmlab-v3 station");
    mac.update(&nr);
    mac.update(&ns);
    mac.update(&5u16.to_be_bytes());
    let expect = mac.finalize().into_bytes();
    assert_eq!(
        secure::station_proof(b"Jefe", &nr, &ns, 5).unwrap()[..],
        expect[..]
    );
    let mut mac = <Hmac<sha2::Sha256> as Mac>::new_from_slice(b"Jefe").unwrap();
    mac.update(b"swarmlab-v3 hello");
    mac.update(&nr);
    mac.update(&5u16.to_be_bytes());
    let expect = mac.finalize().into_bytes();
    assert_eq!(
        secure::hello_proof(b"Jefe", &nr, 5).unwrap()[..],
        expect[..]
    );
}
