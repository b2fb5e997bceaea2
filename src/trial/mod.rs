//! Headless trials: run a configuration's closed loop as fast as the machine allows and write
//! its recording (metrics, positions, resolved config, summary, plots) into a directory.

pub mod headless;
pub mod plots;
pub mod record;
pub mod replay; // dashboard replay of station recordings

pub use headless::{run_headless, setup_from_config, HeadlessOptions, Summary, TrialError};
