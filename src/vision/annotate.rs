//! The annotated camera view: a frame downscaled first, then the arena outline (from the
//! calibration), the detected markers with their ids and the robots' poses (dot, heading
//! arrow, label) drawn on it, and JPEG encoding. [`ViewGeometry`] holds what the drawing
//! needs, so it can run on a thread of its own, away from the pipeline.

use opencv::core::{Mat, Point, Point2f, Scalar, Size, Vector};
use opencv::prelude::*;
use opencv::{aruco, imgcodecs, imgproc};

use crate::vision::calibrate::{ArenaCalibration, Intrinsics};
use crate::vision::config::VisionConfig;
use crate::vision::detect::MarkerDetection;
use crate::vision::pose::MarkerPose;

/// Colour of the arena outline (BGR).
pub const OUTLINE_BGR: [f64; 3] = [255.0, 200.0, 0.0];

/// Image geometry of the arena: configuration, intrinsics and arena calibration.
#[derive(Debug, Clone)]
pub struct ViewGeometry {
    pub cfg: VisionConfig,
    pub intrinsics: Intrinsics,
    pub arena: ArenaCalibration,
}

/// Arena size spanned by the corner markers' outer edges (normally 2 m x 2 m).
fn arena_extent(cfg: &VisionConfig) -> (f64, f64) {
    let h = cfg.corner_marker_size_m / 2.0;
    let xs = cfg.corners.iter().map(|c| c.position_m[0]);
    let ys = cfg.corners.iter().map(|c| c.position_m[1]);
    let (x0, x1) = xs.fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x), b.max(x)));
    let (y0, y1) = ys.fold((f64::MAX, f64::MIN), |(a, b), y| (a.min(y), b.max(y)));
    (x1 - x0 + 2.0 * h, y1 - y0 + 2.0 * h)
}

fn bgr(c: [f64; 3]) -> Scalar {
    Scalar::new(c[0], c[1], c[2], 0.0)
}

/// Raw pixel where an arena point at height `h` appears (parallax, homography, lens).
pub fn arena_to_pixel(
    arena: &ArenaCalibration,
    intrinsics: &Intrinsics,
    p: [f64; 2],
    h: f64,
) -> [f64; 2] {
    let k = arena.camera_height_m / (arena.camera_height_m - h);
    let c = arena.nadir_m;
    let floor = [c[0] + (p[0] - c[0]) * k, c[1] + (p[1] - c[1]) * k];
    intrinsics.distort(arena.floor_to_image(floor))
}

impl ViewGeometry {
    /// Raw pixel where an arena point at height `h` appears.
    pub fn arena_to_pixel(&self, p: [f64; 2], h: f64) -> [f64; 2] {
        arena_to_pixel(&self.arena, &self.intrinsics, p, h)
    }

    /// A colour copy of `frame` scaled to `width` pixels (never up) with markers, ids, poses
    /// and the arena outline drawn on it.
    pub fn draw(
        &self,
        frame: &Mat,
        width: i32,
        detections: &[MarkerDetection],
        poses: &[MarkerPose],
    ) -> opencv::Result<Mat> {
        let width = width.clamp(1, frame.cols().max(1));
        let scale = f64::from(width) / f64::from(frame.cols().max(1));
        let height = ((f64::from(frame.rows()) * scale).round() as i32).max(1);
        let mut small = Mat::default();
        imgproc::resize(
            frame,
            &mut small,
            Size::new(width, height),
            0.0,
            0.0,
            imgproc::INTER_AREA,
        )?;
        let mut img = Mat::default();
        if small.channels() == 1 {
            imgproc::cvt_color_def(&small, &mut img, imgproc::COLOR_GRAY2BGR)?;
        } else {
            img = small;
        }
        let pt =
            |p: [f64; 2]| Point::new((p[0] * scale).round() as i32, (p[1] * scale).round() as i32);
        let thick = |px: f64| ((px * scale).round() as i32).max(2);
        // Arena outline (curved by the lens): the square sampled along each edge.
        let (w, hgt) = arena_extent(&self.cfg);
        let mut outline = Vector::<Point>::new();
        for i in 0..4 * 20 {
            let (e, s) = (i / 20, (i % 20) as f64 / 20.0);
            let p = match e {
                0 => [s * w, 0.0],
                1 => [w, s * hgt],
                2 => [w * (1.0 - s), hgt],
                _ => [0.0, hgt * (1.0 - s)],
            };
            outline.push(pt(self.arena_to_pixel(p, 0.0)));
        }
        let mut polys = Vector::<Vector<Point>>::new();
        polys.push(outline);
        imgproc::polylines(
            &mut img,
            &polys,
            true,
            bgr(OUTLINE_BGR),
            thick(4.0),
            imgproc::LINE_AA,
            0,
        )?;
        // Detected markers with ids.
        let corners: Vector<Vector<Point2f>> = detections
            .iter()
            .map(|d| {
                d.corners
                    .iter()
                    .map(|c| Point2f::new((c[0] * scale) as f32, (c[1] * scale) as f32))
                    .collect()
            })
            .collect();
        let ids: Vector<i32> = detections.iter().map(|d| d.id).collect();
        if !ids.is_empty() {
            aruco::draw_detected_markers(&mut img, &corners, &ids, bgr([0.0, 255.0, 0.0]))?;
        }
        // Poses: centre dot, heading arrow, label.
        let red = bgr([0.0, 0.0, 255.0]);
        for p in poses {
            let h = self
                .cfg
                .robot_for_marker(p.marker_id)
                .map_or(0.0, |r| r.height_m);
            let c = self.arena_to_pixel([p.x_m, p.y_m], h);
            let tip = self.arena_to_pixel(
                [
                    p.x_m + 0.06 * p.heading_rad.cos(),
                    p.y_m + 0.06 * p.heading_rad.sin(),
                ],
                h,
            );
            imgproc::circle(&mut img, pt(c), thick(10.0), red, -1, imgproc::LINE_AA, 0)?;
            imgproc::arrowed_line(
                &mut img,
                pt(c),
                pt(tip),
                red,
                thick(4.0),
                imgproc::LINE_AA,
                0,
                0.3,
            )?;
            let label = format!(
                "R{} ({:.3}, {:.3}) {:.1}deg",
                p.robot_id,
                p.x_m,
                p.y_m,
                p.heading_rad.to_degrees()
            );
            imgproc::put_text(
                &mut img,
                &label,
                pt([c[0] + 24.0, c[1] - 24.0]),
                imgproc::FONT_HERSHEY_SIMPLEX,
                (1.4 * scale).max(0.3),
                red,
                thick(4.0),
                imgproc::LINE_AA,
                false,
            )?;
        }
        Ok(img)
    }
}

/// JPEG bytes of `img` at `quality` (0-100).
pub fn encode_jpeg(img: &Mat, quality: i32) -> opencv::Result<Vec<u8>> {
    let mut buf = Vector::<u8>::new();
    let params: Vector<i32> = [imgcodecs::IMWRITE_JPEG_QUALITY, quality.clamp(0, 100)]
        .into_iter()
        .collect();
    imgcodecs::imencode(".jpg", img, &mut buf, &params)?;
    Ok(buf.to_vec())
}
