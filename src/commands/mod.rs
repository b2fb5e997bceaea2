//! The subcommands of the `swarmlab` binary, one file each; `main.rs` parses the command line
//! and dispatches here. Commands are the top layer: they may use every library module (the
//! station, the API, the headless trial, the numerics) and nothing imports them.

pub mod bench;
pub mod calibrate_intrinsics;
pub mod calibrate_motors;
pub mod cli;
pub mod config;
pub mod control;
pub mod link;
pub mod logging;
pub mod robot_sim;
pub mod serve;
pub mod sweep;
pub mod trial;
