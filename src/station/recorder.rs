//! Recorder actor: writes a trial directory with the recording writer as the trial runs,
//! appended and flushed every tick (the schema: `crate::recording::schema`; the tables as CSV
//! or Parquet, `recording.format`), and finished when the trial ends.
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

use std::path::PathBuf;

use actix::prelude::*;

use crate::recording::schema::{
    CommandRow, MetricsRow, PositionRow, TelemetryRow, TimingRow, EVENTS,
};
use crate::recording::{Event, EventLine, Layout, RecordingFormat, RecordingWriter, WriteError};

/// Everything recorded about one tick.
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct RecordTick {
    pub metrics: MetricsRow,
    /// Agents, robots (with their heading) and references; empty on ticks without positions.
    pub positions: Vec<PositionRow<&'static str>>,
    pub commands: Vec<CommandRow>,
    /// Wall-clock figures (timings.csv).
    pub timing: TimingRow,
}

/// An event for events.jsonl or links.jsonl (as [`Event::deterministic`] says).
#[derive(Debug, Clone, Message)]
#[rtype(result = "()")]
pub struct RecordEvent(pub EventLine);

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
    /// The recording's directory (which trial's recording failed).
    pub dir: PathBuf,
    pub error: String,
}

/// Flush and close all files.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct CloseRecording;

/// The recorder; a failed write disables it and is reported once.
#[derive(Debug)]
pub struct Recorder {
    dir: PathBuf,
    files: Option<RecordingWriter>,
    positions_every: u64,
    errors: u64,
    last_tick: u64,
    report: Option<Recipient<RecordingFailed>>,
}

impl Recorder {
    /// Creates the directory and its files (tables in `format`); writes `config.toml`.
    pub fn create(
        dir: PathBuf,
        config_toml: &str,
        positions_every: usize,
        format: RecordingFormat,
    ) -> Result<Self, WriteError> {
        let files = RecordingWriter::create(&dir, config_toml, Layout::Station, format)?;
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
    fn fail(&mut self, e: WriteError) {
        self.errors += 1;
        let Some(mut f) = self.files.take() else {
            return;
        };
        let error = e.to_string();
        tracing::error!(%error, tick = self.last_tick, dir = %self.dir.display(), "recorder: recording stopped");
        if e.file != EVENTS {
            let line = EventLine {
                tick: self.last_tick,
                event: Event::RecordingFailed {
                    file: e.file.into(),
                    error: e.source.to_string(),
                },
            };
            let _ = f.event(&line);
        }
        if let Some(r) = &self.report {
            r.do_send(RecordingFailed {
                dir: self.dir.clone(),
                error,
            });
        }
    }

    fn write_tick(&mut self, r: &RecordTick) -> Result<(), WriteError> {
        let every = self.positions_every;
        self.last_tick = r.metrics.tick;
        let Some(f) = self.files.as_mut() else {
            return Ok(());
        };
        f.metrics(r.metrics)?;
        if r.metrics.tick.is_multiple_of(every) {
            for p in &r.positions {
                f.position(p.clone())?;
            }
        }
        for c in &r.commands {
            f.command(*c)?;
        }
        f.timing(r.timing)?;
        f.flush()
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
        if let Err(e) = f.event(&msg.0) {
            self.fail(e);
        }
    }
}

impl Handler<RecordTelemetry> for Recorder {
    type Result = ();
    fn handle(&mut self, m: RecordTelemetry, _: &mut Context<Self>) {
        let Some(f) = self.files.as_mut() else { return };
        let t = m.telemetry;
        let r = f.telemetry(TelemetryRow {
            tick: m.tick,
            robot: m.robot_id,
            ack_seq: t.ack_seq,
            t_ms: u64::from(t.t_ms),
            wheel_l: f64::from(t.wheel_speed_rad_s[0]),
            wheel_r: f64::from(t.wheel_speed_rad_s[1]),
            battery_v: f64::from(t.battery_v),
            link_quality: t.link_quality,
            rx_errors: t.rx_errors,
            rtt_us: m.rtt_us,
        });
        if let Err(e) = r {
            self.fail(e);
        }
    }
}

impl Handler<CloseRecording> for Recorder {
    type Result = ();
    fn handle(&mut self, _: CloseRecording, ctx: &mut Context<Self>) {
        if let Some(mut f) = self.files.take() {
            if let Err(e) = f.finish() {
                tracing::error!(error = %e, dir = %self.dir.display(), "recorder: the recording could not be finished");
            }
        }
        ctx.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tick(seq: u64) -> RecordTick {
        let t = seq as f64 * 0.01;
        RecordTick {
            metrics: MetricsRow {
                tick: seq,
                t,
                l2_error_sq: 1.0,
                ebar_pct: 50.0,
                kl: 0.1,
                min_robot_distance_m: Some(0.5),
            },
            positions: vec![PositionRow {
                tick: seq,
                t,
                kind: "agent",
                index: 0,
                x_m: 0.1,
                y_m: Some(0.2),
                z_m: None,
                theta_rad: None,
            }],
            commands: vec![],
            timing: TimingRow {
                tick: seq,
                compute_us: 100.0,
                latency_us: Some(200.0),
                interval_us: Some(50_000.0),
                skipped_periods: Some(0),
            },
        }
    }

    #[test]
    #[cfg(unix)]
    fn a_full_disk_is_reported_once_and_stops_the_recording() {
        let dir = tempfile::tempdir().unwrap();
        // metrics.csv on a device that always answers ENOSPC
        std::os::unix::fs::symlink("/dev/full", dir.path().join("metrics.csv")).unwrap();
        let mut rec =
            Recorder::create(dir.path().into(), "name = \"x\"\n", 1, RecordingFormat::Csv).unwrap();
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
        let mut rec = Recorder::create(dir.path().into(), "", 1, RecordingFormat::Csv).unwrap();
        for seq in 0..3 {
            rec.write_tick(&tick(seq)).unwrap();
        }
        // flushed: readable while the recorder is still open
        let timings = std::fs::read_to_string(dir.path().join("timings.csv")).unwrap();
        assert_eq!(
            timings.lines().collect::<Vec<_>>(),
            [
                "tick,compute_us,latency_us,interval_us,skipped_periods",
                "0,100.0,200.0,50000.0,0",
                "1,100.0,200.0,50000.0,0",
                "2,100.0,200.0,50000.0,0"
            ]
        );
        assert_eq!(rec.errors, 0);
    }
}
