//! Reads a station trial recording back (the files `recorder` writes) and checks it: every file
//! parses (a torn last line, left by a process killed mid-write, is dropped and reported),
//! the metrics and timings ticks are contiguous from 0, tick latency and missed-tick figures,
//! event counts. `swarmlab trial check DIR` prints this as JSON.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

/// A recording that cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {reason}")]
    Io { path: PathBuf, reason: String },
    #[error("{path}: line {line}: {reason}")]
    Row {
        path: PathBuf,
        line: usize,
        reason: String,
    },
}

/// A CSV file: its header and complete rows.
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

/// Complete lines of a file (newline-terminated) and whether a partial one followed.
fn lines(path: &Path) -> Result<(Vec<String>, bool), RecordingError> {
    let bytes = std::fs::read(path).map_err(|e| RecordingError::Io {
        path: path.into(),
        reason: e.to_string(),
    })?;
    let mut parts: Vec<&[u8]> = bytes.split(|b| *b == b'\n').collect();
    // after the last newline: empty if the file ends cleanly, else a torn line
    let torn = parts.pop().is_some_and(|rest| !rest.is_empty());
    let mut out = Vec::with_capacity(parts.len());
    for (i, p) in parts.into_iter().enumerate() {
        let l = std::str::from_utf8(p).map_err(|e| RecordingError::Row {
            path: path.into(),
            line: i + 1,
            reason: format!("not UTF-8: {e}"),
        })?;
        out.push(l.to_string());
    }
    Ok((out, torn))
}

/// Reads a CSV the recorder wrote: a header, then rows with as many fields.
pub fn read_csv(path: &Path) -> Result<Csv, RecordingError> {
    let (lines, torn) = lines(path)?;
    let mut it = lines.into_iter();
    let Some(h) = it.next() else {
        return Err(RecordingError::Row {
            path: path.into(),
            line: 1,
            reason: "no header".into(),
        });
    };
    let header: Vec<String> = h.split(',').map(str::to_owned).collect();
    let mut rows = Vec::new();
    for (i, l) in it.enumerate() {
        let row: Vec<String> = l.split(',').map(str::to_owned).collect();
        if row.len() != header.len() {
            return Err(RecordingError::Row {
                path: path.into(),
                line: i + 2,
                reason: format!("{} fields, the header has {}", row.len(), header.len()),
            });
        }
        rows.push(row);
    }
    Ok(Csv { header, rows, torn })
}

/// Reads a JSON-lines file; returns the values and whether a torn last line was dropped.
pub fn read_jsonl(path: &Path) -> Result<(Vec<serde_json::Value>, bool), RecordingError> {
    let (lines, torn) = lines(path)?;
    let mut out = Vec::with_capacity(lines.len());
    for (i, l) in lines.iter().enumerate() {
        out.push(serde_json::from_str(l).map_err(|e| RecordingError::Row {
            path: path.into(),
            line: i + 1,
            reason: e.to_string(),
        })?);
    }
    Ok((out, torn))
}

/// Percentiles of a sample (nearest rank), microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Spread {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Spread {
    pub fn of(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return Self::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Self {
            p50: at(0.5),
            p99: at(0.99),
            max: v[v.len() - 1],
        }
    }
}

/// Ticks of one file's `tick` column: how many, and the first place they are not 0, 1, 2, ...
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TickRun {
    pub ticks: u64,
    /// First row whose tick is not the previous plus one (`None`: contiguous from 0).
    pub gap_at_row: Option<usize>,
}

fn tick_run(csv: &Csv, path: &Path) -> Result<TickRun, RecordingError> {
    let col = csv.column("tick").ok_or_else(|| RecordingError::Row {
        path: path.into(),
        line: 1,
        reason: "no tick column".into(),
    })?;
    let mut gap = None;
    for (i, r) in csv.rows.iter().enumerate() {
        let tick: u64 = r[col].parse().map_err(|e| RecordingError::Row {
            path: path.into(),
            line: i + 2,
            reason: format!("tick {:?}: {e}", r[col]),
        })?;
        if gap.is_none() && tick != i as u64 {
            gap = Some(i);
        }
    }
    Ok(TickRun {
        ticks: csv.rows.len() as u64,
        gap_at_row: gap,
    })
}

fn column_f64(csv: &Csv, name: &str, path: &Path) -> Result<Vec<f64>, RecordingError> {
    let Some(col) = csv.column(name) else {
        return Ok(Vec::new());
    };
    csv.rows
        .iter()
        .enumerate()
        .map(|(i, r)| {
            r[col].parse::<f64>().map_err(|e| RecordingError::Row {
                path: path.into(),
                line: i + 2,
                reason: format!("{name} {:?}: {e}", r[col]),
            })
        })
        .collect()
}

/// What `check` found.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RecordingCheck {
    pub dir: PathBuf,
    pub metrics: TickRun,
    pub timings: TickRun,
    /// Files whose last line was torn (dropped).
    pub torn: Vec<String>,
    /// Clock tick to last robot command sent.
    pub latency_us: Spread,
    pub compute_us: Spread,
    /// Real time: periods without a tick, from the intervals between ticks (timings.csv).
    pub missed_ticks: u64,
    /// events.jsonl and links.jsonl entries by kind.
    pub events: BTreeMap<String, u64>,
    /// Present when the trial finished (a killed process leaves none).
    pub summary: Option<serde_json::Value>,
}

impl RecordingCheck {
    /// Nothing missing: metrics and timings contiguous from 0, at most one tick apart (a kill
    /// can land between the two files' flushes).
    pub fn contiguous(&self) -> bool {
        self.metrics.gap_at_row.is_none()
            && self.timings.gap_at_row.is_none()
            && self.metrics.ticks.abs_diff(self.timings.ticks) <= 1
    }
}

/// Reads and checks the recording in `dir`; an unreadable file is an error.
pub fn check(dir: &Path) -> Result<RecordingCheck, RecordingError> {
    let mut out = RecordingCheck {
        dir: dir.into(),
        ..RecordingCheck::default()
    };
    let cfg_path = dir.join("config.toml");
    let cfg_text = std::fs::read_to_string(&cfg_path).map_err(|e| RecordingError::Io {
        path: cfg_path.clone(),
        reason: e.to_string(),
    })?;
    let cfg: toml::Value = toml::from_str(&cfg_text).map_err(|e| RecordingError::Row {
        path: cfg_path,
        line: 0,
        reason: e.to_string(),
    })?;
    let station = cfg.get("station");
    let realtime = station
        .and_then(|s| s.get("mode"))
        .and_then(|m| m.as_str())
        .is_some_and(|m| m == "realtime");
    let tick_hz = station
        .and_then(|s| s.get("tick_hz"))
        .and_then(|h| h.as_float())
        .unwrap_or(20.0);
    for name in ["positions.csv", "commands.csv", "telemetry.csv"] {
        let p = dir.join(name);
        if read_csv(&p)?.torn {
            out.torn.push(name.into());
        }
    }
    let p = dir.join("metrics.csv");
    let metrics = read_csv(&p)?;
    out.metrics = tick_run(&metrics, &p)?;
    if metrics.torn {
        out.torn.push("metrics.csv".into());
    }
    let p = dir.join("timings.csv");
    let timings = read_csv(&p)?;
    out.timings = tick_run(&timings, &p)?;
    if timings.torn {
        out.torn.push("timings.csv".into());
    }
    out.latency_us = Spread::of(column_f64(&timings, "latency_us", &p)?);
    out.compute_us = Spread::of(column_f64(&timings, "compute_us", &p)?);
    if realtime {
        out.missed_ticks = column_f64(&timings, "interval_us", &p)?
            .iter()
            .map(|us| us * 1e-6 * tick_hz)
            .filter(|periods| *periods > 1.5)
            .map(|periods| (periods - 0.5).floor() as u64)
            .sum();
    }
    for name in ["events.jsonl", "links.jsonl"] {
        let (values, torn) = read_jsonl(&dir.join(name))?;
        if torn {
            out.torn.push(name.into());
        }
        for v in values {
            let kind = v["event"].as_str().unwrap_or("?").to_string();
            *out.events.entry(kind).or_default() += 1;
        }
    }
    let s = dir.join("summary.json");
    if s.exists() {
        let text = std::fs::read_to_string(&s).map_err(|e| RecordingError::Io {
            path: s.clone(),
            reason: e.to_string(),
        })?;
        out.summary = Some(
            serde_json::from_str(&text).map_err(|e| RecordingError::Row {
                path: s,
                line: 0,
                reason: e.to_string(),
            })?,
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn gaps_and_missed_ticks_are_found() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(
            d.join("config.toml"),
            "[station]\nmode = \"realtime\"\ntick_hz = 20.0\n",
        )
        .unwrap();
        std::fs::write(d.join("metrics.csv"), "tick,t\n0,0\n1,0.01\n3,0.03\n").unwrap();
        // 50 ms apart except one interval of 2 periods (1 missed) and one of 3.1 (2 missed)
        std::fs::write(
            d.join("timings.csv"),
            "tick,compute_us,latency_us,interval_us\n0,1,10,0\n1,1,20,100000\n2,1,30,155000\n3,1,40,50000\n",
        )
        .unwrap();
        for f in ["positions.csv", "commands.csv", "telemetry.csv"] {
            std::fs::write(d.join(f), "tick\n").unwrap();
        }
        std::fs::write(
            d.join("events.jsonl"),
            "{\"tick\":0,\"event\":\"start\"}\n{\"tick\":3,\"ev",
        )
        .unwrap();
        std::fs::write(d.join("links.jsonl"), "").unwrap();
        let c = check(d).unwrap();
        assert_eq!(c.metrics.gap_at_row, Some(2));
        assert_eq!(c.timings.gap_at_row, None);
        assert!(!c.contiguous());
        assert_eq!(c.missed_ticks, 3);
        assert_eq!(c.latency_us.max, 40.0);
        assert_eq!(c.events.get("start"), Some(&1));
        assert_eq!(c.torn, ["events.jsonl"]);
    }
}
