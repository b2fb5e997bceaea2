//! ArUco marker detection with a configurable dictionary and subpixel corner refinement.
//!
//! [`Detector::detect`] takes a frame (8-bit gray or BGR) and returns the markers whose ids are
//! known (robots and corner markers), with corners in raw image pixels; other ids are ignored and
//! counted in [`DetectStats::unknown_ids`].

use crate::vision::config::{dictionary_id, DetectorTuning, VisionConfig, VisionConfigError};
use opencv::core::{self, Mat, Point2f, Ptr, Rect, ToInputArray, Vector};
use opencv::prelude::*;
use opencv::{aruco, imgproc};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use thiserror::Error;

/// Detection errors.
#[derive(Debug, Error)]
pub enum DetectError {
    /// OpenCV failed.
    #[error("OpenCV error: {0}")]
    OpenCv(#[from] opencv::Error),
    /// Bad configuration.
    #[error(transparent)]
    Config(#[from] VisionConfigError),
    /// The frame cannot be used.
    #[error("frame is empty or not 8-bit gray/BGR (type {0})")]
    BadFrame(i32),
}

/// One detected marker.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkerDetection {
    /// ArUco id.
    pub id: i32,
    /// Corners in pixels (x right, y down), in the marker's order: top-left, top-right,
    /// bottom-right, bottom-left of the marker image.
    pub corners: [[f64; 2]; 4],
}

impl MarkerDetection {
    /// Mean of the four corners, pixels.
    pub fn centre(&self) -> [f64; 2] {
        let s = self
            .corners
            .iter()
            .fold([0.0, 0.0], |a, c| [a[0] + c[0], a[1] + c[1]]);
        [s[0] / 4.0, s[1] / 4.0]
    }
}

/// Running detection counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DetectStats {
    /// Frames processed.
    pub frames: u64,
    /// Known markers detected.
    pub markers: u64,
    /// Detected markers with ids not in the configuration (ignored).
    pub unknown_ids: u64,
}

/// ArUco detector for a dictionary and a set of known ids.
pub struct Detector {
    dictionary: Ptr<aruco::Dictionary>,
    params: Ptr<aruco::DetectorParameters>,
    region_params: Ptr<aruco::DetectorParameters>,
    tuning: DetectorTuning,
    known: HashSet<i32>,
    stats: DetectStats,
    gray: Mat,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("known", &self.known)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Detector {
    /// Detector for dictionary `name` (e.g. "4x4_50") accepting only `known_ids`, with the
    /// default tuning.
    pub fn new(name: &str, known_ids: impl IntoIterator<Item = i32>) -> Result<Self, DetectError> {
        Self::with_tuning(name, known_ids, &DetectorTuning::default())
    }

    /// Detector with explicit tuning.
    pub fn with_tuning(
        name: &str,
        known_ids: impl IntoIterator<Item = i32>,
        tuning: &DetectorTuning,
    ) -> Result<Self, DetectError> {
        let (id, _) = dictionary_id(name)?;
        let dictionary = aruco::get_predefined_dictionary_i32(id)?;
        let params = make_params(tuning)?;
        let region_params = make_params(tuning)?;
        Ok(Self {
            dictionary,
            params,
            region_params,
            tuning: tuning.clone(),
            known: known_ids.into_iter().collect(),
            stats: DetectStats::default(),
            gray: Mat::default(),
        })
    }

    /// Detector for the configured dictionary, robots and corner markers.
    pub fn from_config(cfg: &VisionConfig) -> Result<Self, DetectError> {
        let ids = cfg
            .robots
            .iter()
            .map(|r| r.marker_id)
            .chain(cfg.corners.iter().map(|c| c.marker_id));
        Self::with_tuning(&cfg.dictionary, ids, &cfg.detector)
    }

    /// Mutable access to OpenCV's detector parameters for tuning.
    pub fn params_mut(&mut self) -> &mut Ptr<aruco::DetectorParameters> {
        &mut self.params
    }

    /// Counters since construction.
    pub fn stats(&self) -> DetectStats {
        self.stats
    }

    /// The OpenCV dictionary.
    pub fn dictionary(&self) -> &Ptr<aruco::Dictionary> {
        &self.dictionary
    }

    /// Runs OpenCV on `input`, shifting corners by `offset`; appends known markers to `out`.
    fn run(
        dictionary: &Ptr<aruco::Dictionary>,
        params: &Ptr<aruco::DetectorParameters>,
        known: &HashSet<i32>,
        input: &impl ToInputArray,
        offset: (f64, f64),
        out: &mut Vec<MarkerDetection>,
    ) -> Result<usize, DetectError> {
        let mut corners = Vector::<Vector<Point2f>>::new();
        let mut ids = Vector::<i32>::new();
        let mut rejected = Vector::<Vector<Point2f>>::new();
        aruco::detect_markers(
            input,
            dictionary,
            &mut corners,
            &mut ids,
            params,
            &mut rejected,
        )?;
        let mut unknown = 0;
        for (id, c) in ids.iter().zip(corners.iter()) {
            if !known.contains(&id) || c.len() != 4 {
                unknown += 1;
                continue;
            }
            if out.iter().any(|d| d.id == id) {
                continue; // Seen in an overlapping region already.
            }
            let p = |i: usize| -> Result<[f64; 2], DetectError> {
                let q = c.get(i)?;
                Ok([q.x as f64 + offset.0, q.y as f64 + offset.1])
            };
            out.push(MarkerDetection {
                id,
                corners: [p(0)?, p(1)?, p(2)?, p(3)?],
            });
        }
        Ok(unknown)
    }

    fn count(&mut self, out: &mut [MarkerDetection], unknown: usize) {
        out.sort_by_key(|d| d.id);
        self.stats.frames += 1;
        self.stats.markers += out.len() as u64;
        self.stats.unknown_ids += unknown as u64;
    }

    /// Detects known markers in an 8-bit gray or BGR frame. Returns them sorted by id, and
    /// the number of unknown ids seen in this frame.
    pub fn detect(&mut self, frame: &Mat) -> Result<(Vec<MarkerDetection>, usize), DetectError> {
        let mut out = Vec::new();
        let input = if to_gray(frame, &mut self.gray)? {
            &self.gray
        } else {
            frame
        };
        let unknown = Self::run(
            &self.dictionary,
            &self.params,
            &self.known,
            input,
            (0.0, 0.0),
            &mut out,
        )?;
        self.count(&mut out, unknown);
        Ok((out, unknown))
    }

    /// Detects known markers inside `regions` of the frame only (tracking mode): corners are in
    /// full-frame pixels, the perimeter limits are those of a full-frame detection, and markers
    /// outside the regions (including unknown ids) are not seen.
    pub fn detect_regions(
        &mut self,
        frame: &Mat,
        regions: &[Rect],
    ) -> Result<(Vec<MarkerDetection>, usize), DetectError> {
        let gray = if to_gray(frame, &mut self.gray)? {
            &self.gray
        } else {
            frame
        };
        let frame_side = gray.cols().max(gray.rows()) as f64;
        let bounds = Rect::new(0, 0, gray.cols(), gray.rows());
        let mut out = Vec::new();
        let mut unknown = 0;
        for r in regions {
            let r = *r & bounds;
            if r.width < 8 || r.height < 8 {
                continue;
            }
            let scale = frame_side / r.width.max(r.height) as f64;
            self.region_params
                .set_min_marker_perimeter_rate(self.tuning.min_perimeter_rate * scale);
            self.region_params
                .set_max_marker_perimeter_rate((self.tuning.max_perimeter_rate * scale).min(4.0));
            let roi = Mat::roi(gray, r)?;
            let offset = (r.x as f64, r.y as f64);
            unknown += Self::run(
                &self.dictionary,
                &self.region_params,
                &self.known,
                &roi,
                offset,
                &mut out,
            )?;
        }
        self.count(&mut out, unknown);
        Ok((out, unknown))
    }
}

/// Checks the frame; converts colour frames into `buf` (returns true) or leaves gray ones.
fn to_gray(frame: &Mat, buf: &mut Mat) -> Result<bool, DetectError> {
    if frame.empty() || frame.depth() != core::CV_8U || !matches!(frame.channels(), 1 | 3 | 4) {
        return Err(DetectError::BadFrame(frame.typ()));
    }
    match frame.channels() {
        1 => Ok(false),
        3 => {
            imgproc::cvt_color_def(frame, buf, imgproc::COLOR_BGR2GRAY)?;
            Ok(true)
        }
        _ => {
            imgproc::cvt_color_def(frame, buf, imgproc::COLOR_BGRA2GRAY)?;
            Ok(true)
        }
    }
}

/// OpenCV detector parameters for a tuning.
fn make_params(tuning: &DetectorTuning) -> Result<Ptr<aruco::DetectorParameters>, DetectError> {
    let mut params = aruco::DetectorParameters::create()?;
    params.set_adaptive_thresh_win_size_min(tuning.adaptive_thresh_win_min);
    params.set_adaptive_thresh_win_size_max(tuning.adaptive_thresh_win_max);
    params.set_adaptive_thresh_win_size_step(tuning.adaptive_thresh_win_step);
    params.set_min_marker_perimeter_rate(tuning.min_perimeter_rate);
    params.set_max_marker_perimeter_rate(tuning.max_perimeter_rate);
    params.set_perspective_remove_pixel_per_cell(tuning.bits_px_per_cell);
    params.set_error_correction_rate(tuning.error_correction_rate);
    params.set_corner_refinement_method(aruco::CORNER_REFINE_SUBPIX);
    // The refinement window must stay inside the black border and the quiet zone: a larger
    // window reaches the inner bits of ~30 px markers and biases corners by pixels.
    params.set_corner_refinement_win_size(tuning.refine_win_px);
    params.set_corner_refinement_max_iterations(50);
    params.set_corner_refinement_min_accuracy(0.01);
    Ok(params)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Rect, Scalar, CV_8UC1};

    fn marker_image(det: &Detector, id: i32, px: i32) -> Mat {
        let mut m = Mat::default();
        aruco::draw_marker(det.dictionary(), id, px, &mut m, 1).unwrap();
        m
    }

    #[test]
    fn detects_known_and_counts_unknown() {
        // Large markers in a small image: widen the perimeter window and threshold scales.
        let tuning = DetectorTuning {
            adaptive_thresh_win_min: 3,
            adaptive_thresh_win_max: 23,
            max_perimeter_rate: 4.0,
            ..Default::default()
        };
        let mut det = Detector::with_tuning("4x4_50", [3, 7], &tuning).unwrap();
        let mut img =
            Mat::new_rows_cols_with_default(400, 600, CV_8UC1, Scalar::all(255.0)).unwrap();
        for (i, id) in [3, 7, 9].into_iter().enumerate() {
            let m = marker_image(&det, id, 120);
            let mut roi =
                Mat::roi_mut(&mut img, Rect::new(40 + 180 * i as i32, 140, 120, 120)).unwrap();
            m.copy_to(&mut roi).unwrap();
        }
        let (found, unknown) = det.detect(&img).unwrap();
        assert_eq!(found.iter().map(|d| d.id).collect::<Vec<_>>(), vec![3, 7]);
        assert_eq!(unknown, 1);
        assert_eq!(det.stats().unknown_ids, 1);
        // Top-left corner of marker 3 at pixel edge (40, 140), i.e. centre coords (39.5, 139.5).
        let c = found[0].corners[0];
        assert!(
            (c[0] - 39.5).abs() < 0.6 && (c[1] - 139.5).abs() < 0.6,
            "{c:?}"
        );
        let centre = found[0].centre();
        assert!(
            (centre[0] - 99.5).abs() < 0.3 && (centre[1] - 199.5).abs() < 0.3,
            "{centre:?}"
        );
    }

    #[test]
    fn bad_frames_and_dictionaries() {
        assert!(matches!(
            Detector::new("3x3_9", [0]),
            Err(DetectError::Config(_))
        ));
        let mut det = Detector::new("4x4_50", [0]).unwrap();
        assert!(matches!(
            det.detect(&Mat::default()),
            Err(DetectError::BadFrame(_))
        ));
    }
}
