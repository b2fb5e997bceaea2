//! Per-frame pipeline: frame -> marker detections -> robot poses, with timings, and the
//! annotated view (markers, ids, poses, arena outline) as JPEG bytes at a reduced rate.

use crate::vision::annotate::{self, ViewGeometry};
use crate::vision::calibrate::{ArenaCalibration, CameraCalibrationError, Intrinsics};
use crate::vision::capture::CameraFrame;
use crate::vision::config::VisionConfig;
use crate::vision::detect::{DetectError, Detector, MarkerDetection};
use crate::vision::pose::{MarkerPose, PoseEstimator};
use crate::vision::track::RoiTracker;
use opencv::core::Mat;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use thiserror::Error;

/// Pipeline errors.
#[derive(Debug, Error)]
pub enum PipelineError {
    /// OpenCV failed.
    #[error("OpenCV error: {0}")]
    OpenCv(#[from] opencv::Error),
    /// Detection failed.
    #[error(transparent)]
    Detect(#[from] DetectError),
    /// Calibration failed or was rejected.
    #[error(transparent)]
    Calibration(#[from] CameraCalibrationError),
    /// Frame size differs from the intrinsics' image size.
    #[error("frame is {got:?} but the intrinsics are for {expected:?}")]
    FrameSize {
        /// Frame (w, h).
        got: (i32, i32),
        /// Intrinsics (w, h).
        expected: (u32, u32),
    },
}

/// Per-frame timings, microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameTimings {
    /// ArUco detection.
    pub detect_us: u64,
    /// Undistortion + homography + parallax + offsets.
    pub pose_us: u64,
    /// Drawing + JPEG encoding (0 when not annotated).
    pub annotate_us: u64,
    /// Whole call.
    pub total_us: u64,
}

/// Output of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameOutput {
    /// Index of the frame in this pipeline, from 0.
    pub frame_index: u64,
    /// Known markers, raw pixel corners.
    pub detections: Vec<MarkerDetection>,
    /// Poses of the robots seen, arena metres / radians.
    pub poses: Vec<MarkerPose>,
    /// Configured robots not seen in this frame.
    pub missing_robots: Vec<u32>,
    /// Unknown marker ids seen (ignored).
    pub unknown_ids: usize,
    /// Whether the whole frame was searched (false: only the tracking regions; corner markers
    /// and unknown ids outside them are then not reported).
    pub full_frame: bool,
    /// Robot markers rejected by the size plausibility check.
    pub implausible: usize,
    /// Capture sequence number when processed via [`Pipeline::process_frame`].
    pub capture_seq: Option<u64>,
    /// Capture-to-poses latency, microseconds, when processed via [`Pipeline::process_frame`].
    pub latency_us: Option<u64>,
    /// Timings.
    pub timings: FrameTimings,
    /// Annotated view as JPEG (every `annotate_every` frames).
    #[serde(skip)]
    pub annotated_jpeg: Option<Vec<u8>>,
}

/// Frame -> poses, holding the detector, intrinsics and arena calibration.
#[derive(Debug)]
pub struct Pipeline {
    cfg: VisionConfig,
    intrinsics: Intrinsics,
    detector: Detector,
    estimator: PoseEstimator,
    tracker: RoiTracker,
    frames: u64,
}

fn tracker_for(cfg: &VisionConfig) -> RoiTracker {
    let ids = cfg.robots.iter().map(|r| r.marker_id).collect();
    RoiTracker::new(ids, cfg.tracking_roi_px, cfg.full_detect_every)
}

impl Pipeline {
    /// Pipeline from a known arena calibration.
    pub fn new(
        cfg: &VisionConfig,
        intrinsics: Intrinsics,
        arena: ArenaCalibration,
    ) -> Result<Self, PipelineError> {
        Ok(Self {
            cfg: cfg.clone(),
            intrinsics,
            detector: Detector::from_config(cfg)?,
            estimator: PoseEstimator::new(cfg, arena),
            tracker: tracker_for(cfg),
            frames: 0,
        })
    }

    /// Pipeline calibrated on `frame` (the four corner markers must be visible).
    pub fn calibrate(
        cfg: &VisionConfig,
        intrinsics: Intrinsics,
        frame: &Mat,
    ) -> Result<Self, PipelineError> {
        let mut detector = Detector::from_config(cfg)?;
        let arena = estimate_arena(cfg, &intrinsics, &mut detector, frame)?;
        Ok(Self {
            cfg: cfg.clone(),
            intrinsics,
            detector,
            estimator: PoseEstimator::new(cfg, arena),
            tracker: tracker_for(cfg),
            frames: 0,
        })
    }

    /// Re-estimates the arena homography on `frame` (on demand, e.g. after the camera moved).
    pub fn recalibrate(&mut self, frame: &Mat) -> Result<&ArenaCalibration, PipelineError> {
        let arena = estimate_arena(&self.cfg, &self.intrinsics, &mut self.detector, frame)?;
        self.estimator.set_arena(arena);
        Ok(self.estimator.arena())
    }

    /// The quality gate: intrinsics RMS and arena reprojection errors. A trial must not start
    /// when this fails.
    pub fn check_quality(&self) -> Result<(), CameraCalibrationError> {
        let gate = &self.cfg.quality_gate;
        if self.intrinsics.rms_px > gate.max_intrinsics_rms_px {
            return Err(CameraCalibrationError::QualityGate(format!(
                "intrinsics RMS {:.3} px > {:.3} px",
                self.intrinsics.rms_px, gate.max_intrinsics_rms_px
            )));
        }
        self.estimator.arena().check(gate)
    }

    /// The arena calibration in use.
    pub fn arena(&self) -> &ArenaCalibration {
        self.estimator.arena()
    }

    /// The detector (counters).
    pub fn detector(&self) -> &Detector {
        &self.detector
    }

    /// Mutable detector (parameter tuning).
    pub fn detector_mut(&mut self) -> &mut Detector {
        &mut self.detector
    }

    /// Processes one frame (8-bit gray or BGR, the intrinsics' size).
    pub fn process(&mut self, frame: &Mat) -> Result<FrameOutput, PipelineError> {
        let t0 = Instant::now();
        let [w, h] = self.intrinsics.image_size;
        if (frame.cols(), frame.rows()) != (w as i32, h as i32) {
            return Err(PipelineError::FrameSize {
                got: (frame.cols(), frame.rows()),
                expected: (w, h),
            });
        }
        let tracked = match self.tracker.plan() {
            Some(regions) => {
                let found = self.detector.detect_regions(frame, &regions)?;
                self.tracker.complete(&found.0).then_some(found)
            }
            None => None,
        };
        let full_frame = tracked.is_none();
        let (detections, unknown_ids) = match tracked {
            Some(found) => found,
            None => self.detector.detect(frame)?,
        };
        self.tracker.update(&detections, full_frame);
        let t1 = Instant::now();
        let robots: Vec<MarkerDetection> = detections
            .iter()
            .filter(|d| self.cfg.robot_for_marker(d.id).is_some())
            .copied()
            .collect();
        let und = self.intrinsics.undistort_detections(&robots)?;
        let (poses, implausible) = self.estimator.estimate(&und);
        let missing_robots = self
            .cfg
            .robots
            .iter()
            .filter(|r| !poses.iter().any(|p| p.robot_id == r.robot_id))
            .map(|r| r.robot_id)
            .collect();
        let t2 = Instant::now();
        let index = self.frames;
        self.frames += 1;
        let mut out = FrameOutput {
            frame_index: index,
            detections,
            poses,
            missing_robots,
            unknown_ids,
            full_frame,
            implausible,
            capture_seq: None,
            latency_us: None,
            timings: FrameTimings {
                detect_us: (t1 - t0).as_micros() as u64,
                pose_us: (t2 - t1).as_micros() as u64,
                ..Default::default()
            },
            annotated_jpeg: None,
        };
        let every = self.cfg.annotate_every as u64;
        if every > 0 && index.is_multiple_of(every) {
            out.annotated_jpeg = Some(self.annotate(frame, &out)?);
            out.timings.annotate_us = t2.elapsed().as_micros() as u64;
        }
        out.timings.total_us = t0.elapsed().as_micros() as u64;
        Ok(out)
    }

    /// Processes a captured frame, adding its sequence number and the capture-to-poses latency.
    pub fn process_frame(&mut self, frame: &CameraFrame) -> Result<FrameOutput, PipelineError> {
        let mut out = self.process(&frame.image)?;
        out.capture_seq = Some(frame.seq);
        out.latency_us = Some(frame.captured_at.elapsed().as_micros() as u64);
        Ok(out)
    }

    /// Raw pixel where an arena point at height `h` appears.
    pub fn arena_to_pixel(&self, p: [f64; 2], h: f64) -> [f64; 2] {
        annotate::arena_to_pixel(self.estimator.arena(), &self.intrinsics, p, h)
    }

    /// What the annotated view needs to draw on this pipeline's frames.
    pub fn view_geometry(&self) -> ViewGeometry {
        ViewGeometry {
            cfg: self.cfg.clone(),
            intrinsics: self.intrinsics.clone(),
            arena: self.estimator.arena().clone(),
        }
    }

    /// Draws markers, ids, poses and the arena outline on a half-size colour copy of `frame`
    /// and encodes it as JPEG.
    pub fn annotate(&self, frame: &Mat, out: &FrameOutput) -> Result<Vec<u8>, PipelineError> {
        let img =
            self.view_geometry()
                .draw(frame, frame.cols() / 2, &out.detections, &out.poses)?;
        Ok(annotate::encode_jpeg(&img, self.cfg.jpeg_quality)?)
    }
}

fn estimate_arena(
    cfg: &VisionConfig,
    intrinsics: &Intrinsics,
    detector: &mut Detector,
    frame: &Mat,
) -> Result<ArenaCalibration, PipelineError> {
    let (dets, _) = detector.detect(frame)?;
    let corners: Vec<MarkerDetection> = dets
        .into_iter()
        .filter(|d| cfg.corner_for_marker(d.id).is_some())
        .collect();
    let und = intrinsics.undistort_detections(&corners)?;
    Ok(ArenaCalibration::estimate(cfg, intrinsics, &und)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::synthetic::{RenderOptions, Renderer, RobotTruth, SyntheticCamera};
    use opencv::core::{self, Scalar};

    #[test]
    fn end_to_end_on_a_small_frame_with_annotation() {
        let cam = SyntheticCamera {
            width: 800,
            height: 600,
            focal_px: 310.0,
            ..Default::default()
        };
        // Half resolution: markers twice as large to keep the same pixel size.
        let mut cfg = VisionConfig {
            marker_size_m: 0.1,
            corner_marker_size_m: 0.14,
            annotate_every: 2,
            ..Default::default()
        };
        for c in &mut cfg.corners {
            c.position_m = c.position_m.map(|v| if v < 1.0 { 0.07 } else { 1.93 });
        }
        let mut r = Renderer::new(cam.clone(), &cfg.dictionary, 1).unwrap();
        let truth = [RobotTruth {
            robot_id: 2,
            x_m: 1.3,
            y_m: 0.6,
            heading_rad: 1.0,
        }];
        let frame = r
            .render_arena(&cfg, &truth, &RenderOptions::default())
            .unwrap();
        let mut p = Pipeline::calibrate(&cfg, cam.intrinsics(), &frame).unwrap();
        p.check_quality().unwrap();
        let out = p.process(&frame).unwrap();
        assert_eq!(out.poses.len(), 1);
        let pose = out.poses[0];
        assert_eq!(pose.robot_id, 2);
        assert!((pose.x_m - 1.3).hypot(pose.y_m - 0.6) < 0.01, "{pose:?}");
        assert_eq!(out.missing_robots, vec![0, 1, 3]);
        let jpeg = out.annotated_jpeg.expect("frame 0 is annotated");
        if let Ok(path) = std::env::var("SWARMLAB_VISION_DUMP") {
            std::fs::write(path, &jpeg).unwrap();
        }
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
        assert!(p.process(&frame).unwrap().annotated_jpeg.is_none());
        let small =
            Mat::new_rows_cols_with_default(10, 10, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        assert!(matches!(
            p.process(&small),
            Err(PipelineError::FrameSize { .. })
        ));
    }
}
