//! Parameter sweeps: the Cartesian product of `--vary` lists × seeds run as headless (or
//! lockstep station) trials, one folder each under the sweep directory, locally N at a time
//! or as a Slurm array job; `sweep.csv`, `sweep.json` and plots collected from what finished.

pub mod collect;
pub mod plots;
pub mod runner;
pub mod slurm;
pub mod spec;
pub mod table;

use std::path::PathBuf;

pub use collect::{collect, Collected};
pub use runner::{run_one, run_sweep, RunOptions, RunReport, TrialOutcome};
pub use spec::{Axis, SweepRequest, SweepSpec, TrialPlan};
pub use table::Row;

/// Failures of a sweep, each naming what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    #[error("--vary {key}: {reason}")]
    Vary { key: String, reason: String },
    #[error("{arg}: {reason}")]
    Arg { arg: String, reason: String },
    #[error("trial {trial}: {source}")]
    Config {
        trial: String,
        #[source]
        source: crate::config::ConfigError,
    },
    #[error("{} is not a sweep directory: {reason}", .dir.display())]
    NotASweep { dir: PathBuf, reason: String },
    #[error("{} holds a different sweep ({what} differs); resume with the same command or use a new --out", .dir.display())]
    Mismatch { dir: PathBuf, what: String },
    #[error("trial index {index} out of range: the sweep has {count} trials (0..={})", .count.saturating_sub(1))]
    Index { index: usize, count: usize },
    #[error("{}: {source}", .path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("--slurm-opt {0}: expected an sbatch option like --time=00:10:00")]
    SlurmOpt(String),
    #[error("sbatch: {0}")]
    Submit(String),
    #[error("{failed} of {total} trials failed (see their sweep-trial.json); run the same command again to retry them")]
    TrialsFailed { failed: usize, total: usize },
}

impl SweepError {
    /// Bad input on the command line or in the configuration (exit code 2).
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            Self::Vary { .. }
                | Self::Arg { .. }
                | Self::Config { .. }
                | Self::NotASweep { .. }
                | Self::Mismatch { .. }
                | Self::Index { .. }
                | Self::SlurmOpt(_)
        )
    }

    /// A count argument (`--jobs`, `--seeds`, `--robots`) that was 0.
    pub fn at_least_one(arg: &str) -> Self {
        Self::Arg {
            arg: arg.to_string(),
            reason: "must be at least 1".into(),
        }
    }

    /// An I/O error on `path`, for `map_err`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }
}
