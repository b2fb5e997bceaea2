//! Tests of the Parquet tables: every table written as Parquet reads back to exactly the rows
//! written as CSV, a file cut after a checkpoint reads to it, a corrupt file is an error
//! naming it.

use std::path::Path;

use super::*;
use crate::recording::reader::{read_rows, Rows};
use crate::recording::schema::{
    self, CommandRow, MetricsRow, PositionRow, RecordingFormat, TelemetryRow, TimingRow,
};
use crate::recording::table::read_table;
use crate::recording::writer::{Layout, RecordingWriter};

/// Awkward values: many digits, signed zeros, infinities, NaN, extremes of each width.
const FLOATS: [f64; 8] = [
    0.123_456_789_012,
    -1.25e-7,
    1.0e300,
    -2.5,
    f64::INFINITY,
    f64::NAN,
    std::f64::consts::PI,
    0.0,
];

fn rows(n: usize) -> (Vec<MetricsRow>, Vec<PositionRow<String>>) {
    let f = |i: usize| FLOATS[i % FLOATS.len()];
    let metrics = (0..n)
        .map(|i| MetricsRow {
            tick: i as u64 * 1_000_003,
            t: f(i),
            l2_error_sq: f(i + 1),
            ebar_pct: f(i + 2),
            kl: f(i + 3),
            min_robot_distance_m: (i % 3 != 0).then(|| f(i + 4)),
        })
        .collect();
    let kinds = ["agent", "robot", "ref"];
    let positions = (0..n)
        .map(|i| PositionRow {
            tick: i as u64 / 3,
            t: f(i),
            kind: kinds[i % 3].to_string(),
            index: if i == 1 { u32::MAX } else { i as u32 },
            x_m: f(i + 5),
            y_m: (i % 2 == 0).then(|| f(i + 6)),
            z_m: (i % 4 == 0).then(|| f(i + 7)),
            theta_rad: (i % 3 == 1).then_some(-0.0),
        })
        .collect();
    (metrics, positions)
}

fn station_rows(n: usize) -> (Vec<CommandRow>, Vec<TimingRow>, Vec<TelemetryRow>) {
    let f = |i: usize| FLOATS[i % FLOATS.len()];
    let commands = (0..n)
        .map(|i| CommandRow {
            tick: i as u64,
            robot: if i == 0 { u16::MAX } else { i as u16 },
            v_m_s: f(i),
            omega_rad_s: f(i + 1),
            wheel_l: f(i + 2),
            wheel_r: f(i + 3),
            tracking_error_m: f(i + 4),
            clamped: (i % 2) as u8,
        })
        .collect();
    let timings = (0..n)
        .map(|i| TimingRow {
            tick: i as u64,
            compute_us: f(i),
            latency_us: (i % 2 == 0).then(|| f(i + 1)),
            interval_us: (i > 0).then(|| f(i + 2)),
            skipped_periods: (i % 3 != 2).then_some(i as u64),
        })
        .collect();
    let telemetry = (0..n)
        .map(|i| TelemetryRow {
            tick: i as u64,
            robot: 1 + (i % 4) as u16,
            ack_seq: if i == 1 { u32::MAX } else { i as u32 },
            t_ms: u64::from(u32::MAX) + i as u64,
            wheel_l: f(i),
            wheel_r: f(i + 1),
            battery_v: f(i + 2),
            link_quality: if i == 2 { u8::MAX } else { i as u8 },
            rx_errors: i as u32 * 7,
            rtt_us: (i % 2 == 1).then(|| f(i + 3)),
        })
        .collect();
    (commands, timings, telemetry)
}

/// A station recording of `n` rows per table in `format`.
fn record(dir: &Path, format: RecordingFormat, n: usize) {
    let mut w = RecordingWriter::create(dir, "", Layout::Station, format).unwrap();
    let (metrics, positions) = rows(n);
    let (commands, timings, telemetry) = station_rows(n);
    for i in 0..n {
        w.metrics(metrics[i]).unwrap();
        w.position(positions[i].clone()).unwrap();
        w.command(commands[i]).unwrap();
        w.timing(timings[i]).unwrap();
        w.telemetry(telemetry[i]).unwrap();
        w.flush().unwrap();
    }
    w.finish().unwrap();
}

/// Every row of table `name` in `dir`, as text that tells every f64 apart (NaN included).
fn read_all<T: serde::de::DeserializeOwned + std::fmt::Debug>(
    dir: &Path,
    table: &schema::TableSpec,
) -> String {
    let (path, _) = table.find(dir).unwrap();
    let (rows, torn) = read_rows::<T>(&path, &["tick"]).unwrap();
    assert!(!torn, "{}", path.display());
    format!("{rows:?}")
}

#[test]
fn every_table_written_as_parquet_reads_back_to_the_rows_written_as_csv() {
    let (csv, pq) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let n = 40;
    record(csv.path(), RecordingFormat::Csv, n);
    record(pq.path(), RecordingFormat::Parquet, n);
    for t in schema::TABLES {
        assert!(csv.path().join(t.file(RecordingFormat::Csv)).is_file());
        assert!(pq.path().join(t.file(RecordingFormat::Parquet)).is_file());
        assert!(!pq.path().join(t.file(RecordingFormat::Csv)).exists());
    }
    let both = |t: &schema::TableSpec, read: fn(&Path, &schema::TableSpec) -> String| {
        let (a, b) = (read(csv.path(), t), read(pq.path(), t));
        assert_eq!(a, b, "{}", t.name);
        a
    };
    // the rows as written: rounded, and the same through either format
    let (metrics, positions) = rows(n);
    let rounded: Vec<_> = metrics.into_iter().map(MetricsRow::rounded).collect();
    assert_eq!(
        both(&schema::METRICS, read_all::<MetricsRow>),
        format!("{rounded:?}")
    );
    let rounded: Vec<_> = positions.into_iter().map(PositionRow::rounded).collect();
    assert_eq!(
        both(&schema::POSITIONS, read_all::<PositionRow>),
        format!("{rounded:?}")
    );
    both(&schema::COMMANDS, read_all::<CommandRow>);
    both(&schema::TIMINGS, read_all::<TimingRow>);
    both(&schema::TELEMETRY, read_all::<TelemetryRow>);
    // and as typed columns
    for t in crate::recording::table::TABLES {
        let (a, b) = (read_table(csv.path(), t), read_table(pq.path(), t));
        let (a, b) = (a.unwrap().unwrap(), b.unwrap().unwrap());
        assert_eq!(a.rows, n);
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "{t}");
    }
}

#[test]
fn a_parquet_file_cut_after_a_checkpoint_reads_to_it_and_reports_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("metrics.parquet");
    let (metrics, _) = rows(10);
    let metrics: Vec<MetricsRow> = metrics.into_iter().map(MetricsRow::rounded).collect();
    let mut t = ParquetTable::create(&path, &schema::METRICS)
        .unwrap()
        .with_groups(4, 3);
    let read = |bytes: &[u8]| {
        let p = dir.path().join("cut.parquet");
        std::fs::write(&p, bytes).unwrap();
        let mut rows: Rows<MetricsRow> = Rows::open(&p, &["tick"]).unwrap();
        let mut out = Vec::new();
        while let Some(r) = rows.next_row().unwrap() {
            out.push(r);
        }
        (format!("{out:?}"), rows.torn())
    };
    let expect = |n: usize| format!("{:?}", &metrics[..n]);
    // a new table is an empty, complete file
    assert_eq!(read(&std::fs::read(&path).unwrap()), (expect(0), false));
    for m in &metrics[..9] {
        t.push(m).unwrap();
    }
    // row groups of 4 rows: 8 rows checkpointed, one buffered
    let at_checkpoint = std::fs::read(&path).unwrap();
    assert_eq!(read(&at_checkpoint), (expect(8), false));
    // three flushes with rows buffered make a row group
    t.flush().unwrap();
    t.flush().unwrap();
    assert_eq!(read(&std::fs::read(&path).unwrap()).0, expect(8));
    t.flush().unwrap();
    let nine = std::fs::read(&path).unwrap();
    assert_eq!(read(&nine), (expect(9), false));
    t.push(&metrics[9]).unwrap();
    t.finish().unwrap();
    let full = std::fs::read(&path).unwrap();
    assert_eq!(read(&full), (expect(10), false));
    // cut anywhere after a checkpoint: its rows, torn
    let (eight, nine) = (at_checkpoint.len(), nine.len());
    for (cut, rows) in [
        (eight + 1, 8),
        ((eight + nine) / 2, 8),
        (nine + 1, 9),
        (full.len() - 1, 9),
    ] {
        assert_eq!(read(&full[..cut]), (expect(rows), true), "cut at {cut}");
    }
    // cut inside the checkpoint after the second row group: the first 4 rows
    assert_eq!(
        read(&at_checkpoint[..at_checkpoint.len() - 20]),
        (expect(4), true)
    );
}

#[test]
fn a_corrupt_parquet_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("positions.parquet");
    for bytes in [
        &b""[..],
        b"PAR1",
        b"PAR1 garbage garbage PAR1",
        b"not parquet at all",
    ] {
        std::fs::write(&path, bytes).unwrap();
        let e = Rows::<PositionRow>::open(&path, &[])
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with(&format!("{}: not a readable Parquet file", path.display())),
            "{e}"
        );
        let e = read_table(dir.path(), "positions").unwrap_err().to_string();
        assert!(
            e.contains("positions.parquet: not a readable Parquet file"),
            "{e}"
        );
    }
    // a column of another type than the row's is an error naming the row and column
    let mut t = ParquetTable::create(&path, &schema::METRICS).unwrap();
    t.push(&rows(1).0[0]).unwrap();
    t.finish().unwrap();
    let mut r: Rows<PositionRow> = Rows::open(&path, &[]).unwrap();
    let e = r.next_row().unwrap_err().to_string();
    assert!(e.contains("positions.parquet: row 1: "), "{e}");
}
