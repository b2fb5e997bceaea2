//! Camera intrinsics: the pinhole + distortion model, undistortion, JSON files, and calibration
//! from chessboard or ChArUco images.

use super::{CameraCalibrationError, Result};
use crate::vision::detect::MarkerDetection;
use nalgebra::Matrix3;
use opencv::core::{self, Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{aruco, calib3d, imgproc};
use serde::{Deserialize, Serialize};
use std::path::Path;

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
        let err = |m: String| CameraCalibrationError::File {
            path: path.display().to_string(),
            message: m,
        };
        let text = serde_json::to_string_pretty(self).map_err(|e| err(e.to_string()))?;
        std::fs::write(path, text).map_err(|e| err(e.to_string()))
    }

    /// Reads the configured intrinsics file and checks it matches the configured resolution.
    pub fn for_config(cfg: &crate::vision::config::VisionConfig) -> Result<Self> {
        let path = cfg
            .intrinsics_file
            .as_deref()
            .ok_or_else(|| CameraCalibrationError::File {
                path: "<none>".into(),
                message: "no intrinsics_file configured: run `swarmlab calibrate intrinsics` first"
                    .into(),
            })?;
        let i = Self::load_json(path)?;
        if i.image_size != cfg.resolution {
            return Err(CameraCalibrationError::File {
                path: path.display().to_string(),
                message: format!(
                    "intrinsics are for {:?} but the camera is configured for {:?}",
                    i.image_size, cfg.resolution
                ),
            });
        }
        Ok(i)
    }

    /// Reads intrinsics from JSON.
    pub fn load_json(path: &Path) -> Result<Self> {
        let err = |m: String| CameraCalibrationError::File {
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
    let first = images.first().ok_or(CameraCalibrationError::TooFewViews {
        found: 0,
        total: 0,
        needed: 3,
    })?;
    let s0 = first.size()?;
    for (index, im) in images.iter().enumerate() {
        let s = im.size()?;
        if s != s0 {
            return Err(CameraCalibrationError::ImageSize {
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
        return Err(CameraCalibrationError::TooFewViews {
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

    #[test]
    fn intrinsics_json_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("intrinsics.json");
        let i = ideal_intrinsics();
        i.save_json(&path).unwrap();
        assert_eq!(Intrinsics::load_json(&path).unwrap(), i);
        assert!(matches!(
            Intrinsics::load_json(&dir.path().join("none.json")),
            Err(CameraCalibrationError::File { .. })
        ));
        let mut cfg = crate::vision::config::VisionConfig::default();
        assert!(Intrinsics::for_config(&cfg).is_err());
        cfg.intrinsics_file = Some(path.clone());
        assert_eq!(Intrinsics::for_config(&cfg).unwrap(), i);
        cfg.resolution = [800, 600];
        let err = Intrinsics::for_config(&cfg).unwrap_err().to_string();
        assert!(err.contains("800"), "{err}");
    }
}
