//! `swarmlab trial check DIR`: reads a recording back with [`super::reader`] and checks it —
//! every file parses (CSV or Parquet tables; a torn end is dropped and reported), the metrics
//! and timings ticks are contiguous from 0, tick latency, compute and missed-period figures,
//! event counts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::reader::{read_events, At, ReadError, Rows};
use super::schema::{
    self, CommandRow, MetricsRow, PositionRow, TableSpec, TelemetryRow, TimingRow,
};
use super::summary::Percentiles;

/// p50, p99 (nearest rank, as [`Percentiles`]) and the largest value of a timing column.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TimingSpread {
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl TimingSpread {
    pub fn of(mut v: Vec<f64>) -> Self {
        let Percentiles { p50, p99 } = Percentiles::of(&mut v);
        Self {
            p50,
            p99,
            max: v.last().copied().unwrap_or_default(),
        }
    }
}

/// Ticks of one file's `tick` column: how many, and the first place they are not 0, 1, 2, ...
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TickRun {
    pub ticks: u64,
    /// First row whose tick is not the previous plus one (`None`: contiguous from 0).
    pub(crate) gap_at_row: Option<usize>,
}

impl TickRun {
    fn of(ticks: impl IntoIterator<Item = u64>) -> Self {
        let mut run = TickRun::default();
        for (i, tick) in ticks.into_iter().enumerate() {
            if run.gap_at_row.is_none() && tick != i as u64 {
                run.gap_at_row = Some(i);
            }
            run.ticks += 1;
        }
        run
    }
}

/// The file of `table` in `dir` (either format); a missing file is an error naming the CSV
/// file, the default.
fn table_file(dir: &Path, table: &TableSpec) -> Result<PathBuf, ReadError> {
    table
        .find(dir)
        .map(|(p, _)| p)
        .ok_or_else(|| ReadError::Io {
            path: dir.join(table.file(schema::RecordingFormat::Csv)),
            reason: "no such file".into(),
        })
}

/// Every row of the table file at `path` parsed as `T` and passed to `each`; whether its end
/// was torn.
fn scan<T: serde::de::DeserializeOwned>(
    path: &Path,
    mut each: impl FnMut(T),
) -> Result<bool, ReadError> {
    let mut rows: Rows<T> = Rows::open(path, &["tick"])?;
    while let Some(r) = rows.next_row()? {
        each(r);
    }
    Ok(rows.torn())
}

/// What `check` found.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RecordingCheck {
    pub dir: PathBuf,
    pub metrics: TickRun,
    pub timings: TickRun,
    /// Files whose last line was torn (dropped).
    pub torn: Vec<String>,
    /// Station: a tick's deadline to its last robot command handed to the links, us.
    pub(crate) latency_us: TimingSpread,
    pub(crate) compute_us: TimingSpread,
    /// Real time: periods without a tick (the periods skipped before each tick).
    pub(crate) missed_ticks: u64,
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

/// Reads and checks the recording in `dir` (a station's or a headless trial's); an unreadable
/// file is an error, a file the recording's kind does not have is skipped.
pub fn check(dir: &Path) -> Result<RecordingCheck, ReadError> {
    let mut out = RecordingCheck {
        dir: dir.into(),
        ..RecordingCheck::default()
    };
    let cfg_path = dir.join(schema::CONFIG);
    let cfg_text = std::fs::read_to_string(&cfg_path).map_err(|e| ReadError::Io {
        path: cfg_path.clone(),
        reason: e.to_string(),
    })?;
    toml::from_str::<toml::Value>(&cfg_text).map_err(|e| ReadError::Row {
        path: cfg_path,
        at: At::Line(0),
        reason: e.to_string(),
    })?;
    let mut torn = |path: &Path, t: bool| {
        if t {
            let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
            out.torn.push(name.unwrap_or_default());
        }
    };
    let p = table_file(dir, &schema::POSITIONS)?;
    torn(&p, scan(&p, |_: PositionRow| {})?);
    if let Some((p, _)) = schema::COMMANDS.find(dir) {
        torn(&p, scan(&p, |_: CommandRow| {})?);
    }
    if let Some((p, _)) = schema::TELEMETRY.find(dir) {
        torn(&p, scan(&p, |_: TelemetryRow| {})?);
    }
    let p = table_file(dir, &schema::METRICS)?;
    let mut ticks = Vec::new();
    torn(&p, scan(&p, |r: MetricsRow| ticks.push(r.tick))?);
    out.metrics = TickRun::of(ticks);
    let p = table_file(dir, &schema::TIMINGS)?;
    let mut rows = Vec::new();
    torn(&p, scan(&p, |r: TimingRow| rows.push(r))?);
    out.timings = TickRun::of(rows.iter().map(|r| r.tick));
    out.latency_us = TimingSpread::of(rows.iter().filter_map(|r| r.latency_us).collect());
    out.compute_us = TimingSpread::of(rows.iter().map(|r| r.compute_us).collect());
    out.missed_ticks = rows.iter().filter_map(|r| r.skipped_periods).sum();
    for name in [schema::EVENTS, schema::LINKS] {
        let p = dir.join(name);
        if !p.exists() {
            continue;
        }
        let (lines, torn) = read_events(&p)?;
        if torn {
            out.torn.push(name.into());
        }
        for l in lines {
            *out.events.entry(l.event.kind()).or_default() += 1;
        }
    }
    let s = dir.join(schema::SUMMARY);
    if s.exists() {
        let text = std::fs::read_to_string(&s).map_err(|e| ReadError::Io {
            path: s.clone(),
            reason: e.to_string(),
        })?;
        out.summary = Some(serde_json::from_str(&text).map_err(|e| ReadError::Row {
            path: s,
            at: At::Line(0),
            reason: e.to_string(),
        })?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_and_missed_ticks_are_found() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        std::fs::write(d.join("config.toml"), "[station]\nmode = \"realtime\"\n").unwrap();
        std::fs::write(
            d.join("metrics.csv"),
            "tick,t,l2_error_sq,ebar_pct,kl,min_robot_distance_m\n0,0,1,100,1,\n1,0.01,1,90,1,\n3,0.03,1,80,1,\n",
        )
        .unwrap();
        // one tick after 1 skipped period, one after 2
        std::fs::write(
            d.join("timings.csv"),
            "tick,compute_us,latency_us,interval_us,skipped_periods\n0,1,10,,0\n1,1,20,100000,1\n2,1,30,155000,2\n3,1,40,50000,0\n",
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
