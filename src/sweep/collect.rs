//! `sweep collect`: `sweep.csv` and the plots of a sweep from whatever has finished.

use std::path::Path;

use super::spec::SweepSpec;
use super::table::{rows, to_csv, Row};
use super::SweepError;

/// What `collect` found and wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Collected {
    pub rows: Vec<Row>,
    pub done: usize,
    pub failed: usize,
    /// Running now or interrupted.
    pub running: usize,
    pub pending: usize,
    /// The plot files written in the sweep directory.
    pub plots: Vec<String>,
}

/// Builds `sweep.csv` and the plots of the sweep in `dir` from whatever has finished.
pub fn collect(dir: &Path) -> Result<Collected, SweepError> {
    let spec = SweepSpec::read(dir)?;
    let rows = rows(dir, &spec);
    let csv = dir.join("sweep.csv");
    let tmp = dir.join(".sweep.csv.tmp");
    std::fs::write(&tmp, to_csv(&spec, &rows)).map_err(SweepError::io(&tmp))?;
    std::fs::rename(&tmp, &csv).map_err(SweepError::io(&csv))?;
    let plots = super::plots::draw(dir, &spec, &rows);
    let count = |s: &str| rows.iter().filter(|r| r.status == s).count();
    Ok(Collected {
        done: count("done"),
        failed: count("failed"),
        running: count("running"),
        pending: count("pending"),
        plots,
        rows,
    })
}
