//! The on-disk recording of a headless trial: CSV writers appended and flushed as it runs.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use crate::continuum::TickReport;

/// Appends metrics and positions rows; flushes every `flush_every` ticks and on drop.
#[derive(Debug)]
pub struct Recording {
    metrics: BufWriter<File>,
    positions: BufWriter<File>,
    dim: usize,
    positions_every: usize,
    flush_every: u64,
}

impl Recording {
    pub fn create(dir: &Path, dim: usize, positions_every: usize) -> std::io::Result<Self> {
        let mut metrics = BufWriter::new(File::create(dir.join("metrics.csv"))?);
        writeln!(metrics, "tick,t,l2_error_sq,ebar_pct,kl,tick_us")?;
        let mut positions = BufWriter::new(File::create(dir.join("positions.csv"))?);
        let axes = ["x0", "x1", "x2"][..dim].join(",");
        writeln!(positions, "tick,t,agent,{axes}")?;
        Ok(Self {
            metrics,
            positions,
            dim,
            positions_every,
            flush_every: 20,
        })
    }

    /// Writes one tick: its metrics, and the positions it started from every k-th tick.
    pub fn tick(&mut self, r: &TickReport, tick_us: f64, positions: &[f64]) -> std::io::Result<()> {
        let m = r.metrics;
        writeln!(
            self.metrics,
            "{},{:.4},{:.9e},{:.6},{:.9e},{:.1}",
            r.tick, r.t, m.l2_error_sq, m.ebar_pct, m.kl, tick_us
        )?;
        if r.tick % self.positions_every as u64 == 0 {
            self.positions_row(r.tick, r.t, positions)?;
        }
        if r.tick % self.flush_every == 0 {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes a positions snapshot.
    pub fn positions_row(&mut self, tick: u64, t: f64, positions: &[f64]) -> std::io::Result<()> {
        for (i, p) in positions.chunks_exact(self.dim).enumerate() {
            write!(self.positions, "{tick},{t:.4},{i}")?;
            for x in p {
                write!(self.positions, ",{x:.6}")?;
            }
            writeln!(self.positions)?;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.metrics.flush()?;
        self.positions.flush()
    }
}
