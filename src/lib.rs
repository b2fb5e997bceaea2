//! swarmlab: a mixed-reality swarm robotics station steered by continuification control.
pub mod api;
pub mod bench;
pub mod cli;
pub mod config;
pub mod continuum;
pub mod headless;
pub mod jitter;
pub mod obs;
pub mod recording;
pub mod robot_sim;
pub mod robotics;
pub mod snapshot;
pub mod station;
#[cfg(feature = "vision")]
pub mod vision;
