//! The one writer of trial recordings: CSV files through the `csv` crate (headers from
//! [`super::schema`]), JSON-lines event logs, the resolved `config.toml` and `summary.json`.
//! The station's recorder flushes after every tick; headless trials every few ticks.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::events::EventLine;
use super::schema::{self, CommandRow, MetricsRow, PositionRow, TelemetryRow, TimingRow};

/// A write that failed, with the file it failed on.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    /// File name inside the recording (`metrics.csv`, ...).
    pub file: &'static str,
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

/// Which files a recording has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// Metrics, positions, timings, events.
    Headless,
    /// Also commands, telemetry and the link log.
    Station,
}

#[derive(Debug)]
struct CsvFile {
    name: &'static str,
    w: csv::Writer<File>,
}

impl CsvFile {
    fn create(dir: &Path, name: &'static str, header: &[&str]) -> Result<Self, WriteError> {
        let path = dir.join(name);
        let err = |source| WriteError {
            file: name,
            path: path.clone(),
            source,
        };
        let file = File::create(&path).map_err(err)?;
        let mut w = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(file);
        // buffered: the header reaches the disk with the first flush
        w.write_record(header).map_err(|e| err(e.into()))?;
        Ok(Self { name, w })
    }
}

#[derive(Debug)]
struct JsonLines {
    name: &'static str,
    w: BufWriter<File>,
}

/// An open recording directory.
#[derive(Debug)]
pub struct RecordingWriter {
    dir: PathBuf,
    metrics: CsvFile,
    positions: CsvFile,
    timings: CsvFile,
    commands: Option<CsvFile>,
    telemetry: Option<CsvFile>,
    events: JsonLines,
    links: Option<JsonLines>,
}

impl RecordingWriter {
    /// Creates `dir` and the files of `layout` (with their headers) and writes `config.toml`.
    pub fn create(dir: &Path, config_toml: &str, layout: Layout) -> Result<Self, WriteError> {
        let io = |file: &'static str| {
            let path = dir.join(file);
            move |source| WriteError { file, path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(schema::CONFIG))?;
        std::fs::write(dir.join(schema::CONFIG), config_toml).map_err(io(schema::CONFIG))?;
        let station = layout == Layout::Station;
        let lines = |name: &'static str| -> Result<JsonLines, WriteError> {
            let f = File::create(dir.join(name)).map_err(io(name))?;
            Ok(JsonLines {
                name,
                w: BufWriter::new(f),
            })
        };
        Ok(Self {
            metrics: CsvFile::create(dir, schema::METRICS, &schema::METRICS_HEADER)?,
            positions: CsvFile::create(dir, schema::POSITIONS, &schema::POSITIONS_HEADER)?,
            timings: CsvFile::create(dir, schema::TIMINGS, &schema::TIMINGS_HEADER)?,
            commands: station
                .then(|| CsvFile::create(dir, schema::COMMANDS, &schema::COMMANDS_HEADER))
                .transpose()?,
            telemetry: station
                .then(|| CsvFile::create(dir, schema::TELEMETRY, &schema::TELEMETRY_HEADER))
                .transpose()?,
            events: lines(schema::EVENTS)?,
            links: station.then(|| lines(schema::LINKS)).transpose()?,
            dir: dir.to_path_buf(),
        })
    }

    /// The recording's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn err(&self, file: &'static str, source: std::io::Error) -> WriteError {
        WriteError {
            file,
            path: self.dir.join(file),
            source,
        }
    }

    fn row<T: Serialize>(dir: &Path, f: &mut CsvFile, row: &T) -> Result<(), WriteError> {
        f.w.serialize(row).map_err(|e| WriteError {
            file: f.name,
            path: dir.join(f.name),
            source: e.into(),
        })
    }

    pub fn metrics(&mut self, r: MetricsRow) -> Result<(), WriteError> {
        Self::row(&self.dir, &mut self.metrics, &r.rounded())
    }

    pub fn position<K: Serialize>(&mut self, r: PositionRow<K>) -> Result<(), WriteError> {
        Self::row(&self.dir, &mut self.positions, &r.rounded())
    }

    pub fn timing(&mut self, r: TimingRow) -> Result<(), WriteError> {
        Self::row(&self.dir, &mut self.timings, &r.rounded())
    }

    /// A command row (ignored by a headless recording, which has no commands file).
    pub fn command(&mut self, r: CommandRow) -> Result<(), WriteError> {
        match &mut self.commands {
            Some(f) => Self::row(&self.dir, f, &r.rounded()),
            None => Ok(()),
        }
    }

    /// A telemetry row (ignored by a headless recording).
    pub fn telemetry(&mut self, r: TelemetryRow) -> Result<(), WriteError> {
        match &mut self.telemetry {
            Some(f) => Self::row(&self.dir, f, &r.rounded()),
            None => Ok(()),
        }
    }

    /// An event: deterministic ones to `events.jsonl` (flushed at once), the others to
    /// `links.jsonl` (or `events.jsonl` in a headless recording).
    pub fn event(&mut self, e: &EventLine) -> Result<(), WriteError> {
        let deterministic = e.event.deterministic();
        let line = serde_json::to_string(e).unwrap_or_default();
        let f = match (&mut self.links, deterministic) {
            (Some(l), false) => l,
            _ => &mut self.events,
        };
        let name = f.name;
        let r =
            writeln!(f.w, "{line}").and_then(|_| if deterministic { f.w.flush() } else { Ok(()) });
        r.map_err(|e| self.err(name, e))
    }

    /// Flushes every file (the end of a tick).
    pub(crate) fn flush(&mut self) -> Result<(), WriteError> {
        let dir = self.dir.clone();
        let csv_err = |name: &'static str| {
            let path = dir.join(name);
            move |source| WriteError {
                file: name,
                path,
                source,
            }
        };
        for f in [
            Some(&mut self.metrics),
            Some(&mut self.positions),
            self.commands.as_mut(),
            Some(&mut self.timings),
            self.telemetry.as_mut(),
        ]
        .into_iter()
        .flatten()
        {
            f.w.flush().map_err(csv_err(f.name))?;
        }
        for f in [Some(&mut self.events), self.links.as_mut()]
            .into_iter()
            .flatten()
        {
            f.w.flush().map_err(csv_err(f.name))?;
        }
        Ok(())
    }

    /// Writes `summary.json` (pretty-printed).
    pub(crate) fn write_summary(dir: &Path, summary: &serde_json::Value) -> Result<(), WriteError> {
        let path = dir.join(schema::SUMMARY);
        let text = serde_json::to_string_pretty(summary).unwrap_or_default();
        std::fs::write(&path, text).map_err(|source| WriteError {
            file: schema::SUMMARY,
            path,
            source,
        })
    }
}
