//! Pure robot-side control of the real robots: unicycle kinematics, reference tracking,
//! CBF safety filter and the per-tick [`RobotController`] that chains them.

pub mod error;
pub mod tracking;
pub mod unicycle;
