//! The one reader of trial recordings: CSV through the `csv` crate and JSON lines, with one
//! rule for a torn last line (a process killed mid-write leaves a line without its newline):
//! it is dropped and reported, never parsed. Anything else that does not parse is an error
//! naming the file, the line and the column.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use super::events::EventLine;

/// A recording file that cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReadError {
    #[error("{}: {reason}", path.display())]
    Io { path: PathBuf, reason: String },
    #[error("{}: line {line}: {reason}", path.display())]
    Row {
        path: PathBuf,
        line: u64,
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

/// A CSV file read row by row into `T` (columns by header name).
#[derive(Debug)]
pub struct Rows<T, R: BufRead> {
    reader: csv::Reader<CompleteLines<R>>,
    header: csv::StringRecord,
    record: csv::StringRecord,
    path: PathBuf,
    _row: std::marker::PhantomData<T>,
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
        line,
        reason,
    }
}

impl<T: DeserializeOwned, R: BufRead> Rows<T, R> {
    /// Reads the header of `r` (named `path` in errors); it must hold every column in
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
        if let Some(missing) = required.iter().find(|c| !header.iter().any(|h| h == **c)) {
            return Err(ReadError::Row {
                path,
                line: 1,
                reason: format!(
                    "the header has no column {missing:?} (header: {})",
                    header.iter().collect::<Vec<_>>().join(",")
                ),
            });
        }
        Ok(Self {
            reader,
            header,
            record: csv::StringRecord::new(),
            path,
            _row: std::marker::PhantomData,
        })
    }

    /// The header's column names.
    pub fn header(&self) -> &csv::StringRecord {
        &self.header
    }

    /// Line number of the row returned last.
    pub fn line(&self) -> u64 {
        self.record.position().map(|p| p.line()).unwrap_or(0)
    }

    /// The input ended in a torn line (dropped); known once every row was read.
    pub fn torn(&self) -> bool {
        self.reader.get_ref().torn()
    }

    /// An error about the row returned last.
    pub fn error(&self, reason: impl Into<String>) -> ReadError {
        ReadError::Row {
            path: self.path.clone(),
            line: self.line(),
            reason: reason.into(),
        }
    }

    /// The next row as text fields, `None` at the end.
    pub(crate) fn next_record(&mut self) -> Result<Option<&csv::StringRecord>, ReadError> {
        match self.reader.read_record(&mut self.record) {
            Ok(false) => Ok(None),
            Ok(true) => Ok(Some(&self.record)),
            Err(e) => Err(row_error(&self.path, &self.header, e)),
        }
    }

    /// The next row, `None` at the end.
    pub(crate) fn next_row(&mut self) -> Result<Option<T>, ReadError> {
        match self.reader.read_record(&mut self.record) {
            Ok(false) => Ok(None),
            Ok(true) => self
                .record
                .deserialize(Some(&self.header))
                .map(Some)
                .map_err(|e| row_error(&self.path, &self.header, e)),
            Err(e) => Err(row_error(&self.path, &self.header, e)),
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

/// Every complete row of the CSV file at `path`, and whether a torn last line was dropped.
pub fn read_rows<T: DeserializeOwned>(
    path: &Path,
    required: &[&str],
) -> Result<(Vec<T>, bool), ReadError> {
    let mut rows = Rows::new(open(path)?, path, required)?;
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
    let header = rows.header().iter().map(str::to_owned).collect();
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
            line: i as u64 + 1,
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
            matches!(&e, ReadError::Row { line: 3, reason, .. } if reason.starts_with("l2_error_sq:")),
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
