//! The one writer of trial recordings: the tables (columns from [`super::schema`]) as CSV files
//! through the `csv` crate or as Parquet files ([`super::parquet`]), as the recording's
//! [`RecordingFormat`] says; JSON-lines event logs, the resolved `config.toml` and `summary.json`.
//! The station's recorder flushes after every tick; headless trials every few ticks. A CSV
//! table is on disk at every flush, a Parquet table at its row groups' checkpoints and once
//! [`RecordingWriter::finish`] (or dropping the writer) finished it.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::events::EventLine;
use super::parquet::ParquetTable;
use super::schema::{
    self, CommandRow, MetricsRow, PositionRow, Record, RecordingFormat, TableSpec, TelemetryRow,
    TimingRow,
};

/// A write that failed, with the file it failed on.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    /// File name inside the recording (`metrics.csv`, `metrics.parquet`, ...).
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

/// One table's file.
#[derive(Debug)]
enum TableFile {
    Csv(Box<csv::Writer<File>>),
    Parquet(Box<ParquetTable>),
}

/// One table of the recording: its file and the file's name.
#[derive(Debug)]
struct Table {
    name: &'static str,
    file: TableFile,
}

impl Table {
    fn create(
        dir: &Path,
        table: &'static TableSpec,
        format: RecordingFormat,
    ) -> Result<Self, WriteError> {
        let name = table.file(format);
        let path = dir.join(name);
        let err = |source| WriteError {
            file: name,
            path: path.clone(),
            source,
        };
        let file = match format {
            RecordingFormat::Csv => {
                let f = File::create(&path).map_err(err)?;
                let mut w = csv::WriterBuilder::new().has_headers(false).from_writer(f);
                // buffered: the header reaches the disk with the first flush
                w.write_record(table.header()).map_err(|e| err(e.into()))?;
                TableFile::Csv(Box::new(w))
            }
            RecordingFormat::Parquet => {
                TableFile::Parquet(Box::new(ParquetTable::create(&path, table).map_err(err)?))
            }
        };
        Ok(Self { name, file })
    }

    fn row<T: Serialize + Record>(&mut self, row: &T) -> std::io::Result<()> {
        match &mut self.file {
            TableFile::Csv(w) => w.serialize(row).map_err(Into::into),
            TableFile::Parquet(p) => p.push(row),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        match &mut self.file {
            TableFile::Csv(w) => w.flush(),
            TableFile::Parquet(p) => p.flush(),
        }
    }

    fn finish(&mut self) -> std::io::Result<()> {
        match &mut self.file {
            TableFile::Csv(w) => w.flush(),
            TableFile::Parquet(p) => p.finish(),
        }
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
    metrics: Table,
    positions: Table,
    timings: Table,
    commands: Option<Table>,
    telemetry: Option<Table>,
    events: JsonLines,
    links: Option<JsonLines>,
}

impl RecordingWriter {
    /// Creates `dir` and the files of `layout` (tables in `format`, with their headers) and
    /// writes `config.toml`.
    pub fn create(
        dir: &Path,
        config_toml: &str,
        layout: Layout,
        format: RecordingFormat,
    ) -> Result<Self, WriteError> {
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
            metrics: Table::create(dir, &schema::METRICS, format)?,
            positions: Table::create(dir, &schema::POSITIONS, format)?,
            timings: Table::create(dir, &schema::TIMINGS, format)?,
            commands: station
                .then(|| Table::create(dir, &schema::COMMANDS, format))
                .transpose()?,
            telemetry: station
                .then(|| Table::create(dir, &schema::TELEMETRY, format))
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

    fn row<T: Serialize + Record>(dir: &Path, f: &mut Table, row: &T) -> Result<(), WriteError> {
        f.row(row).map_err(|source| WriteError {
            file: f.name,
            path: dir.join(f.name),
            source,
        })
    }

    pub fn metrics(&mut self, r: MetricsRow) -> Result<(), WriteError> {
        Self::row(&self.dir, &mut self.metrics, &r.rounded())
    }

    pub fn position<K: Serialize + AsRef<str>>(
        &mut self,
        r: PositionRow<K>,
    ) -> Result<(), WriteError> {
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
        self.each_table(Table::flush)?;
        let dir = self.dir.clone();
        for f in [Some(&mut self.events), self.links.as_mut()]
            .into_iter()
            .flatten()
        {
            f.w.flush().map_err(|source| WriteError {
                file: f.name,
                path: dir.join(f.name),
                source,
            })?;
        }
        Ok(())
    }

    /// Flushes every file and finishes the tables (a Parquet table's last rows and its final
    /// footer): the end of the recording.
    pub(crate) fn finish(&mut self) -> Result<(), WriteError> {
        self.flush()?;
        self.each_table(Table::finish)
    }

    fn each_table(&mut self, f: fn(&mut Table) -> std::io::Result<()>) -> Result<(), WriteError> {
        for t in [
            Some(&mut self.metrics),
            Some(&mut self.positions),
            self.commands.as_mut(),
            Some(&mut self.timings),
            self.telemetry.as_mut(),
        ]
        .into_iter()
        .flatten()
        {
            f(t).map_err(|source| WriteError {
                file: t.name,
                path: self.dir.join(t.name),
                source,
            })?;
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
