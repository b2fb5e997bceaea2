//! Real processes for the out-of-process robot tests: `swarmlab serve` and `swarmlab robot-sim`
//! children (killed when dropped), a raw HTTP client for the API, and the figures the tests
//! read back from a station recording (commands per robot, robot tracks, events, final E).
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde_json::Value;

/// The fleet secret the station and its robot-sims share in these tests.
pub const SECRET: &str = "out-of-process-robots-test-secret";

/// One real-time station of these tests at a time (each is a few processes at 20 Hz; run
/// together on a loaded machine they would mostly measure each other).
pub fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// A child process, killed (SIGKILL) and reaped when dropped.
pub struct Proc {
    pub child: Child,
    pub log: PathBuf,
}

impl Proc {
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Its stderr so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

fn spawn(dir: &Path, name: &str, args: &[String]) -> Proc {
    let log = dir.join(format!("{name}.log"));
    let err = std::fs::File::create(&log).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_swarmlab"))
        .args(args)
        .current_dir(dir)
        .env("SWARMLAB__LINK__FLEET_SECRET", SECRET)
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .unwrap();
    Proc { child, log }
}

/// A loopback port that is free, and so is the next one (the default pose port).
pub fn free_pair() -> u16 {
    loop {
        let p = super::free_port();
        if p < u16::MAX && std::net::TcpListener::bind(("127.0.0.1", p + 1)).is_ok() {
            return p;
        }
    }
}

/// `swarmlab serve SCENARIO` on `http`, robots on `robot_port` (poses on the next port), no
/// in-process robots, recordings under `dir/data`; `extra` are more `--set` overrides.
pub fn serve(dir: &Path, http: &str, robot_port: u16, scenario: &Path, extra: &[&str]) -> Proc {
    let mut args: Vec<String> = vec![
        "serve".into(),
        scenario.display().to_string(),
        "--bind".into(),
        http.into(),
        "--scenarios".into(),
        super::repo().join("config/scenarios").display().to_string(),
    ];
    let data = dir.join("data").display().to_string();
    let sets = [
        format!("station.listen=\"127.0.0.1:{robot_port}\""),
        "station.spawn_sim_robots=false".into(),
        "station.connect_timeout_s=60".into(),
        format!("station.data_root={data:?}"),
    ];
    for s in sets.iter().map(String::as_str).chain(extra.iter().copied()) {
        args.push("--set".into());
        args.push(s.into());
    }
    spawn(dir, "serve", &args)
}

/// `swarmlab robot-sim --id ID --station 127.0.0.1:PORT` plus `extra` flags.
pub fn robot_sim(dir: &Path, id: u16, robot_port: u16, extra: &[&str]) -> Proc {
    let mut args: Vec<String> = vec![
        "robot-sim".into(),
        "--id".into(),
        id.to_string(),
        "--station".into(),
        format!("127.0.0.1:{robot_port}"),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    spawn(dir, &format!("robot-{id}"), &args)
}

pub use super::wait_for;

/// One HTTP/1.1 request over a raw socket: the status code and the body as JSON.
pub fn http(addr: &str, method: &str, path: &str, body: Option<&Value>) -> Option<(u16, Value)> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    let code = out.split(' ').nth(1)?.parse().ok()?;
    let v = serde_json::from_str(out.split("\r\n\r\n").nth(1)?).unwrap_or(Value::Null);
    Some((code, v))
}

/// `GET /api/v1/status`.
pub fn status(addr: &str) -> Value {
    http(addr, "GET", "/api/v1/status", None)
        .map(|(_, v)| v)
        .unwrap_or(Value::Null)
}

/// Robot `id` in a status.
pub fn robot(st: &Value, id: u16) -> Value {
    st["robots"]
        .as_array()
        .and_then(|r| {
            r.iter()
                .find(|r| r["id"].as_str().and_then(|s| s.parse().ok()) == Some(id))
                .cloned()
        })
        .unwrap_or(Value::Null)
}

/// The recording of trial `id` under `dir/data`.
pub fn recording(dir: &Path, id: &str) -> PathBuf {
    dir.join("data").join(id)
}

/// The only trial recording under `dir/data`.
pub fn only_recording(dir: &Path) -> PathBuf {
    let dirs: Vec<PathBuf> = std::fs::read_dir(dir.join("data"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.join("metrics.csv").exists())
        .collect();
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    dirs[0].clone()
}

/// A CSV file's rows as maps from column name to text.
pub fn rows(path: &Path) -> Vec<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let mut lines = text.lines();
    let Some(head) = lines.next() else {
        return Vec::new();
    };
    let names: Vec<&str> = head.split(',').collect();
    lines
        .filter(|l| !l.is_empty())
        .map(|l| {
            names
                .iter()
                .zip(l.split(','))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

fn num(r: &BTreeMap<String, String>, k: &str) -> f64 {
    r.get(k).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN)
}

/// Ticks the trial ran (metrics.csv rows).
pub fn ticks(rec: &Path) -> usize {
    rows(&rec.join("metrics.csv")).len()
}

/// Per robot: the ticks it was commanded and each command's tracking error.
pub fn commands(rec: &Path) -> BTreeMap<u16, Vec<(u64, f64)>> {
    let mut out: BTreeMap<u16, Vec<(u64, f64)>> = BTreeMap::new();
    for r in rows(&rec.join("commands.csv")) {
        let id = num(&r, "robot") as u16;
        out.entry(id)
            .or_default()
            .push((num(&r, "tick") as u64, num(&r, "tracking_error_m")));
    }
    out
}

/// Robot `id`'s estimated track (tick, x, y) from positions.csv (`kind` robot or ref).
pub fn track(rec: &Path, kind: &str, id: u16) -> Vec<(u64, f64, f64)> {
    rows(&rec.join("positions.csv"))
        .iter()
        .filter(|r| r.get("kind").map(String::as_str) == Some(kind))
        .filter(|r| r.get("index") == Some(&id.to_string()))
        .map(|r| (num(r, "tick") as u64, num(r, "x_m"), num(r, "y_m")))
        .collect()
}

/// How far a track got from its first point, metres.
pub fn reach(track: &[(u64, f64, f64)]) -> f64 {
    let Some(&(_, x0, y0)) = track.first() else {
        return 0.0;
    };
    track
        .iter()
        .map(|(_, x, y)| (x - x0).hypot(y - y0))
        .fold(0.0, f64::max)
}

/// The median of `v`.
pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// events.jsonl as JSON values.
pub fn events(rec: &Path) -> Vec<Value> {
    std::fs::read_to_string(rec.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// The first `kind` event of robot `id` at or after tick `from`: its tick.
pub fn event_tick(rec: &Path, kind: &str, id: u16, from: u64) -> Option<u64> {
    events(rec)
        .iter()
        .filter(|e| e["event"] == kind && e["detail"]["robot"] == id)
        .filter_map(|e| e["tick"].as_u64())
        .find(|t| *t >= from)
}

/// summary.json's final E, percent.
pub fn final_ebar(rec: &Path) -> f64 {
    super::read_json(&rec.join("summary.json"))["final_ebar_pct"]
        .as_f64()
        .unwrap()
}

/// The in-process trial of the same scenario and seed: `swarmlab trial run SCENARIO
/// --robots K` (lockstep, the station's own simulated robots) with `sets`; its final E.
pub fn in_process_ebar(dir: &Path, scenario: &Path, robots: usize, sets: &[&str]) -> f64 {
    let out = dir.join("in-process");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_swarmlab"));
    cmd.args(["trial", "run"])
        .arg(scenario)
        .arg("--out")
        .arg(&out)
        .args(["--robots", &robots.to_string(), "--quiet"])
        .current_dir(dir)
        .env_remove("RUST_LOG");
    for s in sets {
        cmd.args(["--set", s]);
    }
    let o = cmd.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    final_ebar(&out)
}

/// `GET /api/v1/health` answered 200.
pub fn http_get_ok(addr: &str) -> Option<()> {
    http(addr, "GET", "/api/v1/health", None).and_then(|(c, _)| (c == 200).then_some(()))
}

/// `serve SCENARIO` with `sets` and robot-sims 1..=`k`: the first trial (it starts once they
/// are connected) run to its end; its recording, the station and the robot-sims (robot `i`
/// at index `i - 1`).
pub fn first_trial(
    dir: &Path,
    api: &str,
    port: u16,
    scenario: &Path,
    sets: &[&str],
    k: u16,
) -> (PathBuf, Proc, Vec<Proc>) {
    let station = serve(dir, api, port, scenario, sets);
    wait_for("the API answers", 60, || http_get_ok(api));
    let sims: Vec<Proc> = (1..=k).map(|id| robot_sim(dir, id, port, &[])).collect();
    wait_for("the first trial ends", 180, || {
        let st = status(api);
        (st["state"] == "idle" && st["tick"].as_u64() > Some(0)).then_some(())
    });
    (only_recording(dir), station, sims)
}

/// Robots 1..=`k` of the recording were commanded in at least 90 % of the ticks and moved at
/// least 0.1 m (50 times the camera noise: it was driven, not jittered); one line of figures per
/// robot.
pub fn steered(rec: &Path, k: u16) -> Vec<String> {
    let (ticks, cmds) = (ticks(rec), commands(rec));
    let mut report = Vec::new();
    for id in 1..=k {
        let c = cmds.get(&id).cloned().unwrap_or_default();
        let moved = reach(&track(rec, "robot", id));
        let err = median(c.iter().map(|c| c.1).collect());
        let n = c.len();
        report.push(format!(
            "robot {id}: {n}/{ticks} ticks commanded, moved {moved:.3} m, \
             median tracking error {err:.3} m"
        ));
        assert!(n as f64 >= 0.9 * ticks as f64, "{report:?}");
        assert!(moved >= 0.1, "{report:?}");
    }
    report
}

/// The closed loop with four robot-sims (`serve` with `camera_sets`, the scenario
/// monomodal regulation): every robot commanded in at least 90 % of the ticks, moved at least
/// 0.2 m, final E within 1.5 points of the in-process trial of the same scenario and seed;
/// then a robot-sim killed and restarted mid-trial ([`lost_and_found`]).
pub fn closed_loop(camera_sets: &[&str]) {
    let _one = one_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let (port, api) = (free_pair(), format!("127.0.0.1:{}", super::free_port()));
    let scenario = super::scenario("monomodal-regulation");
    let trial = ["grid.mesh=64", "sim.duration=4", "output.plots=false"];
    let sets: Vec<&str> = trial.iter().chain(camera_sets).copied().collect();
    let (rec, _station, mut sims) = first_trial(dir.path(), &api, port, &scenario, &sets, 4);
    let ebar = final_ebar(&rec);
    let reference = in_process_ebar(dir.path(), &scenario, 4, &sets);
    let report = steered(&rec, 4);
    assert!(
        (ebar - reference).abs() <= 1.5,
        "final E {ebar:.2} % with robot-sims, {reference:.2} % in process: {report:?}"
    );
    eprintln!("{report:#?}\nfinal E {ebar:.2} % (in process {reference:.2} %)");
    lost_and_found(dir.path(), &api, port, &mut sims);
}

/// A second trial: robot-sim 2 killed mid-trial is lost with its reference virtual, restarted
/// it is observed and steered again.
fn lost_and_found(dir: &Path, api: &str, port: u16, sims: &mut [Proc]) {
    let body = serde_json::json!({
        "scenario": "monomodal-regulation",
        "overrides": ["grid.mesh=64", "sim.duration=1000", "output.plots=false"],
    });
    let (code, started) = http(api, "POST", "/api/v1/trials", Some(&body)).unwrap();
    assert_eq!(code, 201, "{started}");
    let id = started["id"].as_str().unwrap().to_string();
    let rec = recording(dir, &id);
    wait_for("the second trial runs", 60, || {
        let st = status(api);
        (st["state"] == "running" && st["tick"].as_u64() > Some(20)).then_some(())
    });
    sims[1].kill();
    let lost = wait_for("robot 2 lost", 20, || event_tick(&rec, "robot_lost", 2, 1));
    let st = status(api);
    assert_eq!(robot(&st, 2)["connected"], false, "{st}");
    // its reference goes on as a virtual agent while the robot is not commanded
    wait_for("ten ticks without robot 2", 30, || {
        (status(api)["tick"].as_u64() > Some(lost + 10)).then_some(())
    });
    sims[1] = robot_sim(dir, 2, port, &[]);
    let found = wait_for("robot 2 found", 30, || {
        event_tick(&rec, "robot_found", 2, lost)
    });
    let gap: Vec<u64> = commands(&rec)[&2]
        .iter()
        .map(|c| c.0)
        .filter(|t| *t > lost && *t < found)
        .collect();
    assert!(gap.is_empty(), "commanded while lost: {gap:?}");
    let refs: Vec<_> = track(&rec, "ref", 2)
        .into_iter()
        .filter(|(t, _, _)| *t >= lost && *t <= found)
        .collect();
    assert!(
        refs.len() > 5,
        "its reference is still in the swarm: {refs:?}"
    );
    wait_for("robot 2 observed and steered again", 30, || {
        let st = status(api);
        let again = commands(&rec)[&2].iter().filter(|c| c.0 > found).count();
        (robot(&st, 2)["observed"] == true && again >= 20).then_some(())
    });
    let after: Vec<_> = track(&rec, "robot", 2)
        .into_iter()
        .filter(|(t, _, _)| *t > found)
        .collect();
    assert!(reach(&after) > 0.01, "robot 2 moves again: {after:?}");
    let (code, v) = http(api, "POST", &format!("/api/v1/trials/{id}/stop"), None).unwrap();
    assert_eq!(code, 200, "{v}");
}
