//! Calibration: camera intrinsics (chessboard / ChArUco), arena homography, parallax, quality gate.
//!
//! * [`Intrinsics`]: camera matrix + distortion + RMS error, JSON-serialisable; undistorts pixel
//!   coordinates into the ideal (distortion-free) pixel frame of the same camera matrix.
//! * [`calibrate_chessboard`] / [`calibrate_charuco`]: intrinsics from a list of images.
//! * [`ArenaCalibration`]: homography from undistorted pixels to arena metres, estimated from the
//!   four corner markers (16 corner points), with the camera nadir and height for the parallax
//!   correction and a [`ReprojectionReport`] (pixels and millimetres) checked by the quality gate.

use crate::vision::config::{QualityGate, VisionConfig};
use crate::vision::detect::MarkerDetection;
use nalgebra::{Matrix3, Vector3};
use opencv::core::{self, Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{aruco, calib3d, imgproc};
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

/// Calibration errors.
#[derive(Debug, Error)]
pub enum CalibrationError {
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
pub type Result<T, E = CalibrationError> = std::result::Result<T, E>;

/// Camera intrinsics: pinhole matrix and OpenCV distortion coefficients (k1, k2, p1, p2, k3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Image size the calibration is valid for, pixels (width, height).
    pub image_size: [u32; 2],
    /// Row-major camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels.
    pub camera_matrix: [[f64; 3]; 3],
    /// Distortion coefficients in OpenCV order (k1, k2, p1, p2, k3, ...).
    pub dist_coeffs: Vec<f64>,
    /// RMS reprojection error of the calibration, pixels (0 for a synthetic camera).
    pub rms_px: f64,
}

impl Intrinsics {
    /// Focal lengths (fx, fy), pixels.
    pub fn focal(&self) -> (f64, f64) {
        (self.camera_matrix[0][0], self.camera_matrix[1][1])
    }

    /// Camera matrix as an OpenCV `Mat` (CV_64F, 3 x 3).
    pub fn camera_mat(&self) -> Result<Mat> {
        Ok(Mat::from_slice_2d(&self.camera_matrix)?)
    }

    /// Distortion coefficients as an OpenCV `Mat` (CV_64F, 1 x n).
    pub fn dist_mat(&self) -> Result<Mat> {
        Ok(Mat::from_slice(&self.dist_coeffs)?.try_clone()?)
    }

    /// Camera matrix as nalgebra.
    pub fn k(&self) -> Matrix3<f64> {
        let m = &self.camera_matrix;
        Matrix3::new(
            m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
        )
    }

    /// Maps raw (distorted) pixel coordinates to ideal pixel coordinates of the same camera
    /// matrix (iterative undistortion, converged to ~1e-6 px).
    pub fn undistort(&self, pts: &[[f64; 2]]) -> Result<Vec<[f64; 2]>> {
        if pts.is_empty() {
            return Ok(Vec::new());
        }
        let src: Vector<Point2f> = pts
            .iter()
            .map(|p| Point2f::new(p[0] as f32, p[1] as f32))
            .collect();
        let mut dst = Vector::<Point2f>::new();
        let k = self.camera_mat()?;
        let crit = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 30, 1e-9)?;
        calib3d::undistort_points_iter(
            &src,
            &mut dst,
            &k,
            &self.dist_mat()?,
            &core::no_array(),
            &k,
            crit,
        )?;
        Ok(dst.iter().map(|p| [p.x as f64, p.y as f64]).collect())
    }

    /// Maps ideal pixel coordinates to raw (distorted) pixels: OpenCV's model with
    /// (k1, k2, p1, p2, k3); missing coefficients are zero.
    pub fn distort(&self, p: [f64; 2]) -> [f64; 2] {
        let m = &self.camera_matrix;
        let d = |i: usize| self.dist_coeffs.get(i).copied().unwrap_or(0.0);
        let (k1, k2, p1, p2, k3) = (d(0), d(1), d(2), d(3), d(4));
        let x = (p[0] - m[0][2]) / m[0][0];
        let y = (p[1] - m[1][2]) / m[1][1];
        let r2 = x * x + y * y;
        let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        [m[0][2] + m[0][0] * xd, m[1][2] + m[1][1] * yd]
    }

    /// Undistorts the corners of detections.
    pub fn undistort_detections(&self, dets: &[MarkerDetection]) -> Result<Vec<MarkerDetection>> {
        let flat: Vec<[f64; 2]> = dets.iter().flat_map(|d| d.corners).collect();
        let und = self.undistort(&flat)?;
        Ok(dets
            .iter()
            .zip(und.chunks_exact(4))
            .map(|(d, c)| MarkerDetection {
                id: d.id,
                corners: [c[0], c[1], c[2], c[3]],
            })
            .collect())
    }

    /// Writes the intrinsics as pretty JSON.
    pub fn save_json(&self, path: &Path) -> Result<()> {
        let err = |m: String| CalibrationError::File {
            path: path.display().to_string(),
            message: m,
        };
        let text = serde_json::to_string_pretty(self).map_err(|e| err(e.to_string()))?;
        std::fs::write(path, text).map_err(|e| err(e.to_string()))
    }

    /// Reads intrinsics from JSON.
    pub fn load_json(path: &Path) -> Result<Self> {
        let err = |m: String| CalibrationError::File {
            path: path.display().to_string(),
            message: m,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        serde_json::from_str(&text).map_err(|e| err(e.to_string()))
    }

    fn from_mats(size: Size, k: &Mat, d: &Mat, rms: f64) -> Result<Self> {
        let mut camera_matrix = [[0.0; 3]; 3];
        for (r, row) in camera_matrix.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = *k.at_2d::<f64>(r as i32, c as i32)?;
            }
        }
        let d = d.reshape(1, 1)?;
        let dist_coeffs = (0..d.cols())
            .map(|i| d.at_2d::<f64>(0, i).copied())
            .collect::<Result<_, _>>()?;
        Ok(Self {
            image_size: [size.width as u32, size.height as u32],
            camera_matrix,
            dist_coeffs,
            rms_px: rms,
        })
    }
}

fn to_gray(img: &Mat) -> Result<Mat> {
    if img.channels() == 1 {
        return Ok(img.try_clone()?);
    }
    let mut g = Mat::default();
    imgproc::cvt_color_def(img, &mut g, imgproc::COLOR_BGR2GRAY)?;
    Ok(g)
}

fn check_sizes(images: &[Mat]) -> Result<Size> {
    let first = images.first().ok_or(CalibrationError::TooFewViews {
        found: 0,
        total: 0,
        needed: 3,
    })?;
    let s0 = first.size()?;
    for (index, im) in images.iter().enumerate() {
        let s = im.size()?;
        if s != s0 {
            return Err(CalibrationError::ImageSize {
                index,
                got: (s.width, s.height),
                expected: (s0.width, s0.height),
            });
        }
    }
    Ok(s0)
}

/// Intrinsics from chessboard images. `inner_corners` = (columns, rows) of inner corners,
/// `square_m` = square side in metres. Needs the board in at least 3 images. Estimates fx, fy,
/// cx, cy, k1, k2, p1, p2 (k3 fixed at 0).
pub fn calibrate_chessboard(
    images: &[Mat],
    inner_corners: (i32, i32),
    square_m: f64,
) -> Result<Intrinsics> {
    let size = check_sizes(images)?;
    let pattern = Size::new(inner_corners.0, inner_corners.1);
    let board: Vector<Point3f> = (0..inner_corners.1)
        .flat_map(|r| (0..inner_corners.0).map(move |c| (r, c)))
        .map(|(r, c)| {
            Point3f::new(
                (c as f64 * square_m) as f32,
                (r as f64 * square_m) as f32,
                0.0,
            )
        })
        .collect();
    let mut obj = Vector::<Vector<Point3f>>::new();
    let mut img = Vector::<Vector<Point2f>>::new();
    let crit = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 50, 1e-4)?;
    for im in images {
        let gray = to_gray(im)?;
        let mut corners = Vector::<Point2f>::new();
        let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE;
        if calib3d::find_chessboard_corners(&gray, pattern, &mut corners, flags)? {
            imgproc::corner_sub_pix(
                &gray,
                &mut corners,
                Size::new(5, 5),
                Size::new(-1, -1),
                crit,
            )?;
            obj.push(board.clone());
            img.push(corners);
        }
    }
    run_calibration(&obj, &img, size, images.len())
}

fn run_calibration(
    obj: &Vector<Vector<Point3f>>,
    img: &Vector<Vector<Point2f>>,
    size: Size,
    total: usize,
) -> Result<Intrinsics> {
    if obj.len() < 3 {
        return Err(CalibrationError::TooFewViews {
            found: obj.len(),
            total,
            needed: 3,
        });
    }
    let mut k = Mat::default();
    let mut d = Mat::default();
    let mut rvecs = Vector::<Mat>::new();
    let mut tvecs = Vector::<Mat>::new();
    let crit = TermCriteria::new(
        core::TermCriteria_COUNT + core::TermCriteria_EPS,
        100,
        1e-10,
    )?;
    let rms = calib3d::calibrate_camera(
        obj,
        img,
        size,
        &mut k,
        &mut d,
        &mut rvecs,
        &mut tvecs,
        calib3d::CALIB_FIX_K3,
        crit,
    )?;
    Intrinsics::from_mats(size, &k, &d, rms)
}

/// Intrinsics from ChArUco board images: `squares` = (x, y) squares, side lengths in metres,
/// `dictionary` = OpenCV predefined dictionary id.
pub fn calibrate_charuco(
    images: &[Mat],
    squares: (i32, i32),
    square_m: f64,
    marker_m: f64,
    dictionary: i32,
) -> Result<Intrinsics> {
    let size = check_sizes(images)?;
    let dict = aruco::get_predefined_dictionary_i32(dictionary)?;
    let board = aruco::CharucoBoard::create(
        squares.0,
        squares.1,
        square_m as f32,
        marker_m as f32,
        &dict,
    )?;
    let params = aruco::DetectorParameters::create()?;
    let chess = board.chessboard_corners();
    let mut obj = Vector::<Vector<Point3f>>::new();
    let mut img = Vector::<Vector<Point2f>>::new();
    for im in images {
        let gray = to_gray(im)?;
        let mut corners = Vector::<Vector<Point2f>>::new();
        let mut ids = Vector::<i32>::new();
        let mut rejected = Vector::<Vector<Point2f>>::new();
        aruco::detect_markers(&gray, &dict, &mut corners, &mut ids, &params, &mut rejected)?;
        if ids.len() < 4 {
            continue;
        }
        let mut ch_corners = Vector::<Point2f>::new();
        let mut ch_ids = Vector::<i32>::new();
        let n = aruco::interpolate_corners_charuco(
            &corners,
            &ids,
            &gray,
            &board,
            &mut ch_corners,
            &mut ch_ids,
            &core::no_array(),
            &core::no_array(),
            2,
        )?;
        if n < 6 {
            continue;
        }
        let o: Vector<Point3f> = ch_ids
            .iter()
            .map(|i| chess.get(i as usize))
            .collect::<Result<_, _>>()?;
        obj.push(o);
        img.push(ch_corners);
    }
    run_calibration(&obj, &img, size, images.len())
}

/// Reprojection error of one corner marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarkerError {
    /// Corner marker id.
    pub marker_id: i32,
    /// RMS over its 4 corners, pixels (undistorted image).
    pub rms_px: f64,
    /// RMS over its 4 corners, millimetres on the floor.
    pub rms_mm: f64,
}

/// Reprojection error of the arena homography across the arena.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReprojectionReport {
    /// RMS over all corner points, pixels.
    pub rms_px: f64,
    /// Maximum over all corner points, pixels.
    pub max_px: f64,
    /// RMS over all corner points, millimetres.
    pub rms_mm: f64,
    /// Maximum over all corner points, millimetres.
    pub max_mm: f64,
    /// Per corner marker.
    pub per_marker: Vec<MarkerError>,
}

impl ReprojectionReport {
    /// Checks the arena part of the quality gate.
    pub fn check(&self, gate: &QualityGate) -> Result<()> {
        if self.rms_px > gate.max_reprojection_px {
            return Err(CalibrationError::QualityGate(format!(
                "homography reprojection RMS {:.3} px > {:.3} px",
                self.rms_px, gate.max_reprojection_px
            )));
        }
        if self.rms_mm > gate.max_reprojection_mm {
            return Err(CalibrationError::QualityGate(format!(
                "arena position RMS {:.3} mm > {:.3} mm",
                self.rms_mm, gate.max_reprojection_mm
            )));
        }
        Ok(())
    }
}

/// Image-to-arena map: homography from undistorted pixels to arena metres, plus the camera
/// nadir and height for the parallax correction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArenaCalibration {
    /// Row-major homography: undistorted pixel (u, v, 1) -> arena (x, y, 1) metres.
    pub image_to_arena: [[f64; 3]; 3],
    /// Inverse homography: arena metres -> undistorted pixel.
    pub arena_to_image: [[f64; 3]; 3],
    /// Camera height above the floor used for parallax, metres.
    pub camera_height_m: f64,
    /// Floor point below the camera's optical centre, arena metres.
    pub nadir_m: [f64; 2],
    /// Camera height estimated from the homography and the intrinsics, metres.
    pub estimated_camera_height_m: f64,
    /// Fit quality.
    pub report: ReprojectionReport,
}

fn to_na(m: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| m[r][c])
}

fn from_na(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    let mut o = [[0.0; 3]; 3];
    for (r, row) in o.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    o
}

/// Applies a row-major homography to a point.
pub fn apply_homography(h: &[[f64; 3]; 3], p: [f64; 2]) -> [f64; 2] {
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    [
        (h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w,
        (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w,
    ]
}

/// Arena positions of a square marker's corners (TL, TR, BR, BL of the marker image), for a
/// marker centred at `c` with side `s` metres and heading `theta` radians (marker +x direction).
pub fn marker_corners_arena(c: [f64; 2], s: f64, theta: f64) -> [[f64; 2]; 4] {
    let (sn, cs) = theta.sin_cos();
    let h = s / 2.0;
    [[-h, h], [h, h], [h, -h], [-h, -h]]
        .map(|[x, y]| [c[0] + cs * x - sn * y, c[1] + sn * x + cs * y])
}

/// Camera centre (x, y, height) in arena metres from the floor homography and the camera matrix.
pub fn camera_centre_from_homography(
    k: &Matrix3<f64>,
    arena_to_image: &Matrix3<f64>,
) -> Option<[f64; 3]> {
    let m = k.try_inverse()? * arena_to_image;
    let (m1, m2, m3) = (m.column(0), m.column(1), m.column(2));
    let mut lambda = 2.0 / (m1.norm() + m2.norm());
    if m3[2] * lambda < 0.0 {
        lambda = -lambda;
    }
    let r1: Vector3<f64> = m1 * lambda;
    let r2: Vector3<f64> = m2 * lambda;
    let t: Vector3<f64> = m3 * lambda;
    let r3 = r1.cross(&r2);
    let r = Matrix3::from_columns(&[r1, r2, r3]);
    // Nearest rotation.
    let svd = r.svd(true, true);
    let r = svd.u? * svd.v_t?;
    let c = -(r.transpose() * t);
    Some([c[0], c[1], c[2].abs()])
}

impl ArenaCalibration {
    /// Estimates the arena map from detections of the corner markers (undistorted pixels).
    /// Unknown ids are ignored; all configured corner markers must be present.
    pub fn estimate(
        cfg: &VisionConfig,
        intrinsics: &Intrinsics,
        undistorted: &[MarkerDetection],
    ) -> Result<Self> {
        let mut img_pts = Vec::new();
        let mut arena_pts = Vec::new();
        let mut missing = Vec::new();
        for cm in &cfg.corners {
            match undistorted.iter().find(|d| d.id == cm.marker_id) {
                Some(d) => {
                    img_pts.extend(d.corners);
                    arena_pts.extend(marker_corners_arena(
                        cm.position_m,
                        cfg.corner_marker_size_m,
                        0.0,
                    ));
                }
                None => missing.push(cm.marker_id),
            }
        }
        if !missing.is_empty() || img_pts.len() < 4 {
            return Err(CalibrationError::MissingCornerMarkers(missing));
        }
        let src: Vector<Point2f> = img_pts
            .iter()
            .map(|p| Point2f::new(p[0] as f32, p[1] as f32))
            .collect();
        let dst: Vector<Point2f> = arena_pts
            .iter()
            .map(|p| Point2f::new(p[0] as f32, p[1] as f32))
            .collect();
        let h = calib3d::find_homography(&src, &dst, &mut core::no_array(), 0, 3.0)?;
        if h.empty() {
            return Err(CalibrationError::Homography);
        }
        let mut hm = [[0.0; 3]; 3];
        for (r, row) in hm.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = *h.at_2d::<f64>(r as i32, c as i32)?;
            }
        }
        let h_na = to_na(&hm);
        let inv = h_na.try_inverse().ok_or(CalibrationError::Homography)?;
        let centre = camera_centre_from_homography(&intrinsics.k(), &inv)
            .ok_or(CalibrationError::Homography)?;
        let nadir_m = cfg.camera_nadir_m.unwrap_or([centre[0], centre[1]]);
        let arena_to_image = from_na(&inv);
        let report = reprojection_report(cfg, &hm, &arena_to_image, undistorted);
        Ok(Self {
            image_to_arena: hm,
            arena_to_image,
            camera_height_m: cfg.camera_height_m,
            nadir_m,
            estimated_camera_height_m: centre[2],
            report,
        })
    }

    /// Floor position (arena metres) of an undistorted pixel.
    pub fn image_to_floor(&self, p: [f64; 2]) -> [f64; 2] {
        apply_homography(&self.image_to_arena, p)
    }

    /// Undistorted pixel of a floor position.
    pub fn floor_to_image(&self, p: [f64; 2]) -> [f64; 2] {
        apply_homography(&self.arena_to_image, p)
    }

    /// Parallax correction: a point at height `h` that appears at floor position `p` is at
    /// `c + (p - c)(H - h)/H`, `c` the nadir and `H` the camera height.
    pub fn correct_parallax(&self, p: [f64; 2], h: f64) -> [f64; 2] {
        let k = (self.camera_height_m - h) / self.camera_height_m;
        let c = self.nadir_m;
        [c[0] + (p[0] - c[0]) * k, c[1] + (p[1] - c[1]) * k]
    }

    /// Arena position of an undistorted pixel showing a point at height `h` metres.
    pub fn image_to_arena(&self, p: [f64; 2], h: f64) -> [f64; 2] {
        self.correct_parallax(self.image_to_floor(p), h)
    }

    /// Checks the fit against the quality gate.
    pub fn check(&self, gate: &QualityGate) -> Result<()> {
        self.report.check(gate)
    }
}

fn reprojection_report(
    cfg: &VisionConfig,
    img_to_arena: &[[f64; 3]; 3],
    arena_to_img: &[[f64; 3]; 3],
    dets: &[MarkerDetection],
) -> ReprojectionReport {
    let mut per_marker = Vec::new();
    let (mut sum_px, mut sum_mm, mut max_px, mut max_mm, mut n) =
        (0.0, 0.0, 0.0f64, 0.0f64, 0usize);
    for cm in &cfg.corners {
        let Some(d) = dets.iter().find(|d| d.id == cm.marker_id) else {
            continue;
        };
        let truth = marker_corners_arena(cm.position_m, cfg.corner_marker_size_m, 0.0);
        let (mut mpx, mut mmm) = (0.0, 0.0);
        for (img, arena) in d.corners.iter().zip(truth) {
            let proj = apply_homography(arena_to_img, arena);
            let epx = (proj[0] - img[0]).hypot(proj[1] - img[1]);
            let back = apply_homography(img_to_arena, *img);
            let emm = 1000.0 * (back[0] - arena[0]).hypot(back[1] - arena[1]);
            mpx += epx * epx;
            mmm += emm * emm;
            max_px = max_px.max(epx);
            max_mm = max_mm.max(emm);
        }
        sum_px += mpx;
        sum_mm += mmm;
        n += 4;
        per_marker.push(MarkerError {
            marker_id: cm.marker_id,
            rms_px: (mpx / 4.0).sqrt(),
            rms_mm: (mmm / 4.0).sqrt(),
        });
    }
    let n = n.max(1) as f64;
    ReprojectionReport {
        rms_px: (sum_px / n).sqrt(),
        max_px,
        rms_mm: (sum_mm / n).sqrt(),
        max_mm,
        per_marker,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ideal_intrinsics() -> Intrinsics {
        Intrinsics {
            image_size: [1600, 1200],
            camera_matrix: [[620.0, 0.0, 800.0], [0.0, 620.0, 600.0], [0.0, 0.0, 1.0]],
            dist_coeffs: vec![0.0; 5],
            rms_px: 0.0,
        }
    }

    /// Straight-down camera at (1.1, 0.9, 1.0): arena (x, y) -> pixel.
    fn project(p: [f64; 3]) -> [f64; 2] {
        let z = 1.0 - p[2];
        [
            800.0 + 620.0 * (p[0] - 1.1) / z,
            600.0 - 620.0 * (p[1] - 0.9) / z,
        ]
    }

    fn corner_detections(cfg: &VisionConfig) -> Vec<MarkerDetection> {
        cfg.corners
            .iter()
            .map(|c| MarkerDetection {
                id: c.marker_id,
                corners: marker_corners_arena(c.position_m, cfg.corner_marker_size_m, 0.0)
                    .map(|[x, y]| project([x, y, 0.0])),
            })
            .collect()
    }

    #[test]
    fn homography_round_trip_nadir_and_parallax() {
        let cfg = VisionConfig::default();
        let cal = ArenaCalibration::estimate(&cfg, &ideal_intrinsics(), &corner_detections(&cfg))
            .unwrap();
        assert!(cal.report.rms_px < 1e-3, "{:?}", cal.report);
        assert!(cal.report.rms_mm < 1e-3);
        assert!(
            (cal.nadir_m[0] - 1.1).abs() < 1e-4 && (cal.nadir_m[1] - 0.9).abs() < 1e-4,
            "{:?}",
            cal.nadir_m
        );
        assert!((cal.estimated_camera_height_m - 1.0).abs() < 1e-4);
        for p in [[0.3, 0.4], [1.7, 1.2], [1.0, 1.9]] {
            let q = cal.image_to_floor(cal.floor_to_image(p));
            assert!((q[0] - p[0]).abs() < 1e-9 && (q[1] - p[1]).abs() < 1e-9);
            let px = project([p[0], p[1], 0.12]);
            let a = cal.image_to_arena(px, 0.12);
            assert!((a[0] - p[0]).hypot(a[1] - p[1]) < 1e-5, "{a:?} vs {p:?}");
        }
        cal.check(&cfg.quality_gate).unwrap();
    }

    #[test]
    fn missing_corner_and_quality_gate() {
        let cfg = VisionConfig::default();
        let mut dets = corner_detections(&cfg);
        dets.pop();
        let err = ArenaCalibration::estimate(&cfg, &ideal_intrinsics(), &dets).unwrap_err();
        assert!(
            matches!(err, CalibrationError::MissingCornerMarkers(ref v) if v == &vec![43]),
            "{err}"
        );
        let mut dets = corner_detections(&cfg);
        dets[0].corners[0][0] += 6.0;
        let cal = ArenaCalibration::estimate(&cfg, &ideal_intrinsics(), &dets).unwrap();
        assert!(matches!(
            cal.check(&cfg.quality_gate),
            Err(CalibrationError::QualityGate(_))
        ));
    }

    #[test]
    fn intrinsics_json_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("intrinsics.json");
        let i = ideal_intrinsics();
        i.save_json(&path).unwrap();
        assert_eq!(Intrinsics::load_json(&path).unwrap(), i);
        assert!(matches!(
            Intrinsics::load_json(&dir.path().join("none.json")),
            Err(CalibrationError::File { .. })
        ));
    }
}
