//! The recording schema: one row type per table, shared by the station's recorder, headless
//! trials, `trial check` and the replay API, and each table's columns ([`TableSpec`]: names,
//! types, which may be empty), stored as a CSV or a Parquet file ([`RecordingFormat`]).
//! docs/recordings.md documents every column; the columns of each table are the field list of
//! its row type (checked by the tests below).
//!
//! Numbers are rounded before they are written (times to 0.1 ms of virtual time, positions to
//! a micrometre, errors to 9 significant digits) so that files stay compact and lockstep runs
//! are byte-identical.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use crate::config::RecordingFormat;

impl RecordingFormat {
    /// The format of a table file: Parquet if its name ends in `.parquet`, else CSV.
    pub fn of_path(path: &Path) -> Self {
        match path.extension() {
            Some(e) if e == "parquet" => RecordingFormat::Parquet,
            _ => RecordingFormat::Csv,
        }
    }
}

/// What a column holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ColumnType {
    /// Whole numbers (Parquet INT64).
    Whole,
    /// Floats (Parquet DOUBLE).
    Float,
    /// Text (Parquet UTF-8 byte arrays).
    Text,
}

/// One column of a table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ColumnSpec {
    pub name: &'static str,
    pub ty: ColumnType,
    /// May be empty (an `Option` field of the row type).
    pub optional: bool,
    /// Holds the same value over runs of rows (a tick's rows share `tick` and `t`; kinds
    /// repeat): dictionary encoded in Parquet.
    pub repeats: bool,
}

const fn whole(name: &'static str) -> ColumnSpec {
    ColumnSpec {
        name,
        ty: ColumnType::Whole,
        optional: false,
        repeats: false,
    }
}

const fn float(name: &'static str) -> ColumnSpec {
    ColumnSpec {
        name,
        ty: ColumnType::Float,
        optional: false,
        repeats: false,
    }
}

/// The same column, holding runs of one value.
const fn repeated(c: ColumnSpec) -> ColumnSpec {
    ColumnSpec { repeats: true, ..c }
}

/// The same column, allowed to be empty.
const fn optional(c: ColumnSpec) -> ColumnSpec {
    ColumnSpec {
        optional: true,
        ..c
    }
}

/// One table of a recording: its name, its file in each format and its columns (the field
/// list of its row type, checked by the tests below).
#[derive(Debug, PartialEq, Eq)]
pub(crate) struct TableSpec {
    /// `metrics`, `positions`, ...
    pub name: &'static str,
    csv: &'static str,
    parquet: &'static str,
    pub columns: &'static [ColumnSpec],
}

impl TableSpec {
    /// The table's file name in `format`.
    pub fn file(&self, format: RecordingFormat) -> &'static str {
        match format {
            RecordingFormat::Csv => self.csv,
            RecordingFormat::Parquet => self.parquet,
        }
    }

    /// The column names in order (the CSV header).
    pub fn header(&self) -> Vec<&'static str> {
        self.columns.iter().map(|c| c.name).collect()
    }

    /// The table's file in `dir` and its format: the Parquet file if there is one, else the
    /// CSV file; `None` when neither exists.
    pub fn find(&self, dir: &Path) -> Option<(PathBuf, RecordingFormat)> {
        [RecordingFormat::Parquet, RecordingFormat::Csv]
            .into_iter()
            .map(|f| (dir.join(self.file(f)), f))
            .find(|(p, _)| p.is_file())
    }

    /// The table whose file (in either format) is called `file`.
    pub fn of_file(file: &str) -> Option<(&'static TableSpec, RecordingFormat)> {
        TABLES.into_iter().find_map(|t| {
            [RecordingFormat::Csv, RecordingFormat::Parquet]
                .into_iter()
                .find(|f| t.file(*f) == file)
                .map(|f| (t, f))
        })
    }
}

/// Every table, in the order they are listed.
pub(crate) const TABLES: [&TableSpec; 5] = [&METRICS, &POSITIONS, &COMMANDS, &TIMINGS, &TELEMETRY];

/// `metrics`, one row per tick ([`MetricsRow`]).
pub(crate) const METRICS: TableSpec = TableSpec {
    name: "metrics",
    csv: "metrics.csv",
    parquet: "metrics.parquet",
    columns: &[
        whole("tick"),
        float("t"),
        float("l2_error_sq"),
        float("ebar_pct"),
        float("kl"),
        optional(float("min_robot_distance_m")),
    ],
};
/// `positions`, one row per agent, robot and reference every `positions_every` ticks
/// ([`PositionRow`]).
pub(crate) const POSITIONS: TableSpec = TableSpec {
    name: "positions",
    csv: "positions.csv",
    parquet: "positions.parquet",
    columns: &[
        repeated(whole("tick")),
        repeated(float("t")),
        ColumnSpec {
            name: "kind",
            ty: ColumnType::Text,
            optional: false,
            repeats: true,
        },
        whole("index"),
        float("x_m"),
        optional(float("y_m")),
        optional(float("z_m")),
        optional(float("theta_rad")),
    ],
};
/// `commands` (station only), one row per driven robot and tick ([`CommandRow`]).
pub(crate) const COMMANDS: TableSpec = TableSpec {
    name: "commands",
    csv: "commands.csv",
    parquet: "commands.parquet",
    columns: &[
        repeated(whole("tick")),
        repeated(whole("robot")),
        float("v_m_s"),
        float("omega_rad_s"),
        float("wheel_l"),
        float("wheel_r"),
        float("tracking_error_m"),
        repeated(whole("clamped")),
    ],
};
/// `timings`, one row per tick (wall-clock figures, not deterministic; [`TimingRow`]).
pub(crate) const TIMINGS: TableSpec = TableSpec {
    name: "timings",
    csv: "timings.csv",
    parquet: "timings.parquet",
    columns: &[
        whole("tick"),
        float("compute_us"),
        optional(float("latency_us")),
        optional(float("interval_us")),
        optional(whole("skipped_periods")),
    ],
};
/// `telemetry` (station only), one row per telemetry line received ([`TelemetryRow`]).
pub(crate) const TELEMETRY: TableSpec = TableSpec {
    name: "telemetry",
    csv: "telemetry.csv",
    parquet: "telemetry.parquet",
    columns: &[
        repeated(whole("tick")),
        repeated(whole("robot")),
        whole("ack_seq"),
        whole("t_ms"),
        float("wheel_l"),
        float("wheel_r"),
        float("battery_v"),
        repeated(whole("link_quality")),
        whole("rx_errors"),
        optional(float("rtt_us")),
    ],
};
/// `events.jsonl`: deterministic events (start, stop, live changes, safety stops, ...).
pub(crate) const EVENTS: &str = "events.jsonl";
/// `links.jsonl` (station only): connection events, wall-clock dependent.
pub(crate) const LINKS: &str = "links.jsonl";
/// `config.toml`: the resolved configuration of the trial.
pub(crate) const CONFIG: &str = "config.toml";
/// `summary.json`: written when the trial ends.
pub(crate) const SUMMARY: &str = "summary.json";

/// One value of a row, as both formats hold it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Field<'a> {
    /// An empty field (an `Option` that is `None`).
    Empty,
    Whole(i64),
    Float(f64),
    Text(&'a str),
}

impl<'a> Field<'a> {
    fn of_option(x: Option<f64>) -> Self {
        x.map_or(Field::Empty, Field::Float)
    }
}

/// A row type's fields in the order of its table's columns: what the Parquet writer stores
/// (the CSV writer serialises the same row with serde).
pub(crate) trait Record {
    /// The value of column `i` (of [`TableSpec::columns`]).
    fn field(&self, i: usize) -> Field<'_>;
}

/// One tick's density-control metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MetricsRow {
    pub tick: u64,
    /// Virtual (nondimensional) time of the tick.
    pub t: f64,
    /// ||rho_d - rho||^2 (over the arena in the station, the whole domain headless).
    pub l2_error_sq: f64,
    /// E(t), percent of its running maximum.
    pub ebar_pct: f64,
    pub kl: f64,
    /// Closest pair of robots in the swarm so far (empty: fewer than two robots).
    #[serde(default)]
    pub min_robot_distance_m: Option<f64>,
}

impl MetricsRow {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            t: decimals(self.t, 4),
            l2_error_sq: significant(self.l2_error_sq, 9),
            ebar_pct: decimals(self.ebar_pct, 6),
            kl: significant(self.kl, 9),
            min_robot_distance_m: self.min_robot_distance_m.map(|d| decimals(d, 6)),
            ..self
        }
    }
}

/// What a position row is.
pub mod kind {
    /// A virtual agent (`index`: its number).
    pub(crate) const AGENT: &str = "agent";
    /// A robot as estimated (`index`: robot id; with its heading).
    pub(crate) const ROBOT: &str = "robot";
    /// A robot's reference point (`index`: robot id).
    pub(crate) const REFERENCE: &str = "ref";
}

/// One point at a tick, in metres in the arena frame (headless trials map their domain
/// `[-pi, pi)^d` onto the configured arena; `z_m` only in 3-D, `y_m` empty in 1-D).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PositionRow<K = String> {
    pub tick: u64,
    pub t: f64,
    /// [`kind::AGENT`], [`kind::ROBOT`] or [`kind::REFERENCE`].
    pub kind: K,
    pub index: u32,
    pub x_m: f64,
    #[serde(default)]
    pub y_m: Option<f64>,
    #[serde(default)]
    pub(crate) z_m: Option<f64>,
    /// Robots only: heading, rad (unwrapped).
    #[serde(default)]
    pub(crate) theta_rad: Option<f64>,
}

impl<K> PositionRow<K> {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            t: decimals(self.t, 4),
            x_m: decimals(self.x_m, 6),
            y_m: self.y_m.map(|v| decimals(v, 6)),
            z_m: self.z_m.map(|v| decimals(v, 6)),
            theta_rad: self.theta_rad.map(|v| decimals(v, 5)),
            ..self
        }
    }
}

/// One robot's command and tracking state at a tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CommandRow {
    pub tick: u64,
    pub robot: u16,
    pub v_m_s: f64,
    pub(crate) omega_rad_s: f64,
    /// Wheel speed set-points, rad/s.
    pub(crate) wheel_l: f64,
    pub(crate) wheel_r: f64,
    pub(crate) tracking_error_m: f64,
    /// 1 when the safety layer changed or replaced the nominal command.
    pub(crate) clamped: u8,
}

impl CommandRow {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            v_m_s: decimals(self.v_m_s, 6),
            omega_rad_s: decimals(self.omega_rad_s, 6),
            wheel_l: decimals(self.wheel_l, 6),
            wheel_r: decimals(self.wheel_r, 6),
            tracking_error_m: decimals(self.tracking_error_m, 6),
            ..self
        }
    }
}

/// One tick's wall-clock figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimingRow {
    pub tick: u64,
    /// Controller compute (headless: the whole closed-loop step), microseconds.
    pub(crate) compute_us: f64,
    /// Station: the tick's deadline to its last robot command handed to the links, us.
    #[serde(default)]
    pub(crate) latency_us: Option<f64>,
    /// Station: wall time since the previous tick's deadline (empty for the first), us.
    #[serde(default)]
    pub(crate) interval_us: Option<f64>,
    /// Station, real time: periods skipped just before this tick (its step covered them).
    #[serde(default)]
    pub(crate) skipped_periods: Option<u64>,
}

impl TimingRow {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            compute_us: decimals(self.compute_us, 1),
            latency_us: self.latency_us.map(|v| decimals(v, 1)),
            interval_us: self.interval_us.map(|v| decimals(v, 1)),
            ..self
        }
    }
}

/// One telemetry line from a robot, with the tick it arrived in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TelemetryRow {
    pub tick: u64,
    pub robot: u16,
    /// The last drive command the robot applied.
    pub ack_seq: u32,
    /// The robot's clock, ms.
    pub t_ms: u64,
    /// Measured wheel speeds, rad/s.
    pub(crate) wheel_l: f64,
    pub(crate) wheel_r: f64,
    pub battery_v: f64,
    pub link_quality: u8,
    pub rx_errors: u32,
    /// Round trip of the last drive command, us (empty until measured).
    #[serde(default)]
    pub(crate) rtt_us: Option<f64>,
}

impl TelemetryRow {
    /// The row as written (rounded).
    pub(crate) fn rounded(self) -> Self {
        Self {
            wheel_l: decimals(self.wheel_l, 4),
            wheel_r: decimals(self.wheel_r, 4),
            battery_v: decimals(self.battery_v, 3),
            rtt_us: self.rtt_us.map(f64::round),
            ..self
        }
    }
}

impl Record for MetricsRow {
    fn field(&self, i: usize) -> Field<'_> {
        match i {
            0 => Field::Whole(self.tick as i64),
            1 => Field::Float(self.t),
            2 => Field::Float(self.l2_error_sq),
            3 => Field::Float(self.ebar_pct),
            4 => Field::Float(self.kl),
            _ => Field::of_option(self.min_robot_distance_m),
        }
    }
}

impl<K: AsRef<str>> Record for PositionRow<K> {
    fn field(&self, i: usize) -> Field<'_> {
        match i {
            0 => Field::Whole(self.tick as i64),
            1 => Field::Float(self.t),
            2 => Field::Text(self.kind.as_ref()),
            3 => Field::Whole(i64::from(self.index)),
            4 => Field::Float(self.x_m),
            5 => Field::of_option(self.y_m),
            6 => Field::of_option(self.z_m),
            _ => Field::of_option(self.theta_rad),
        }
    }
}

impl Record for CommandRow {
    fn field(&self, i: usize) -> Field<'_> {
        match i {
            0 => Field::Whole(self.tick as i64),
            1 => Field::Whole(i64::from(self.robot)),
            2 => Field::Float(self.v_m_s),
            3 => Field::Float(self.omega_rad_s),
            4 => Field::Float(self.wheel_l),
            5 => Field::Float(self.wheel_r),
            6 => Field::Float(self.tracking_error_m),
            _ => Field::Whole(i64::from(self.clamped)),
        }
    }
}

impl Record for TimingRow {
    fn field(&self, i: usize) -> Field<'_> {
        match i {
            0 => Field::Whole(self.tick as i64),
            1 => Field::Float(self.compute_us),
            2 => Field::of_option(self.latency_us),
            3 => Field::of_option(self.interval_us),
            _ => self
                .skipped_periods
                .map_or(Field::Empty, |n| Field::Whole(n as i64)),
        }
    }
}

impl Record for TelemetryRow {
    fn field(&self, i: usize) -> Field<'_> {
        match i {
            0 => Field::Whole(self.tick as i64),
            1 => Field::Whole(i64::from(self.robot)),
            2 => Field::Whole(i64::from(self.ack_seq)),
            3 => Field::Whole(self.t_ms as i64),
            4 => Field::Float(self.wheel_l),
            5 => Field::Float(self.wheel_r),
            6 => Field::Float(self.battery_v),
            7 => Field::Whole(i64::from(self.link_quality)),
            8 => Field::Whole(i64::from(self.rx_errors)),
            _ => Field::of_option(self.rtt_us),
        }
    }
}

/// `x` rounded to `n` decimals (the nearest f64, which prints with at most `n` decimals).
pub(crate) fn decimals(x: f64, n: i32) -> f64 {
    if !x.is_finite() {
        return x;
    }
    let s = 10f64.powi(n);
    let r = (x * s).round() / s;
    if r.is_finite() {
        r
    } else {
        x
    }
}

/// `x` rounded to `n` significant digits.
pub(crate) fn significant(x: f64, n: usize) -> f64 {
    if !x.is_finite() || x == 0.0 {
        return x;
    }
    format!("{x:.*e}", n.saturating_sub(1)).parse().unwrap_or(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The header a serde writer derives from the row type.
    fn derived<T: Serialize>(row: &T) -> String {
        let mut w = csv::Writer::from_writer(Vec::new());
        w.serialize(row).unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        text.lines().next().unwrap().to_string()
    }

    #[test]
    fn headers_are_the_row_types_fields() {
        let m = MetricsRow {
            tick: 0,
            t: 0.0,
            l2_error_sq: 0.0,
            ebar_pct: 0.0,
            kl: 0.0,
            min_robot_distance_m: None,
        };
        assert_eq!(derived(&m), METRICS.header().join(","));
        let p = PositionRow {
            tick: 0,
            t: 0.0,
            kind: "agent",
            index: 0,
            x_m: 0.0,
            y_m: None,
            z_m: None,
            theta_rad: None,
        };
        assert_eq!(derived(&p), POSITIONS.header().join(","));
        let c = CommandRow {
            tick: 0,
            robot: 0,
            v_m_s: 0.0,
            omega_rad_s: 0.0,
            wheel_l: 0.0,
            wheel_r: 0.0,
            tracking_error_m: 0.0,
            clamped: 0,
        };
        assert_eq!(derived(&c), COMMANDS.header().join(","));
        let t = TimingRow {
            tick: 0,
            compute_us: 0.0,
            latency_us: None,
            interval_us: None,
            skipped_periods: None,
        };
        assert_eq!(derived(&t), TIMINGS.header().join(","));
        let tl = TelemetryRow {
            tick: 0,
            robot: 0,
            ack_seq: 0,
            t_ms: 0,
            wheel_l: 0.0,
            wheel_r: 0.0,
            battery_v: 0.0,
            link_quality: 0,
            rx_errors: 0,
            rtt_us: None,
        };
        assert_eq!(derived(&tl), TELEMETRY.header().join(","));
    }

    #[test]
    fn rounding_prints_short() {
        assert_eq!(decimals(0.123_456_789, 6).to_string(), "0.123457");
        assert_eq!(decimals(-1.25e-7, 6), -0.0);
        assert_eq!(
            significant(1.234_567_890_123e-5, 9).to_string(),
            "0.0000123456789"
        );
        assert!(decimals(f64::NAN, 3).is_nan());
        assert_eq!(significant(0.0, 9), 0.0);
    }
}
