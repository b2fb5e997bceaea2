//! Intrinsics calibration from a directory of board images (the `calibrate intrinsics` command).

use super::{calibrate_charuco, calibrate_chessboard, CameraCalibrationError, Intrinsics, Result};
use opencv::core::Mat;
use opencv::imgcodecs;
use opencv::prelude::*;
use std::path::{Path, PathBuf};

/// The calibration board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Board {
    /// Chessboard with `inner` = (columns, rows) inner corners.
    Chessboard { inner: (i32, i32), square_m: f64 },
    /// ChArUco board with `squares` = (columns, rows) squares.
    Charuco {
        squares: (i32, i32),
        square_m: f64,
        marker_m: f64,
        dictionary: i32,
    },
}

const EXTENSIONS: [&str; 7] = ["png", "jpg", "jpeg", "bmp", "tif", "tiff", "pgm"];

/// Image files in `dir` (by extension), sorted by name.
pub fn image_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let err = |m: String| CameraCalibrationError::File {
        path: dir.display().to_string(),
        message: m,
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| err(e.to_string()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| EXTENSIONS.contains(&x.to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(err(format!(
            "no images ({}) in the directory",
            EXTENSIONS.join(", ")
        )));
    }
    Ok(files)
}

/// Reads `files` as 8-bit grey images; an unreadable file is an error naming it.
pub fn read_images(files: &[PathBuf]) -> Result<Vec<Mat>> {
    files
        .iter()
        .map(|p| {
            let m = imgcodecs::imread(&p.to_string_lossy(), imgcodecs::IMREAD_GRAYSCALE)?;
            if m.empty() {
                return Err(CameraCalibrationError::File {
                    path: p.display().to_string(),
                    message: "not a readable image".into(),
                });
            }
            Ok(m)
        })
        .collect()
}

/// Calibrates from every image in `dir`.
pub fn calibrate_dir(dir: &Path, board: Board) -> Result<Intrinsics> {
    let images = read_images(&image_files(dir)?)?;
    match board {
        Board::Chessboard { inner, square_m } => calibrate_chessboard(&images, inner, square_m),
        Board::Charuco {
            squares,
            square_m,
            marker_m,
            dictionary,
        } => calibrate_charuco(&images, squares, square_m, marker_m, dictionary),
    }
}
