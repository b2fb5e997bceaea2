//! Overhead camera vision: capture, ArUco detection, calibration, pose estimation, synthetic camera.
//!
//! Pure functions and structs over frames and configuration (no actors, no async), so the
//! Camera and Estimator actors can wrap them. Enabled by the `vision` cargo feature, which needs
//! the system OpenCV 4.x with the contrib aruco module and clang for the binding generator:
//! `scripts/install-vision-deps.sh` (Debian: `libopencv-dev libopencv-contrib-dev clang
//! libclang-dev`). A real USB/CSI camera additionally needs V4L2 access (`/dev/videoN`, user in
//! the `video` group); `v4l-utils` helps to list modes.
//!
//! Flow: [`calibrate::calibrate_chessboard`] / [`calibrate::calibrate_charuco`] give
//! [`Intrinsics`] (saved as JSON); [`Pipeline::calibrate`] estimates the arena homography from
//! the four corner markers in one frame ([`Pipeline::check_quality`] is the quality gate);
//! [`Capture`] delivers timestamped frames; [`Pipeline::process`] turns each frame into
//! detections, robot poses in arena metres / radians, per-stage timings and, every n-th frame,
//! the annotated JPEG view. Once every robot has been seen, frames are searched only around the
//! robots' last positions ([`track::RoiTracker`], `tracking_roi_px`), with a full-frame pass
//! when a robot is not found and every `full_detect_every` frames. [`Renderer`] renders
//! synthetic frames for simulation and tests.

pub mod annotate;
pub mod calibrate;
pub mod capture;
pub mod config;
pub mod detect;
pub mod pipeline;
pub mod pose;
pub mod synthetic;
pub mod track;

pub use annotate::ViewGeometry;
pub use calibrate::{ArenaCalibration, CameraCalibrationError, Intrinsics, ReprojectionReport};
pub use capture::{CameraFrame, Capture, CaptureError, CaptureEvent, CaptureStats, StallMonitor};
pub use config::{
    CaptureSource, CornerMarker, DetectorTuning, QualityGate, RobotMarker, VisionConfig,
};
pub use detect::{DetectError, Detector, MarkerDetection};
pub use pipeline::{FrameOutput, FrameTimings, Pipeline, PipelineError};
pub use pose::{MarkerPose, PoseEstimator};
pub use synthetic::{RenderOptions, Renderer, RobotTruth, SceneMarker, SyntheticCamera};
