//! Recorder actor: writes a trial directory as the trial runs, appended and flushed every tick.
//!
//! Deterministic in lockstep (compared byte for byte by the tests): `config.toml`,
//! `metrics.csv`, `positions.csv` (agents, robots, references; metres; robots with their
//! heading in `theta_rad`), `commands.csv`,
//! `events.jsonl`. Wall-clock dependent, kept apart: `timings.csv`, `telemetry.csv`,
//! `links.jsonl`.
//!
//! A failed write (disk full, I/O error) is reported once: to the trial
//! ([`RecordingFailed`]), as a `recording_failed` event in `events.jsonl` if that file still
//! takes it, and on stderr; the recorder then stops writing and the trial goes on.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

use actix::prelude::*;

/// One robot's command and tracking state at a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandRow {
    pub robot_id: u16,
    pub v: f64,
    pub omega: f64,
    pub wheels: [f64; 2],
    pub tracking_error_m: f64,
    pub clamped: bool,
}

/// Everything recorded about one tick.
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct RecordTick {
    pub seq: u64,
    pub t: f64,
    pub l2_error_sq: f64,
    pub ebar_pct: f64,
    pub kl: f64,
    pub min_robot_distance_m: f64,
    /// (kind, index, x_m, y_m, heading): kind is "agent", "robot" (with its heading, rad)
    /// or "ref".
    pub positions: Vec<(&'static str, u32, f64, f64, Option<f64>)>,
    pub commands: Vec<CommandRow>,
    /// Wall-clock figures (timings.csv): controller compute and tick latency, microseconds.
    pub compute_us: f64,
    pub latency_us: f64,
    /// Wall time since the previous tick fired (0 for the first), microseconds.
    pub interval_us: f64,
}

/// An event for events.jsonl (`deterministic`) or links.jsonl.
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct RecordEvent {
    pub tick: u64,
    pub kind: String,
    pub detail: serde_json::Value,
    pub deterministic: bool,
}

/// A telemetry row.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct RecordTelemetry {
    pub tick: u64,
    pub robot_id: u16,
    pub telemetry: swarmlab_protocol::Telemetry,
    pub rtt_us: Option<f64>,
}

/// To the trial: the recording failed (sent once, for the first failed write).
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct RecordingFailed {
    pub error: String,
}

/// Flush and close all files.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct CloseRecording;

#[derive(Debug)]
struct Files {
    metrics: BufWriter<File>,
    positions: BufWriter<File>,
    commands: BufWriter<File>,
    events: BufWriter<File>,
    links: BufWriter<File>,
    timings: BufWriter<File>,
    telemetry: BufWriter<File>,
}

/// The recorder; a failed write disables it and is reported once.
#[derive(Debug)]
pub struct Recorder {
    dir: PathBuf,
    files: Option<Files>,
    positions_every: u64,
    errors: u64,
    last_tick: u64,
    report: Option<Recipient<RecordingFailed>>,
}

/// A write error with the file it happened on.
type FileError = (&'static str, std::io::Error);

fn on(name: &'static str) -> impl Fn(std::io::Error) -> FileError {
    move |e| (name, e)
}

impl Recorder {
    /// Creates the directory and its files; writes `config.toml`.
    pub fn create(
        dir: PathBuf,
        config_toml: &str,
        positions_every: usize,
    ) -> std::io::Result<Self> {
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join("config.toml"), config_toml)?;
        let f = |name: &str, header: &str| -> std::io::Result<BufWriter<File>> {
            let mut w = BufWriter::new(File::create(dir.join(name))?);
            if !header.is_empty() {
                writeln!(w, "{header}")?;
            }
            Ok(w)
        };
        let files = Files {
            metrics: f(
                "metrics.csv",
                "tick,t,l2_error_sq,ebar_pct,kl,min_robot_distance_m",
            )?,
            positions: f("positions.csv", "tick,t,kind,index,x_m,y_m,theta_rad")?,
            commands: f(
                "commands.csv",
                "tick,robot,v_m_s,omega_rad_s,wheel_l,wheel_r,tracking_error_m,clamped",
            )?,
            events: f("events.jsonl", "")?,
            links: f("links.jsonl", "")?,
            timings: f("timings.csv", "tick,compute_us,latency_us,interval_us")?,
            telemetry: f(
                "telemetry.csv",
                "tick,robot,ack_seq,t_ms,wheel_l,wheel_r,battery_v,link_quality,rx_errors,rtt_us",
            )?,
        };
        Ok(Self {
            dir,
            files: Some(files),
            positions_every: positions_every.max(1) as u64,
            errors: 0,
            last_tick: 0,
            report: None,
        })
    }

    /// Reports the first failed write to `trial`.
    pub fn reporting_to(mut self, trial: Recipient<RecordingFailed>) -> Self {
        self.report = Some(trial);
        self
    }

    /// Disables the recorder; the first failure is reported (trial, events.jsonl, stderr).
    fn fail(&mut self, (name, e): FileError) {
        self.errors += 1;
        let Some(mut f) = self.files.take() else {
            return;
        };
        let error = format!("cannot write {}: {e}", self.dir.join(name).display());
        tracing::error!(%error, tick = self.last_tick, "recorder: recording stopped");
        let line = serde_json::json!({"tick": self.last_tick, "event": "recording_failed", "detail": {"file": name, "error": e.to_string()}});
        if name != "events.jsonl" {
            let _ = writeln!(f.events, "{line}").and_then(|_| f.events.flush());
        }
        if let Some(r) = &self.report {
            r.do_send(RecordingFailed { error });
        }
    }

    fn write_tick(&mut self, r: &RecordTick) -> Result<(), FileError> {
        let every = self.positions_every;
        self.last_tick = r.seq;
        let Some(f) = self.files.as_mut() else {
            return Ok(());
        };
        writeln!(
            f.metrics,
            "{},{:.4},{:.9e},{:.6},{:.9e},{:.6}",
            r.seq, r.t, r.l2_error_sq, r.ebar_pct, r.kl, r.min_robot_distance_m
        )
        .map_err(on("metrics.csv"))?;
        if r.seq % every == 0 {
            for (kind, i, x, y, theta) in &r.positions {
                write!(
                    f.positions,
                    "{},{:.4},{kind},{i},{x:.6},{y:.6},",
                    r.seq, r.t
                )
                .map_err(on("positions.csv"))?;
                match theta {
                    Some(th) => writeln!(f.positions, "{th:.5}"),
                    None => writeln!(f.positions),
                }
                .map_err(on("positions.csv"))?;
            }
        }
        for c in &r.commands {
            writeln!(
                f.commands,
                "{},{},{:.6},{:.6},{:.6},{:.6},{:.6},{}",
                r.seq,
                c.robot_id,
                c.v,
                c.omega,
                c.wheels[0],
                c.wheels[1],
                c.tracking_error_m,
                c.clamped as u8
            )
            .map_err(on("commands.csv"))?;
        }
        writeln!(
            f.timings,
            "{},{:.1},{:.1},{:.1}",
            r.seq, r.compute_us, r.latency_us, r.interval_us
        )
        .map_err(on("timings.csv"))?;
        f.metrics.flush().map_err(on("metrics.csv"))?;
        f.positions.flush().map_err(on("positions.csv"))?;
        f.commands.flush().map_err(on("commands.csv"))?;
        f.timings.flush().map_err(on("timings.csv"))?;
        f.telemetry.flush().map_err(on("telemetry.csv"))?;
        f.links.flush().map_err(on("links.jsonl"))
    }
}

impl Actor for Recorder {
    type Context = Context<Self>;
}

impl Handler<RecordTick> for Recorder {
    type Result = ();
    fn handle(&mut self, msg: RecordTick, _: &mut Context<Self>) {
        if let Err(e) = self.write_tick(&msg) {
            self.fail(e);
        }
    }
}

impl Handler<RecordEvent> for Recorder {
    type Result = ();
    fn handle(&mut self, msg: RecordEvent, _: &mut Context<Self>) {
        let Some(f) = self.files.as_mut() else { return };
        let line = serde_json::json!({"tick": msg.tick, "event": msg.kind, "detail": msg.detail});
        let (w, name) = if msg.deterministic {
            (&mut f.events, "events.jsonl")
        } else {
            (&mut f.links, "links.jsonl")
        };
        let r = writeln!(w, "{line}")
            .and_then(|_| w.flush())
            .map_err(on(name));
        if let Err(e) = r {
            self.fail(e);
        }
    }
}

impl Handler<RecordTelemetry> for Recorder {
    type Result = ();
    fn handle(&mut self, m: RecordTelemetry, _: &mut Context<Self>) {
        let Some(f) = self.files.as_mut() else { return };
        let t = m.telemetry;
        let r = writeln!(
            f.telemetry,
            "{},{},{},{},{:.4},{:.4},{:.3},{},{},{}",
            m.tick,
            m.robot_id,
            t.ack_seq,
            t.t_ms,
            t.wheel_speed_rad_s[0],
            t.wheel_speed_rad_s[1],
            t.battery_v,
            t.link_quality,
            t.rx_errors,
            m.rtt_us.map(|v| format!("{v:.0}")).unwrap_or_default()
        )
        .map_err(on("telemetry.csv"));
        if let Err(e) = r {
            self.fail(e);
        }
    }
}

impl Handler<CloseRecording> for Recorder {
    type Result = ();
    fn handle(&mut self, _: CloseRecording, ctx: &mut Context<Self>) {
        if let Some(mut f) = self.files.take() {
            for w in [
                &mut f.metrics,
                &mut f.positions,
                &mut f.commands,
                &mut f.events,
                &mut f.links,
                &mut f.timings,
                &mut f.telemetry,
            ] {
                let _ = w.flush();
            }
        }
        ctx.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(seq: u64) -> RecordTick {
        RecordTick {
            seq,
            t: seq as f64 * 0.01,
            l2_error_sq: 1.0,
            ebar_pct: 50.0,
            kl: 0.1,
            min_robot_distance_m: 0.5,
            positions: vec![("agent", 0, 0.1, 0.2, None)],
            commands: vec![],
            compute_us: 100.0,
            latency_us: 200.0,
            interval_us: 50_000.0,
        }
    }

    #[test]
    #[cfg(unix)]
    fn a_full_disk_is_reported_once_and_stops_the_recording() {
        let dir = tempfile::tempdir().unwrap();
        // metrics.csv on a device that always answers ENOSPC
        std::os::unix::fs::symlink("/dev/full", dir.path().join("metrics.csv")).unwrap();
        let mut rec = Recorder::create(dir.path().into(), "name = \"x\"\n", 1).unwrap();
        for seq in 0..5 {
            if let Err(e) = rec.write_tick(&tick(seq)) {
                rec.fail(e);
            }
        }
        assert_eq!(
            rec.errors, 1,
            "only the first write failed; then it stopped"
        );
        assert!(rec.files.is_none());
        let events = std::fs::read_to_string(dir.path().join("events.jsonl")).unwrap();
        let lines: Vec<&str> = events.lines().collect();
        assert_eq!(lines.len(), 1, "{events}");
        let v: serde_json::Value = serde_json::from_str(lines[0]).unwrap();
        assert_eq!(v["event"], "recording_failed");
        assert_eq!(v["detail"]["file"], "metrics.csv");
        assert!(
            v["detail"]["error"]
                .as_str()
                .unwrap()
                .contains("No space left"),
            "{v}"
        );
    }

    #[test]
    fn every_tick_is_flushed_with_its_interval() {
        let dir = tempfile::tempdir().unwrap();
        let mut rec = Recorder::create(dir.path().into(), "", 1).unwrap();
        for seq in 0..3 {
            rec.write_tick(&tick(seq)).unwrap();
        }
        // flushed: readable while the recorder is still open
        let timings = std::fs::read_to_string(dir.path().join("timings.csv")).unwrap();
        assert_eq!(
            timings.lines().collect::<Vec<_>>(),
            [
                "tick,compute_us,latency_us,interval_us",
                "0,100.0,200.0,50000.0",
                "1,100.0,200.0,50000.0",
                "2,100.0,200.0,50000.0"
            ]
        );
        assert_eq!(rec.errors, 0);
    }
}
