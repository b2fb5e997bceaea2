//! Recorder actor: writes a trial directory as the trial runs, appended and flushed every tick.
//!
//! Deterministic in lockstep (compared byte for byte by the tests): `config.toml`,
//! `metrics.csv`, `positions.csv` (agents, robots, references; metres; robots with their
//! heading in `theta_rad`), `commands.csv`,
//! `events.jsonl`. Wall-clock dependent, kept apart: `timings.csv`, `telemetry.csv`,
//! `links.jsonl`.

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

/// The recorder; a failed write disables it and is reported once on stderr.
#[derive(Debug)]
pub struct Recorder {
    dir: PathBuf,
    files: Option<Files>,
    positions_every: u64,
    errors: u64,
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
            timings: f("timings.csv", "tick,compute_us,latency_us")?,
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
        })
    }

    fn fail(&mut self, e: std::io::Error) {
        self.errors += 1;
        if self.errors == 1 {
            eprintln!("recorder: cannot write {}: {e}", self.dir.display());
        }
        self.files = None;
    }

    fn write_tick(&mut self, r: &RecordTick) -> std::io::Result<()> {
        let every = self.positions_every;
        let Some(f) = self.files.as_mut() else {
            return Ok(());
        };
        writeln!(
            f.metrics,
            "{},{:.4},{:.9e},{:.6},{:.9e},{:.6}",
            r.seq, r.t, r.l2_error_sq, r.ebar_pct, r.kl, r.min_robot_distance_m
        )?;
        if r.seq % every == 0 {
            for (kind, i, x, y, theta) in &r.positions {
                write!(
                    f.positions,
                    "{},{:.4},{kind},{i},{x:.6},{y:.6},",
                    r.seq, r.t
                )?;
                match theta {
                    Some(th) => writeln!(f.positions, "{th:.5}")?,
                    None => writeln!(f.positions)?,
                }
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
            )?;
        }
        writeln!(
            f.timings,
            "{},{:.1},{:.1}",
            r.seq, r.compute_us, r.latency_us
        )?;
        f.metrics.flush()?;
        f.positions.flush()?;
        f.commands.flush()?;
        f.timings.flush()?;
        f.telemetry.flush()?;
        f.links.flush()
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
        let w = if msg.deterministic {
            &mut f.events
        } else {
            &mut f.links
        };
        let r = writeln!(w, "{line}").and_then(|_| w.flush());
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
        );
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
