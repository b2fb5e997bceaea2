//! Calibration: camera intrinsics (chessboard / ChArUco), arena homography, parallax, quality gate.
//!
//! * [`Intrinsics`]: camera matrix + distortion + RMS error, JSON-serialisable; undistorts pixel
//!   coordinates into the ideal (distortion-free) pixel frame of the same camera matrix.
//! * [`calibrate_chessboard`] / [`calibrate_charuco`]: intrinsics from a list of images;
//!   [`images::calibrate_dir`] from a directory of image files (`swarmlab calibrate intrinsics`).
//! * [`ArenaCalibration`]: homography from undistorted pixels to arena metres, estimated from the
//!   four corner markers (16 corner points), with the camera nadir and height for the parallax
//!   correction and a [`ReprojectionReport`] (pixels and millimetres) checked by the quality gate.

mod arena;
pub mod images;
mod intrinsics;

pub use arena::{
    apply_homography, camera_centre_from_homography, marker_corners_arena, ArenaCalibration,
    MarkerError, ReprojectionReport,
};
pub use intrinsics::{calibrate_charuco, calibrate_chessboard, Intrinsics};
use thiserror::Error;

/// Calibration errors.
#[derive(Debug, Error)]
pub enum CameraCalibrationError {
    /// An OpenCV call failed.
    #[error("OpenCV error: {0}")]
    OpenCv(#[from] opencv::Error),
    /// Too few images showed the calibration pattern.
    #[error("calibration pattern found in {found} of {total} images, need at least {needed}")]
    TooFewViews {
        /// Views in which the pattern was found.
        found: usize,
        /// Images given.
        total: usize,
        /// Views needed.
        needed: usize,
    },
    /// Calibration images differ in size.
    #[error("calibration image {index} is {got:?}, expected {expected:?}")]
    ImageSize {
        /// Image index.
        index: usize,
        /// Its size (w, h).
        got: (i32, i32),
        /// Size of the first image (w, h).
        expected: (i32, i32),
    },
    /// Corner markers missing from the frame.
    #[error("corner markers {0:?} not detected: cannot estimate the arena homography")]
    MissingCornerMarkers(Vec<i32>),
    /// The homography is degenerate.
    #[error("arena homography estimation failed (degenerate corner marker layout?)")]
    Homography,
    /// The calibration is too poor to run a trial.
    #[error("calibration rejected by the quality gate: {0}")]
    QualityGate(String),
    /// Reading or writing an intrinsics file failed.
    #[error("intrinsics file {path}: {message}")]
    File {
        /// File path.
        path: String,
        /// What went wrong.
        message: String,
    },
}

/// Result alias for calibration.
pub type Result<T, E = CameraCalibrationError> = std::result::Result<T, E>;
