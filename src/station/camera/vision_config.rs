//! Configuration of the vision camera source (feature `vision`): the station's
//! [`VisionConfig`] (robot markers from the robot list, corner markers from the arena, the
//! capture source), the synthetic camera above the arena, and the mapping of vision poses
//! (corner-origin arena) to station detections (centred arena).

use super::Detection;
use crate::config::{CameraSource, Config};
use crate::station::LifecycleError;
use crate::vision::pose::wrap_angle;
use crate::vision::{
    CaptureSource, CornerMarker, MarkerPose, RobotMarker, SyntheticCamera, VisionConfig,
};

/// Errors of the vision camera source.
#[derive(Debug, thiserror::Error)]
pub enum VisionSourceError {
    #[error("camera.vision_config {path}: {reason}")]
    ConfigFile { path: String, reason: String },
    #[error("vision configuration: {0}")]
    Config(String),
    #[error("robot {0}: no free ArUco marker id in the dictionary")]
    NoMarker(u16),
    #[error("synthetic camera: {0}")]
    Synthetic(#[from] crate::vision::synthetic::SyntheticError),
    #[error(transparent)]
    Pipeline(#[from] crate::vision::PipelineError),
    #[error(transparent)]
    Calibration(#[from] crate::vision::CameraCalibrationError),
    #[error(transparent)]
    Capture(#[from] crate::vision::CaptureError),
    #[error("camera {0}: ended before the first usable frame")]
    Ended(String),
    #[error("camera worker: {0}")]
    Worker(String),
}

impl From<VisionSourceError> for LifecycleError {
    fn from(e: VisionSourceError) -> Self {
        match e {
            VisionSourceError::ConfigFile { .. } | VisionSourceError::Config(_) => {
                LifecycleError::Config(e.to_string())
            }
            _ => LifecycleError::Setup(e.to_string()),
        }
    }
}

/// Station arena (centred) to vision arena (corner origin) offset, metres.
pub(super) fn half_arena(cfg: &Config) -> [f64; 2] {
    [cfg.arena.width_m / 2.0, cfg.arena.height_m / 2.0]
}

/// The vision configuration for the station: `camera.vision_config` if given, else the
/// defaults with corner markers 5 cm inside the configured arena's corners. Station robots
/// without a marker entry get the lowest free marker ids.
pub fn vision_config_for(cfg: &Config) -> Result<VisionConfig, VisionSourceError> {
    let mut v = match &cfg.camera.vision_config {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).map_err(|e| VisionSourceError::ConfigFile {
                    path: path.display().to_string(),
                    reason: e.to_string(),
                })?;
            VisionConfig::from_toml(&text).map_err(|reason| VisionSourceError::ConfigFile {
                path: path.display().to_string(),
                reason,
            })?
        }
        None => {
            let (w, h) = (cfg.arena.width_m, cfg.arena.height_m);
            let m = 0.05;
            VisionConfig {
                robots: Vec::new(),
                corners: [[m, m], [w - m, m], [w - m, h - m], [m, h - m]]
                    .into_iter()
                    .zip(40..)
                    .map(|(position_m, marker_id)| CornerMarker {
                        marker_id,
                        position_m,
                    })
                    .collect(),
                ..VisionConfig::default()
            }
        }
    };
    let (_, dict_size) = crate::vision::config::dictionary_id(&v.dictionary)
        .map_err(|e| VisionSourceError::Config(e.to_string()))?;
    let height = VisionConfig::default()
        .robots
        .first()
        .map(|r| r.height_m)
        .unwrap_or(0.1);
    let mut ids = cfg.robots.ids.clone();
    ids.sort_unstable();
    for id in ids {
        if v.robots.iter().any(|r| r.robot_id == u32::from(id)) {
            continue;
        }
        let used = |m: i32| {
            v.robots.iter().any(|r| r.marker_id == m) || v.corners.iter().any(|c| c.marker_id == m)
        };
        let marker_id = (0..dict_size)
            .find(|m| !used(*m))
            .ok_or(VisionSourceError::NoMarker(id))?;
        v.robots.push(RobotMarker {
            marker_id,
            robot_id: u32::from(id),
            offset_m: [0.0, 0.0],
            heading_offset_deg: 0.0,
            height_m: height,
        });
    }
    match cfg.camera.source {
        CameraSource::Device => v.source = CaptureSource::Device(cfg.camera.device),
        CameraSource::File => {
            v.source = CaptureSource::File(cfg.camera.path.clone().unwrap_or_default().into())
        }
        CameraSource::Url => {
            v.source = CaptureSource::Url(cfg.camera.path.clone().unwrap_or_default())
        }
        CameraSource::Simulated | CameraSource::Synthetic | CameraSource::Poses => {}
    }
    if cfg.camera.source == CameraSource::Synthetic {
        v.resolution = cfg.camera.synthetic_resolution;
    }
    v.stall_timeout_ms = cfg.camera.stall_timeout_ms;
    // the camera view is drawn on a thread of its own (view_render), not in the
    // pipeline on the control path
    v.annotate_every = 0;
    v.validate()
        .map_err(|e| VisionSourceError::Config(e.to_string()))?;
    Ok(v)
}

/// The synthetic camera for the station: 1 m (the configured camera height) above the arena
/// centre, focal length scaled so the arena fills the frame as the default 1600 x 1200 camera
/// does for the 2 m arena.
pub fn synthetic_camera_for(cfg: &Config, v: &VisionConfig) -> SyntheticCamera {
    let [w, h] = cfg.camera.synthetic_resolution;
    let half = half_arena(cfg);
    let base = SyntheticCamera::default();
    let focal_px = base.focal_px * (f64::from(w) / f64::from(base.width)) * v.camera_height_m
        / half[0].max(half[1]);
    SyntheticCamera {
        width: w,
        height: h,
        focal_px,
        position_m: [half[0], half[1], v.camera_height_m],
        ..base
    }
}

/// Vision poses (corner-origin arena) to station detections (centred arena).
pub(super) fn to_detections(poses: &[MarkerPose], half: [f64; 2], t: f64) -> Vec<Detection> {
    poses
        .iter()
        .filter_map(|p| {
            Some(Detection {
                robot_id: u16::try_from(p.robot_id).ok()?,
                x_m: p.x_m - half[0],
                y_m: p.y_m - half[1],
                theta: wrap_angle(p.heading_rad),
                t_capture: t,
            })
        })
        .collect()
}
