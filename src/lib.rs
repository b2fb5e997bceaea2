//! swarmlab: a mixed-reality swarm robotics station steered by continuification control.
pub mod continuum;
#[cfg(feature = "vision")]
pub mod vision;
