//! Headless trials: run a configuration's closed loop as fast as the machine allows and write
//! its recording (metrics, positions, resolved config, summary, plots) into a directory.

pub mod headless;
pub mod plots;
pub mod record;

pub use headless::{run_headless, setup_from_config, HeadlessOptions, Summary, TrialError};
