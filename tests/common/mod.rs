//! Helpers of the station integration tests: small lockstep configs and raw TCP clients.
#![allow(dead_code)]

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

pub fn hello(id: u16) -> String {
    format!(
        "{{\"type\":\"hello\",\"robot_id\":{id},\"firmware\":\"test\",\"protocol\":1,\"wheel_radius_m\":0.028,\"axle_length_m\":0.085,\"max_wheel_speed_rad_s\":14.0}}\n"
    )
}
