//! Cost of the link's security on the host: the whole handshake (both sides), the robot's
//! share of it, and sealing / opening one line, beside the plain JSON encode / decode of the
//! same line (the ratio carries over to other machines better than the absolute figures).
//!
//! `cargo bench -p swarmlab-protocol --bench secure`

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use swarmlab_protocol::{
    auth, codec, Drive, RobotState, RobotToStation, StationToRobot, Telemetry, NONCE_BYTES,
};

const SECRET: &[u8] = b"0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef";

fn bench(c: &mut Criterion) {
    let (ns, nr) = ([7u8; NONCE_BYTES], [9u8; NONCE_BYTES]);
    c.bench_function("handshake_both_sides", |b| {
        b.iter(|| {
            let ch = auth::challenge(SECRET, &ns, &nr, 3).unwrap();
            let (a, robot) = auth::answer_challenge(SECRET, &ch, &nr, 3).unwrap();
            let station = auth::verify_auth(SECRET, &ns, &nr, 3, &a).unwrap();
            black_box((robot, station))
        })
    });
    let ch = auth::challenge(SECRET, &ns, &nr, 3).unwrap();
    c.bench_function("handshake_robot_side", |b| {
        b.iter(|| black_box(auth::answer_challenge(SECRET, black_box(&ch), &nr, 3).unwrap()))
    });
    let (_, mut robot) = auth::answer_challenge(SECRET, &ch, &nr, 3).unwrap();
    let a = auth::answer_challenge(SECRET, &ch, &nr, 3).unwrap().0;
    let mut station = auth::verify_auth(SECRET, &ns, &nr, 3, &a).unwrap();

    let drive = StationToRobot::Drive(Drive {
        epoch: 1,
        seq: 123_456,
        v_m_s: 0.1234,
        omega_rad_s: -0.5678,
        wheel_rad_s: [3.25, -2.5],
    });
    let mut buf = [0u8; 512];
    let n = codec::encode(&drive, &mut buf).unwrap();
    let drive_line = core::str::from_utf8(&buf[..n - 1]).unwrap().to_owned();
    let telemetry = RobotToStation::Telemetry(Telemetry {
        ack_seq: 123_456,
        ack_epoch: 1,
        t_ms: 9_876_543,
        wheel_speed_rad_s: [3.1, -2.7],
        battery_v: 4.93,
        link_quality: 100,
        state: RobotState::Running,
        rx_errors: 0,
    });
    c.bench_function("plain_decode_drive", |b| {
        b.iter(|| {
            black_box(codec::decode::<StationToRobot>(black_box(
                drive_line.as_bytes(),
            )))
        })
    });
    c.bench_function("plain_encode_telemetry", |b| {
        b.iter(|| black_box(codec::encode(black_box(&telemetry), &mut buf).unwrap()))
    });
    // robot: open one sealed drive (the station seals a fresh one each time: counters advance)
    c.bench_function("robot_open_sealed_drive", |b| {
        b.iter_batched(
            || format!("{drive_line}{}", station.seal(drive_line.as_bytes())),
            |line| black_box(robot.open(&line).is_ok()),
            criterion::BatchSize::SmallInput,
        )
    });
    let n = codec::encode(&telemetry, &mut buf).unwrap();
    let tel_line = core::str::from_utf8(&buf[..n - 1]).unwrap().to_owned();
    let mut robot2 = robot.clone();
    c.bench_function("robot_seal_telemetry", |b| {
        b.iter(|| black_box(robot2.seal(black_box(tel_line.as_bytes()))))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
