//! Overhead camera vision: capture, ArUco detection, calibration, pose estimation, synthetic camera.
