//! Overhead camera vision: capture, ArUco detection, calibration, pose estimation, synthetic camera.
//!
//! Pure functions and structs over frames and configuration (no actors, no async), so the
//! Camera and Estimator actors can wrap them. Enabled by the `vision` cargo feature, which needs
//! the system OpenCV 4.x with the contrib aruco module (see `scripts/install-vision-deps.sh`).
//!
//! Per frame: [`pipeline::Pipeline::process`] takes a frame and returns detections, robot poses
//! in arena metres / radians, per-stage timings and (every n-th frame) the annotated JPEG view.

pub mod calibrate;
pub mod capture;
pub mod config;
pub mod detect;
pub mod pipeline;
pub mod pose;
pub mod synthetic;

pub use calibrate::{ArenaCalibration, CalibrationError, Intrinsics, ReprojectionReport};
pub use capture::{Capture, CaptureError, CaptureEvent, CaptureStats, Frame, StallMonitor};
pub use config::{CaptureSource, CornerMarker, QualityGate, RobotMarker, VisionConfig};
pub use detect::{DetectError, Detector, MarkerDetection};
pub use pipeline::{FrameOutput, FrameTimings, Pipeline, PipelineError};
pub use pose::{PoseEstimator, RobotPose};
pub use synthetic::{RenderOptions, Renderer, RobotTruth, SceneMarker, SyntheticCamera};
