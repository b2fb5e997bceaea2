//! swarmlab: a mixed-reality swarm robotics station steered by continuification control.
pub mod api;
pub mod bench;
pub mod cli;
pub mod config;
pub mod continuum;
pub mod jitter;
pub mod obs;
pub mod robot_sim;
pub mod robotics;
pub mod snapshot;
pub mod station;
pub mod sweep;
pub mod trial;
#[cfg(feature = "vision")]
pub mod vision;
