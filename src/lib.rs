//! swarmlab: a mixed-reality swarm robotics station steered by continuification control.
pub mod config;
pub mod continuum;
pub mod trial;
pub mod snapshot;
pub mod bench;
pub mod cli;
pub mod api;
