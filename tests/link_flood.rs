//! Admission under floods, over real loopback TCP: a hello flood from 200 addresses at 1,000
//! connections per second or more, and an attacker on the robot's own address at 200 per
//! second, each against a `robot-sim` process restarted 20 times behind a 100 ms round-trip
//! link. A test binary of its own: cargo runs test binaries one after another, so the floods
//! have the machine's cores to themselves, and the two tests here run one at a time.

mod common;
#[path = "common/proxy.rs"]
mod proxy;

use std::net::{IpAddr, SocketAddr};
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::eventually as wait_for;
use common::link::{conn_of, key, serial, Flood};
use proxy::LinkProxy;
use swarmlab::station::metrics::GetMetrics;
use swarmlab::station::StationHandle;
use swarmlab_protocol::RejectReason;

/// Tries of the restart tests: `SWARMLAB_FLOOD_TRIES`, default 20 (the check).
fn tries() -> usize {
    std::env::var("SWARMLAB_FLOOD_TRIES")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n| n > 0)
        .unwrap_or(20)
}

/// A `swarmlab robot-sim` process of robot `id` holding only its key (`--key-file`).
fn robot_sim(id: u16, station: SocketAddr, key_file: &Path) -> Child {
    common::bin()
        .args(["robot-sim", "--id", &id.to_string(), "--station"])
        .arg(station.to_string())
        .arg("--key-file")
        .arg(key_file)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("robot-sim starts")
}

/// Starts robot 1's `robot-sim` `tries` times (killing it after each): for each start, how
/// long until the station has robot 1 on a new connection (None if not within `give_up`).
fn restarts(
    st: &StationHandle,
    station: SocketAddr,
    key_file: &Path,
    tries: usize,
    give_up: Duration,
) -> Vec<Option<Duration>> {
    let mut out = Vec::new();
    let mut last = conn_of(st, 1);
    for _ in 0..tries {
        let t0 = Instant::now();
        let mut child = robot_sim(1, station, key_file);
        let mut took = None;
        while t0.elapsed() < give_up {
            let now = conn_of(st, 1);
            if now.is_some() && now != last {
                took = Some(t0.elapsed());
                last = now;
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        out.push(took);
        let _ = child.kill();
        let _ = child.wait();
        // the station sees the killed robot's connection end (else the next one replaces it)
        let t1 = Instant::now();
        while conn_of(st, 1).is_some() && t1.elapsed() < Duration::from_secs(3) {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    out
}

/// The attack ran at `min` completed connections per second or more (else it proves nothing).
fn assert_rate(what: &str, rate: f64, min: f64) {
    eprintln!("{what}: {rate:.0} connections/s completed");
    assert!(rate >= min, "{what} reached only {rate:.0} connections/s");
}

/// Prints the restart times; returns how many were within 3 s.
fn report(what: &str, times: &[Option<Duration>]) -> usize {
    let ms: Vec<String> = times
        .iter()
        .map(|t| t.map_or("never".into(), |t| format!("{}", t.as_millis())))
        .collect();
    eprintln!("{what}: connected after (ms) {}", ms.join(" "));
    times
        .iter()
        .filter(|t| t.is_some_and(|t| t <= Duration::from_secs(3)))
        .count()
}

/// A station without simulated robots, its data under `data`, robot 1's key in a file, and
/// the robot's link to it: 50 ms each way (a 100 ms round trip).
fn station_for_robot_sim(data: &Path) -> (StationHandle, std::path::PathBuf, LinkProxy) {
    let root = format!("station.data_root={:?}", data.display().to_string());
    let st = StationHandle::start(common::lockstep(
        10,
        &["station.spawn_sim_robots=false", &root],
    ))
    .unwrap();
    let key_file = data.join("robot-1.key");
    std::fs::write(&key_file, format!("{}\n", key(&st, 1))).unwrap();
    let proxy = LinkProxy::start_delayed(st.listen, Duration::from_millis(50));
    (st, key_file, proxy)
}

#[test]
fn a_hello_flood_from_200_addresses_does_not_keep_a_restarting_robot_sim_out() {
    let _serial = serial();
    let data = tempfile::tempdir().unwrap();
    let (st, key_file, proxy) = station_for_robot_sim(data.path());
    // 127.0.0.2 ..= 127.0.0.201, each sending robot 1's hello without its key
    let sources: Vec<IpAddr> = (0..200u8)
        .map(|i| common::link::loopback(0, 2 + i))
        .collect();
    let flood = Flood::start(st.listen, sources, 1400.0, common::hello(1));
    wait_for("the flood", Duration::from_secs(10), || flood.done() > 500);
    let m = st.call(GetMetrics).unwrap();
    let (done0, refused0, t0) = (
        flood.done(),
        m.rejected_count(RejectReason::AuthFailed),
        Instant::now(),
    );
    let n = tries();
    let times = restarts(&st, proxy.addr(), &key_file, n, Duration::from_secs(6));
    let flooded = flood.done() - done0;
    let rate = flooded as f64 / t0.elapsed().as_secs_f64();
    let refused = m.rejected_count(RejectReason::AuthFailed) - refused0;
    let failed = flood.failed();
    flood.stop();
    let in_time = report("hello flood", &times);
    eprintln!("flood: {failed} failed attempts");
    assert_rate("the hello flood", rate, 1000.0);
    assert!(
        refused >= flooded / 2,
        "the flood's hellos are refused at once: {refused} auth_failed for {flooded}"
    );
    let need = n - n / 20; // 19 of 20
    assert!(
        in_time >= need,
        "connected within 3 s in {in_time} of {n} tries (need {need})"
    );
    assert!(proxy.accepted() >= n as u64);
    st.shutdown();
}

#[test]
fn an_attacker_on_the_robots_own_address_keeps_it_out_no_more_than_3_s() {
    let _serial = serial();
    let data = tempfile::tempdir().unwrap();
    // the robot reaches the station from 127.0.0.1 (its proxy); so does the attacker: hellos
    // without the key (failed handshakes: the address goes on probation) and silent
    // connections held until the station's deadline, 200 a second or more together
    let (st, key_file, proxy) = station_for_robot_sim(data.path());
    let me = common::link::loopback(0, 1);
    let hellos = Flood::start(st.listen, vec![me; 10], 120.0, common::hello(1));
    let holders = Flood::start(st.listen, vec![me; 200], 120.0, String::new());
    let m = st.call(GetMetrics).unwrap();
    wait_for("probation", Duration::from_secs(10), || {
        m.rejected_count(RejectReason::AuthFailed) > 40 && holders.done() > 20
    });
    let (done0, t0) = (hellos.done() + holders.done(), Instant::now());
    let n = tries();
    let times = restarts(&st, proxy.addr(), &key_file, n, Duration::from_secs(6));
    let rate = (hellos.done() + holders.done() - done0) as f64 / t0.elapsed().as_secs_f64();
    hellos.stop();
    holders.stop();
    let in_time = report("attacker on the robot's address", &times);
    assert_rate("the attacker on the robot's address", rate, 200.0);
    assert_eq!(in_time, n, "kept out for more than 3 s: {times:?}");
    st.shutdown();
}
