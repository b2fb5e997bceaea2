//! Robot poses in arena coordinates from undistorted marker corners.
//!
//! Each corner goes through the floor homography and the parallax correction for the marker
//! height, the centre is the mean of the four metric corners, the heading the direction of the
//! marker's +x axis (top-left -> top-right edge), and the configured marker-to-robot offset is
//! applied in the marker frame.

use crate::vision::calibrate::ArenaCalibration;
use crate::vision::config::{RobotMarker, VisionConfig};
use crate::vision::detect::MarkerDetection;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A robot's pose in the arena.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkerPose {
    /// Robot id from the configuration.
    pub robot_id: u32,
    /// Marker id it was seen by.
    pub marker_id: i32,
    /// Robot centre x, arena metres.
    pub x_m: f64,
    /// Robot centre y, arena metres.
    pub y_m: f64,
    /// Heading, radians counter-clockwise from +x, in (-pi, pi].
    pub heading_rad: f64,
    /// Marker centre in the arena, metres (before the offset).
    pub marker_centre_m: [f64; 2],
    /// Marker side measured in the arena, metres (a plausibility check).
    pub marker_side_m: f64,
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a <= -PI {
        a += 2.0 * PI;
    } else if a > PI {
        a -= 2.0 * PI;
    }
    a
}

/// Converts undistorted marker detections into robot poses.
#[derive(Debug, Clone)]
pub struct PoseEstimator {
    robots: Vec<RobotMarker>,
    arena: ArenaCalibration,
    marker_size_m: f64,
    max_size_error: f64,
}

impl PoseEstimator {
    /// Estimator for the configured robots and an arena calibration.
    pub fn new(cfg: &VisionConfig, arena: ArenaCalibration) -> Self {
        Self {
            robots: cfg.robots.clone(),
            arena,
            marker_size_m: cfg.marker_size_m,
            max_size_error: cfg.max_marker_size_error,
        }
    }

    /// The arena calibration in use.
    pub fn arena(&self) -> &ArenaCalibration {
        &self.arena
    }

    /// Replaces the arena calibration (after re-estimation).
    pub fn set_arena(&mut self, arena: ArenaCalibration) {
        self.arena = arena;
    }

    /// Pose of `robot` from the marker's undistorted corners (pixels).
    pub fn pose_from_corners(&self, robot: &RobotMarker, corners: &[[f64; 2]; 4]) -> MarkerPose {
        let c = corners.map(|p| self.arena.image_to_arena(p, robot.height_m));
        let centre = [
            (c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0,
            (c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0,
        ];
        // Marker +x from the two horizontal edges, marker +y (rotated by -90 deg) from the two
        // vertical edges.
        let xe = [
            c[1][0] - c[0][0] + c[2][0] - c[3][0],
            c[1][1] - c[0][1] + c[2][1] - c[3][1],
        ];
        let ye = [
            c[0][0] - c[3][0] + c[1][0] - c[2][0],
            c[0][1] - c[3][1] + c[1][1] - c[2][1],
        ];
        let dir = [xe[0] + ye[1], xe[1] - ye[0]];
        let marker_heading = dir[1].atan2(dir[0]);
        let side = (xe[0].hypot(xe[1]) + ye[0].hypot(ye[1])) / 4.0;
        let (s, co) = marker_heading.sin_cos();
        let [ox, oy] = robot.offset_m;
        MarkerPose {
            robot_id: robot.robot_id,
            marker_id: robot.marker_id,
            x_m: centre[0] + co * ox - s * oy,
            y_m: centre[1] + s * ox + co * oy,
            heading_rad: wrap_angle(marker_heading + robot.heading_offset_deg.to_radians()),
            marker_centre_m: centre,
            marker_side_m: side,
        }
    }

    /// Whether the marker's measured side matches the configured size (a wrong height, a
    /// misdetection or a marker on the floor shows up as a size error).
    pub fn is_plausible(&self, pose: &MarkerPose) -> bool {
        ((pose.marker_side_m - self.marker_size_m) / self.marker_size_m).abs()
            <= self.max_size_error
    }

    /// Poses of all configured robots among `undistorted` detections (others are skipped),
    /// in detection order, and the number rejected as implausible (size check).
    pub fn estimate(&self, undistorted: &[MarkerDetection]) -> (Vec<MarkerPose>, usize) {
        let all: Vec<MarkerPose> = undistorted
            .iter()
            .filter_map(|d| {
                let r = self.robots.iter().find(|r| r.marker_id == d.id)?;
                Some(self.pose_from_corners(r, &d.corners))
            })
            .collect();
        let n = all.len();
        let good: Vec<MarkerPose> = all.into_iter().filter(|p| self.is_plausible(p)).collect();
        let rejected = n - good.len();
        (good, rejected)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::calibrate::{marker_corners_arena, ReprojectionReport};

    /// Straight-down camera over (1, 1) at 1 m, f = 500 px: arena (x, y, z) -> pixel.
    fn project(p: [f64; 2], z: f64) -> [f64; 2] {
        [
            800.0 + 500.0 * (p[0] - 1.0) / (1.0 - z),
            600.0 - 500.0 * (p[1] - 1.0) / (1.0 - z),
        ]
    }

    fn arena() -> ArenaCalibration {
        let f = 500.0;
        ArenaCalibration {
            image_to_arena: [
                [1.0 / f, 0.0, 1.0 - 800.0 / f],
                [0.0, -1.0 / f, 1.0 + 600.0 / f],
                [0.0, 0.0, 1.0],
            ],
            arena_to_image: [[f, 0.0, 800.0 - f], [0.0, -f, 600.0 + f], [0.0, 0.0, 1.0]],
            camera_height_m: 1.0,
            nadir_m: [1.0, 1.0],
            estimated_camera_height_m: 1.0,
            report: ReprojectionReport {
                rms_px: 0.0,
                max_px: 0.0,
                rms_mm: 0.0,
                max_mm: 0.0,
                per_marker: vec![],
            },
        }
    }

    #[test]
    fn pose_with_parallax_heading_and_offset() {
        let mut cfg = VisionConfig::default();
        cfg.robots[2].offset_m = [0.02, -0.01];
        cfg.robots[2].heading_offset_deg = 90.0;
        let est = PoseEstimator::new(&cfg, arena());
        for (i, &(x, y, th)) in [(0.4, 1.5, 0.3), (1.6, 0.3, -2.8), (1.2, 1.1, 3.1)]
            .iter()
            .enumerate()
        {
            let r = &cfg.robots[i];
            let corners = marker_corners_arena([x, y], 0.05, th).map(|p| project(p, r.height_m));
            let d = MarkerDetection {
                id: r.marker_id,
                corners,
            };
            let (p, rejected) = est.estimate(&[d, MarkerDetection { id: 40, corners }]);
            assert_eq!((p.len(), rejected), (1, 0));
            let p = p[0];
            let (s, c) = th.sin_cos();
            let (ox, oy) = (r.offset_m[0], r.offset_m[1]);
            let want = [x + c * ox - s * oy, y + s * ox + c * oy];
            assert!(
                (p.x_m - want[0]).abs() < 1e-9 && (p.y_m - want[1]).abs() < 1e-9,
                "{p:?}"
            );
            let dh = wrap_angle(p.heading_rad - th - r.heading_offset_deg.to_radians());
            assert!(dh.abs() < 1e-9, "{p:?}");
            assert!((p.marker_side_m - 0.05).abs() < 1e-9);
            assert_eq!(p.robot_id, r.robot_id);
        }
    }

    #[test]
    fn implausible_marker_size_is_rejected() {
        let cfg = VisionConfig::default();
        let est = PoseEstimator::new(&cfg, arena());
        // A 5 cm marker seen as if it were 10 cm tall... on the floor: 10 % smaller, accepted;
        // a 7 cm square is not a 5 cm marker.
        let r = &cfg.robots[0];
        let floor = marker_corners_arena([0.5, 0.5], 0.05, 0.0).map(|p| project(p, 0.0));
        let (p, rejected) = est.estimate(&[MarkerDetection {
            id: r.marker_id,
            corners: floor,
        }]);
        assert_eq!((p.len(), rejected), (1, 0));
        let big = marker_corners_arena([0.5, 0.5], 0.07, 0.0).map(|p| project(p, r.height_m));
        let (p, rejected) = est.estimate(&[MarkerDetection {
            id: r.marker_id,
            corners: big,
        }]);
        assert_eq!((p.len(), rejected), (0, 1));
    }

    #[test]
    fn wrap() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.5 - 4.0 * PI) - 0.5).abs() < 1e-12);
    }
}
