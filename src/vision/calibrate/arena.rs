//! Arena map: floor homography from the four corner markers, camera nadir, parallax correction
//! for the marker height, reprojection report in pixels and millimetres, quality gate.

use super::{CameraCalibrationError, Intrinsics, Result};
use crate::vision::config::{QualityGate, VisionConfig};
use crate::vision::detect::MarkerDetection;
use nalgebra::{Matrix3, Vector3};
use opencv::calib3d;
use opencv::core::{self, Point2f, Vector};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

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
            return Err(CameraCalibrationError::QualityGate(format!(
                "homography reprojection RMS {:.3} px > {:.3} px",
                self.rms_px, gate.max_reprojection_px
            )));
        }
        if self.rms_mm > gate.max_reprojection_mm {
            return Err(CameraCalibrationError::QualityGate(format!(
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
            return Err(CameraCalibrationError::MissingCornerMarkers(missing));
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
            return Err(CameraCalibrationError::Homography);
        }
        let mut hm = [[0.0; 3]; 3];
        for (r, row) in hm.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = *h.at_2d::<f64>(r as i32, c as i32)?;
            }
        }
        let h_na = to_na(&hm);
        let inv = h_na
            .try_inverse()
            .ok_or(CameraCalibrationError::Homography)?;
        let centre = camera_centre_from_homography(&intrinsics.k(), &inv)
            .ok_or(CameraCalibrationError::Homography)?;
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
            matches!(err, CameraCalibrationError::MissingCornerMarkers(ref v) if v == &vec![43]),
            "{err}"
        );
        let mut dets = corner_detections(&cfg);
        dets[0].corners[0][0] += 6.0;
        let cal = ArenaCalibration::estimate(&cfg, &ideal_intrinsics(), &dets).unwrap();
        assert!(matches!(
            cal.check(&cfg.quality_gate),
            Err(CameraCalibrationError::QualityGate(_))
        ));
    }

    #[test]
    fn configured_nadir_overrides_the_estimate() {
        let cfg = VisionConfig {
            camera_nadir_m: Some([1.0, 1.0]),
            ..Default::default()
        };
        let cal = ArenaCalibration::estimate(&cfg, &ideal_intrinsics(), &corner_detections(&cfg))
            .unwrap();
        assert_eq!(cal.nadir_m, [1.0, 1.0]);
        // The estimate is still reported through the camera height.
        assert!((cal.estimated_camera_height_m - 1.0).abs() < 1e-4);
    }
}
