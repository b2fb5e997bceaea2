//! `sweep.csv`: one row per trial (the varied keys, the seed, the summary's figures, the
//! folder and the status), read from whatever the trials' folders hold; `collect` writes it
//! and the plots, locally and after a cluster run alike.

use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::runner::{read_status, RunStatus};
use super::spec::SweepSpec;

/// The summary columns, as in each trial's `summary.json`.
pub const FIGURES: [&str; 6] = [
    "final_ebar_pct",
    "min_ebar_pct",
    "final_kl",
    "max_kl",
    "ticks",
    "wall_time_s",
];

/// One trial of the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Row {
    pub index: usize,
    /// The value of each varied key, in the order of the sweep's `vary`.
    pub values: Vec<String>,
    pub seed: u64,
    pub final_ebar_pct: Option<f64>,
    pub min_ebar_pct: Option<f64>,
    pub final_kl: Option<f64>,
    pub max_kl: Option<f64>,
    pub ticks: Option<u64>,
    pub wall_time_s: Option<f64>,
    /// The trial's folder, relative to the sweep directory.
    pub dir: String,
    /// `pending` (never started), `running` (or interrupted), `done` or `failed`.
    pub status: String,
    pub error: Option<String>,
}

/// The first of `names` that the summary holds as a number.
fn number(summary: &serde_json::Value, names: &[&str]) -> Option<f64> {
    names.iter().find_map(|n| summary.get(*n)?.as_f64())
}

/// The row of every trial, as its folder stands now.
pub fn rows(dir: &Path, spec: &SweepSpec) -> Vec<Row> {
    spec.trials
        .iter()
        .map(|t| {
            let tdir = dir.join(&t.dir);
            let outcome = read_status(&tdir);
            let mut row = Row {
                index: t.index,
                values: t.values.clone(),
                seed: t.seed,
                final_ebar_pct: None,
                min_ebar_pct: None,
                final_kl: None,
                max_kl: None,
                ticks: None,
                wall_time_s: None,
                dir: t.dir.clone(),
                status: match outcome.as_ref().map(|o| o.status) {
                    None => "pending",
                    Some(RunStatus::Running) => "running",
                    Some(RunStatus::Done) => "done",
                    Some(RunStatus::Failed) => "failed",
                }
                .into(),
                error: outcome.as_ref().and_then(|o| o.error.clone()),
            };
            let summary = std::fs::read_to_string(tdir.join("summary.json"))
                .ok()
                .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok());
            if let (Some(o), Some(s)) = (outcome.filter(|o| o.status == RunStatus::Done), summary) {
                // station summaries may still carry the short names
                row.final_ebar_pct = number(&s, &["final_ebar_pct", "ebar_pct"]);
                row.min_ebar_pct = number(&s, &["min_ebar_pct"]);
                row.final_kl = number(&s, &["final_kl", "kl"]);
                row.max_kl = number(&s, &["max_kl"]);
                row.ticks = number(&s, &["ticks", "tick"]).map(|v| v as u64);
                row.wall_time_s = number(&s, &["wall_time_s"]).or(Some(o.wall_time_s));
            }
            row
        })
        .collect()
}

/// A CSV field, quoted when it holds a comma, a quote or a line break.
fn field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map(|v| v.to_string()).unwrap_or_default()
}

/// The table as CSV text.
pub fn to_csv(spec: &SweepSpec, rows: &[Row]) -> String {
    let mut out = String::from("index");
    for a in &spec.vary {
        out.push(',');
        out.push_str(&field(&a.key));
    }
    out.push_str(",seed");
    for f in FIGURES {
        out.push(',');
        out.push_str(f);
    }
    out.push_str(",dir,status\n");
    for r in rows {
        let _ = write!(out, "{}", r.index);
        for v in &r.values {
            out.push(',');
            out.push_str(&field(v));
        }
        let _ = writeln!(
            out,
            ",{},{},{},{},{},{},{},{},{}",
            r.seed,
            opt(r.final_ebar_pct),
            opt(r.min_ebar_pct),
            opt(r.final_kl),
            opt(r.max_kl),
            opt(r.ticks),
            opt(r.wall_time_s),
            field(&r.dir),
            r.status
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::spec::{plan_trials, Axis};

    #[test]
    fn csv_has_a_column_per_key_and_quotes_arrays() {
        let vary = vec![Axis {
            key: "desired.center".into(),
            values: vec!["[0, 1]".into()],
        }];
        let spec = SweepSpec {
            scenario: "s.toml".into(),
            trials: plan_trials(&vary, &[1]),
            vary,
            seeds: vec![1],
            set: vec![],
            robots: None,
        };
        let mut r = rows(Path::new("/nonexistent"), &spec);
        assert_eq!(r[0].status, "pending");
        r[0].final_ebar_pct = Some(1.5);
        let csv = to_csv(&spec, &r);
        let mut lines = csv.lines();
        assert_eq!(
            lines.next().unwrap(),
            "index,desired.center,seed,final_ebar_pct,min_ebar_pct,final_kl,max_kl,ticks,wall_time_s,dir,status"
        );
        assert_eq!(
            lines.next().unwrap(),
            "0,\"[0, 1]\",1,1.5,,,,,,0000-desired.center=_0__1_-seed=1,pending"
        );
    }
}
