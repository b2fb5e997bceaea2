//! Shared helpers for integration tests: run the built binary, small lockstep station configs,
//! raw TCP clients, bounded polls ([`eventually`]) and a manual clock's advance until an effect
//! shows ([`advance_until`]).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The swarmlab binary cargo built for these tests.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_swarmlab"))
}

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn scenario(name: &str) -> PathBuf {
    repo().join("config/scenarios").join(format!("{name}.toml"))
}

pub fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("the binary runs")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("valid JSON")
}

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

use swarmlab::config::Config;

/// A fast lockstep config with `ticks` ticks on a free loopback port.
pub fn lockstep(ticks: usize, extra: &[&str]) -> Config {
    let mut sets: Vec<String> = vec![
        "station.mode=\"lockstep\"".into(),
        "station.listen=\"127.0.0.1:0\"".into(),
        "grid.mesh=64".into(),
        format!("sim.duration={}", ticks as f64 * 0.01),
        "output.plots=false".into(),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    Config::from_layers(None, &sets).unwrap()
}

/// Connects and sends raw bytes; returns a line reader.
pub fn raw(addr: SocketAddr, bytes: &[u8]) -> BufReader<TcpStream> {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    s.write_all(bytes).unwrap();
    BufReader::new(s)
}

/// Reads one line (empty on timeout or close).
pub fn line(r: &mut BufReader<TcpStream>) -> String {
    let mut l = String::new();
    let _ = r.read_line(&mut l);
    l
}

/// A `hello` for robot `id` (the station answers with a challenge, see [`link::RawRobot`]).
pub fn hello(id: u16) -> String {
    link::hello_line(id, &[0x33; swarmlab_protocol::NONCE_BYTES])
}

pub mod link;
pub mod procs;

/// A real-time config (20 Hz) for a long trial on a free loopback port.
pub fn realtime(extra: &[&str]) -> Config {
    let mut sets: Vec<String> = vec![
        "station.listen=\"127.0.0.1:0\"".into(),
        "grid.mesh=64".into(),
        "sim.duration=1000.0".into(),
        "output.plots=false".into(),
    ];
    sets.extend(extra.iter().map(|s| s.to_string()));
    Config::from_layers(None, &sets).unwrap()
}

/// A loopback port that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A plain HTTP/1.1 GET over a raw socket: the whole answer (head and body) as text.
pub fn http_get(addr: &str, path: &str) -> Option<String> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(std::time::Duration::from_secs(2)))
        .ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    Some(out)
}

/// GET `path` from an HTTP server on `addr`; the JSON body, if it answered.
pub fn http_get_json(addr: &str, path: &str) -> Option<serde_json::Value> {
    serde_json::from_str(http_get(addr, path)?.split("\r\n\r\n").nth(1)?).ok()
}

/// Polls `f` every 10 ms until it gives a value; panics naming `what` after `secs`.
pub fn wait_for<T>(what: &str, secs: u64, f: impl FnMut() -> Option<T>) -> T {
    poll(
        what,
        Duration::from_secs(secs),
        Duration::from_millis(10),
        f,
    )
}

/// Polls `cond` every 5 ms until it holds; panics naming `what` after `timeout` (real time).
pub fn eventually(what: &str, timeout: Duration, mut cond: impl FnMut() -> bool) {
    poll(what, timeout, Duration::from_millis(5), || {
        cond().then_some(())
    })
}

/// Calls `f` every `every` until it gives a value; panics naming `what` after `timeout`.
fn poll<T>(what: &str, timeout: Duration, every: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = std::time::Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(every);
    }
}

/// Advances the manual `clock` by `step` before each look at `cond`, polling every 5 ms, until
/// it holds; panics naming `what` after `timeout` (real time).
pub fn advance_until(
    clock: &swarmlab::station::time::Clock,
    step: Duration,
    what: &str,
    timeout: Duration,
    mut cond: impl FnMut() -> bool,
) {
    eventually(what, timeout, || {
        clock.advance(step);
        cond()
    });
}

/// The tick and the overruns of `st`'s tick clock.
fn tick_progress(st: &swarmlab::station::StationHandle) -> Option<(u64, u64)> {
    let s = st
        .call(swarmlab::station::trial::api::GetApiSnapshot)
        .ok()?;
    Some((s.status.tick, s.overruns))
}

/// Advances the manual clock of `st` one period at a time until `cond` holds; panics naming
/// `what` after `timeout` (real time). After each period it waits (bounded) for what that
/// period did: a tick that completes, or an overrun (a period skipped while a tick is in
/// flight). The clock is kept from running ahead of the real time since the call: the
/// simulated robots live in real time, and a station clock that outran them would find them
/// silent.
pub fn advance_ticks_until(
    st: &swarmlab::station::StationHandle,
    what: &str,
    timeout: Duration,
    mut cond: impl FnMut() -> bool,
) {
    let clock = st.clock();
    let period = Duration::from_secs_f64(1.0 / st.cfg.station.tick_hz);
    let (t0, start) = (std::time::Instant::now(), clock.now());
    while !cond() {
        assert!(t0.elapsed() < timeout, "timed out waiting for {what}");
        let ahead = (clock.now() + period).saturating_duration_since(start);
        if let Some(wait) = ahead.checked_sub(t0.elapsed()) {
            std::thread::sleep(wait);
        }
        let before = tick_progress(st);
        clock.advance(period);
        let t = std::time::Instant::now();
        while tick_progress(st) == before && t.elapsed() < Duration::from_secs(1) {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}
