//! Scene description for the renderer: markers, robot truth poses, calibration boards.

use super::{Result, SyntheticError};
use crate::vision::config::VisionConfig;
use opencv::core::{Mat, Rect, Scalar, CV_8UC1};
use opencv::imgproc;
use serde::{Deserialize, Serialize};

/// A marker in the scene: centre, heading of its +x axis, height of its plane, side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SceneMarker {
    /// ArUco id.
    pub id: i32,
    /// Centre, arena metres.
    pub centre_m: [f64; 2],
    /// Heading, radians.
    pub heading_rad: f64,
    /// Height above the floor, metres.
    pub height_m: f64,
    /// Side of the black square, metres.
    pub size_m: f64,
}

/// A robot's true pose for rendering.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotTruth {
    /// Robot id (must be configured).
    pub robot_id: u32,
    /// Robot centre x, arena metres.
    pub x_m: f64,
    /// Robot centre y, arena metres.
    pub y_m: f64,
    /// Robot heading, radians.
    pub heading_rad: f64,
}

/// Corner markers plus one marker per robot (inverting the configured offsets).
pub fn scene_markers(cfg: &VisionConfig, robots: &[RobotTruth]) -> Result<Vec<SceneMarker>> {
    let mut out: Vec<SceneMarker> = cfg
        .corners
        .iter()
        .map(|c| SceneMarker {
            id: c.marker_id,
            centre_m: c.position_m,
            heading_rad: 0.0,
            height_m: 0.0,
            size_m: cfg.corner_marker_size_m,
        })
        .collect();
    for r in robots {
        let m = cfg
            .robots
            .iter()
            .find(|m| m.robot_id == r.robot_id)
            .ok_or(SyntheticError::UnknownRobot(r.robot_id))?;
        let th = r.heading_rad - m.heading_offset_deg.to_radians();
        let (s, c) = th.sin_cos();
        let [ox, oy] = m.offset_m;
        out.push(SceneMarker {
            id: m.marker_id,
            centre_m: [r.x_m - (c * ox - s * oy), r.y_m - (s * ox + c * oy)],
            heading_rad: th,
            height_m: m.height_m,
            size_m: cfg.marker_size_m,
        });
    }
    Ok(out)
}

/// A chessboard bitmap with `inner` = (columns, rows) inner corners, `square_px` per square and
/// a one-square white margin. The first inner corner is at bitmap edge coordinates
/// (2 * square_px, 2 * square_px).
pub fn chessboard_image(inner: (i32, i32), square_px: i32) -> Result<Mat> {
    let (sx, sy) = (inner.0 + 1, inner.1 + 1);
    let mut m = Mat::new_rows_cols_with_default(
        (sy + 2) * square_px,
        (sx + 2) * square_px,
        CV_8UC1,
        Scalar::all(255.0),
    )?;
    for r in 0..sy {
        for c in 0..sx {
            if (r + c) % 2 == 0 {
                let rect = Rect::new(
                    (c + 1) * square_px,
                    (r + 1) * square_px,
                    square_px,
                    square_px,
                );
                imgproc::rectangle(&mut m, rect, Scalar::all(0.0), -1, imgproc::LINE_8, 0)?;
            }
        }
    }
    Ok(m)
}
