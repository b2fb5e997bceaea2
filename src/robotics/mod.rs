//! Pure robot-side control of the real robots: unicycle kinematics, reference tracking,
//! CBF safety filter and the per-tick [`RobotController`] that chains them.

pub mod arena;
pub mod cbf_qp;
pub mod error;
pub mod safety;
pub mod tracking;
pub mod unicycle;
