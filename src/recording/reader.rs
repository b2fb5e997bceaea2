//! The one reader of trial recordings: tables as [`Rows`], from a CSV file (the `csv` crate)
//! or a Parquet file ([`super::parquet`]) alike, and JSON lines, with one rule for a torn end
//! (a process killed mid-write leaves a CSV line without its newline, a Parquet file without
//! its footer): the torn part is dropped and reported, never parsed. Anything else that does
//! not parse is an error naming the file, the line (CSV) or row (Parquet) and the column.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use serde::de::{DeserializeOwned, IntoDeserializer, Visitor};

use super::events::EventLine;
use super::parquet::ParquetRows;
use super::schema::{Field, RecordingFormat};

/// Where a row is in its table: a CSV file's line (the header is line 1) or a Parquet file's
/// row (from 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum At {
    Line(u64),
    Row(u64),
}

impl std::fmt::Display for At {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            At::Line(n) => write!(f, "line {n}"),
            At::Row(n) => write!(f, "row {n}"),
        }
    }
}

/// A recording file that cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReadError {
    #[error("{}: {reason}", path.display())]
    Io { path: PathBuf, reason: String },
    #[error("{}: {at}: {reason}", path.display())]
    Row {
        path: PathBuf,
        at: At,
        reason: String,
    },
}

/// Passes on only complete (newline-terminated) lines of `R`; a partial last line is dropped
/// and remembered ([`CompleteLines::torn`]).
#[derive(Debug)]
pub(crate) struct CompleteLines<R> {
    inner: R,
    buf: Vec<u8>,
    /// `buf[pos..ready]` is complete lines not yet handed out.
    pos: usize,
    ready: usize,
    torn: bool,
}

impl<R: BufRead> CompleteLines<R> {
    pub fn new(inner: R) -> Self {
        Self {
            inner,
            buf: Vec::new(),
            pos: 0,
            ready: 0,
            torn: false,
        }
    }

    /// A partial last line was dropped (known once the input is read to its end).
    pub fn torn(&self) -> bool {
        self.torn
    }
}

impl<R: BufRead> Read for CompleteLines<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        loop {
            if self.pos < self.ready {
                let n = out.len().min(self.ready - self.pos);
                out[..n].copy_from_slice(&self.buf[self.pos..self.pos + n]);
                self.pos += n;
                return Ok(n);
            }
            self.buf.drain(..self.ready);
            (self.pos, self.ready) = (0, 0);
            let chunk = self.inner.fill_buf()?;
            if chunk.is_empty() {
                self.torn |= !self.buf.is_empty();
                self.buf.clear();
                return Ok(0);
            }
            let n = chunk.len();
            self.buf.extend_from_slice(chunk);
            self.inner.consume(n);
            if let Some(i) = self.buf.iter().rposition(|b| *b == b'\n') {
                self.ready = i + 1;
            }
        }
    }
}

/// A table read row by row into `T` (columns by name), from a CSV or a Parquet file.
#[derive(Debug)]
pub struct Rows<T, R: BufRead = BufReader<std::fs::File>> {
    source: Source<R>,
    header: Vec<String>,
    path: PathBuf,
    _row: std::marker::PhantomData<T>,
}

#[derive(Debug)]
enum Source<R: BufRead> {
    Csv {
        reader: csv::Reader<CompleteLines<R>>,
        header: csv::StringRecord,
        record: csv::StringRecord,
    },
    Parquet(Box<ParquetRows>),
}

/// The row read last, as fields.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Record<'a> {
    Csv(&'a csv::StringRecord),
    Parquet(&'a ParquetRows),
}

impl Record<'_> {
    /// Field `i` (CSV: its text; an empty CSV field is [`Field::Empty`]).
    pub fn get(&self, i: usize) -> Field<'_> {
        match self {
            Record::Csv(r) => match r.get(i).unwrap_or("") {
                "" => Field::Empty,
                s => Field::Text(s),
            },
            Record::Parquet(p) => p.field(i),
        }
    }
}

/// A field of a Parquet row as serde input, its errors prefixed with the column's name.
struct FieldDe<'a> {
    column: &'a str,
    field: Field<'a>,
}

impl<'de> serde::Deserializer<'de> for FieldDe<'_> {
    type Error = serde::de::value::Error;

    fn deserialize_any<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Self::Error> {
        let r = match self.field {
            Field::Empty => v.visit_none(),
            Field::Whole(x) => v.visit_i64(x),
            Field::Float(x) => v.visit_f64(x),
            Field::Text(s) => v.visit_str(s),
        };
        r.map_err(|e: Self::Error| serde::de::Error::custom(format_args!("{}: {e}", self.column)))
    }

    fn deserialize_option<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Self::Error> {
        match self.field {
            Field::Empty => v.visit_none(),
            _ => v.visit_some(self),
        }
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        unit unit_struct newtype_struct seq tuple tuple_struct map struct enum identifier
        ignored_any
    }
}

impl<'de, 'a> IntoDeserializer<'de, serde::de::value::Error> for FieldDe<'a> {
    type Deserializer = Self;
    fn into_deserializer(self) -> Self {
        self
    }
}

fn row_error(path: &Path, header: &csv::StringRecord, e: csv::Error) -> ReadError {
    let line = e.position().map(|p| p.line()).unwrap_or(0);
    let reason = match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => format!("{len} fields, the header has {expected_len}"),
        csv::ErrorKind::Deserialize { err, .. } => {
            let column = err
                .field()
                .and_then(|f| header.get(f as usize))
                .map(|c| format!("{c}: "))
                .unwrap_or_default();
            format!("{column}{}", err.kind())
        }
        csv::ErrorKind::Utf8 { err, .. } => format!("not UTF-8: {err}"),
        csv::ErrorKind::Io(e) => {
            return ReadError::Io {
                path: path.into(),
                reason: e.to_string(),
            }
        }
        _ => e.to_string(),
    };
    ReadError::Row {
        path: path.into(),
        at: At::Line(line),
        reason,
    }
}

/// Reads the next CSV record into `record`; `false` at the end.
fn next_csv<R: BufRead>(
    reader: &mut csv::Reader<CompleteLines<R>>,
    record: &mut csv::StringRecord,
    header: &csv::StringRecord,
    path: &Path,
) -> Result<bool, ReadError> {
    reader
        .read_record(record)
        .map_err(|e| row_error(path, header, e))
}

/// Why `header` lacks a column of `required`, if it does.
fn missing(header: &[String], required: &[&str]) -> Option<String> {
    let missing = required.iter().find(|c| !header.iter().any(|h| h == **c))?;
    Some(format!(
        "the header has no column {missing:?} (header: {})",
        header.join(",")
    ))
}

impl<T: DeserializeOwned> Rows<T> {
    /// Opens the table file at `path`, a Parquet file if its name ends in `.parquet`, else a
    /// CSV file; its columns must include every one of `required`.
    pub fn open(path: &Path, required: &[&str]) -> Result<Self, ReadError> {
        if RecordingFormat::of_path(path) == RecordingFormat::Csv {
            return Self::new(open(path)?, path, required);
        }
        let p = ParquetRows::open(path)?;
        let header = p.header().to_vec();
        if let Some(reason) = missing(&header, required) {
            return Err(ReadError::Io {
                path: path.into(),
                reason,
            });
        }
        Ok(Self {
            source: Source::Parquet(Box::new(p)),
            header,
            path: path.into(),
            _row: std::marker::PhantomData,
        })
    }
}

impl<T: DeserializeOwned, R: BufRead> Rows<T, R> {
    /// Reads the CSV header of `r` (named `path` in errors); it must hold every column in
    /// `required`.
    pub fn new(r: R, path: impl Into<PathBuf>, required: &[&str]) -> Result<Self, ReadError> {
        let path = path.into();
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .from_reader(CompleteLines::new(r));
        let header = reader
            .headers()
            .map_err(|e| row_error(&path, &csv::StringRecord::new(), e))?
            .clone();
        if header.is_empty() {
            return Err(ReadError::Io {
                path,
                reason: "no header line".into(),
            });
        }
        let names: Vec<String> = header.iter().map(str::to_owned).collect();
        if let Some(reason) = missing(&names, required) {
            return Err(ReadError::Row {
                path,
                at: At::Line(1),
                reason,
            });
        }
        Ok(Self {
            source: Source::Csv {
                reader,
                header,
                record: csv::StringRecord::new(),
            },
            header: names,
            path,
            _row: std::marker::PhantomData,
        })
    }

    /// The column names.
    pub fn header(&self) -> &[String] {
        &self.header
    }

    /// The format of the file.
    pub fn format(&self) -> RecordingFormat {
        match self.source {
            Source::Csv { .. } => RecordingFormat::Csv,
            Source::Parquet(_) => RecordingFormat::Parquet,
        }
    }

    /// Where the row returned last is.
    pub fn at(&self) -> At {
        match &self.source {
            Source::Csv { record, .. } => At::Line(record.position().map_or(0, |p| p.line())),
            Source::Parquet(p) => p.at(),
        }
    }

    /// The input ended torn (a partial CSV line, a Parquet file cut after its last
    /// checkpoint), which was dropped; known once every row was read.
    pub fn torn(&self) -> bool {
        match &self.source {
            Source::Csv { reader, .. } => reader.get_ref().torn(),
            Source::Parquet(p) => p.torn(),
        }
    }

    /// An error about the row returned last.
    pub fn error(&self, reason: impl Into<String>) -> ReadError {
        ReadError::Row {
            path: self.path.clone(),
            at: self.at(),
            reason: reason.into(),
        }
    }

    /// The next row as fields, `None` at the end.
    pub(crate) fn next_record(&mut self) -> Result<Option<Record<'_>>, ReadError> {
        match &mut self.source {
            Source::Csv {
                reader,
                header,
                record,
            } => Ok(next_csv(reader, record, header, &self.path)?.then_some(Record::Csv(record))),
            Source::Parquet(p) => Ok(p.advance()?.then_some(Record::Parquet(p))),
        }
    }

    /// The next row, `None` at the end.
    pub(crate) fn next_row(&mut self) -> Result<Option<T>, ReadError> {
        match &mut self.source {
            Source::Csv {
                reader,
                header,
                record,
            } => {
                if !next_csv(reader, record, header, &self.path)? {
                    return Ok(None);
                }
                let row = record.deserialize(Some(header));
                row.map(Some).map_err(|e| row_error(&self.path, header, e))
            }
            Source::Parquet(p) => {
                if !p.advance()? {
                    return Ok(None);
                }
                let fields = self.header.iter().enumerate().map(|(i, column)| {
                    let field = p.field(i);
                    (column.as_str(), FieldDe { column, field })
                });
                let map = serde::de::value::MapDeserializer::new(fields);
                T::deserialize(map).map(Some).map_err(|e| ReadError::Row {
                    path: self.path.clone(),
                    at: p.at(),
                    reason: e.to_string(),
                })
            }
        }
    }
}

fn open(path: &Path) -> Result<BufReader<std::fs::File>, ReadError> {
    std::fs::File::open(path)
        .map(BufReader::new)
        .map_err(|e| ReadError::Io {
            path: path.into(),
            reason: e.to_string(),
        })
}

/// Every complete row of the table file at `path` (CSV or Parquet), and whether a torn end
/// was dropped.
pub fn read_rows<T: DeserializeOwned>(
    path: &Path,
    required: &[&str],
) -> Result<(Vec<T>, bool), ReadError> {
    let mut rows = Rows::open(path, required)?;
    let mut out = Vec::new();
    while let Some(r) = rows.next_row()? {
        out.push(r);
    }
    Ok((out, rows.torn()))
}

/// A CSV file as text: its header and complete rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Csv {
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
    /// The file ended in a partial line (dropped).
    pub torn: bool,
}

impl Csv {
    /// Index of column `name`.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }
}

/// Reads any recording CSV as text (every row as long as the header).
pub fn read_csv(path: &Path) -> Result<Csv, ReadError> {
    let mut rows: Rows<Vec<String>, _> = Rows::new(open(path)?, path, &[])?;
    let header = rows.header().to_vec();
    let mut out = Vec::new();
    while let Some(r) = rows.next_row()? {
        out.push(r);
    }
    Ok(Csv {
        header,
        rows: out,
        torn: rows.torn(),
    })
}

/// Reads a JSON-lines file of `T`s; returns them and whether a torn last line was dropped.
pub fn read_jsonl<T: DeserializeOwned>(path: &Path) -> Result<(Vec<T>, bool), ReadError> {
    let mut lines = CompleteLines::new(open(path)?);
    let mut text = String::new();
    lines.read_to_string(&mut text).map_err(|e| ReadError::Io {
        path: path.into(),
        reason: e.to_string(),
    })?;
    let mut out = Vec::new();
    for (i, l) in text.lines().enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        out.push(serde_json::from_str(l).map_err(|e| ReadError::Row {
            path: path.into(),
            at: At::Line(i as u64 + 1),
            reason: e.to_string(),
        })?);
    }
    Ok((out, lines.torn()))
}

/// Reads an event log (`events.jsonl`, `links.jsonl`); returns its lines and whether a torn
/// last line was dropped.
pub fn read_events(path: &Path) -> Result<(Vec<EventLine>, bool), ReadError> {
    read_jsonl(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recording::schema::MetricsRow;

    #[test]
    fn a_torn_last_line_is_dropped_and_reported() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.csv");
        std::fs::write(&p, "tick,x\n0,1.0\n1,2.0\n2,3").unwrap();
        let c = read_csv(&p).unwrap();
        assert!(c.torn);
        assert_eq!(c.rows.len(), 2);
        std::fs::write(&p, "tick,x\n0,1.0\n").unwrap();
        assert!(!read_csv(&p).unwrap().torn);
        // a torn header: nothing readable
        std::fs::write(&p, "tick,").unwrap();
        assert!(read_csv(&p).unwrap_err().to_string().contains("no header"));
    }

    #[test]
    fn a_short_complete_row_is_an_error_naming_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.csv");
        std::fs::write(&p, "tick,x\n0,1.0\n1\n2,3.0\n").unwrap();
        let e = read_csv(&p).unwrap_err().to_string();
        assert!(e.ends_with("line 3: 1 fields, the header has 2"), "{e}");
    }

    #[test]
    fn typed_rows_name_the_bad_column_and_allow_empty_options() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("metrics.csv");
        let head = "tick,t,l2_error_sq,ebar_pct,kl,min_robot_distance_m\n";
        std::fs::write(
            &p,
            format!("{head}0,0.0,1e-3,100,0.5,\n1,0.01,x,99,0.4,0.3\n"),
        )
        .unwrap();
        let e = read_rows::<MetricsRow>(&p, &["tick"]).unwrap_err();
        assert!(
            matches!(&e, ReadError::Row { at: At::Line(3), reason, .. } if reason.starts_with("l2_error_sq:")),
            "{e}"
        );
        std::fs::write(
            &p,
            format!("{head}0,0.0,1e-3,100,0.5,\n1,0.01,2e-3,99,0.4,0.3\n1,0.0"),
        )
        .unwrap();
        let (rows, torn) = read_rows::<MetricsRow>(&p, &["tick"]).unwrap();
        assert!(torn);
        assert_eq!(rows[0].min_robot_distance_m, None);
        assert_eq!(rows[1].min_robot_distance_m, Some(0.3));
        let e = read_rows::<MetricsRow>(&p, &["tick", "nope"]).unwrap_err();
        assert!(e.to_string().contains("no column \"nope\""), "{e}");
    }

    #[test]
    fn complete_lines_hold_back_a_partial_line_across_reads() {
        let data = b"ab\ncd\nef";
        let mut r = CompleteLines::new(std::io::BufReader::with_capacity(2, &data[..]));
        let mut s = String::new();
        r.read_to_string(&mut s).unwrap();
        assert_eq!(s, "ab\ncd\n");
        assert!(r.torn());
    }
}
