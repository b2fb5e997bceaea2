//! Robots in other processes on the synthetic camera (feature `vision`): `swarmlab serve
//! --camera synthetic` with four `swarmlab robot-sim` processes. Their published true poses
//! are rendered with ArUco markers and detected by the OpenCV pipeline like the station's own
//! simulated robots: each robot commanded in at least 90 % of the ticks, moved at least
//! 0.2 m, final E within 1.5 points of the in-process trial on the same camera; a killed
//! robot-sim is lost and, restarted, observed and steered again (`tests/robot_sim.rs` runs
//! the same on the simulated camera).
#![cfg(feature = "vision")]

mod common;

#[test]
#[cfg(unix)]
fn robot_sims_are_detected_by_aruco_and_steered() {
    common::procs::closed_loop(&[
        "camera.source=\"synthetic\"",
        "camera.synthetic_resolution=[1600,1200]",
        "camera.view_fps=0",
    ]);
}
