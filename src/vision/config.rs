//! Serde configuration of the overhead camera: dictionary, markers, robots, arena corners, capture.
//!
//! Units: lengths in metres, angles in degrees (config only; the API uses radians), pixels for
//! image sizes and pixel errors, millimetres for the metric quality gate.
//!
//! Arena frame: origin at one arena corner, `x` to the right and `y` up as seen from the camera,
//! headings counter-clockwise from `+x`.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use thiserror::Error;

/// Errors in a vision configuration.
#[derive(Debug, Error, PartialEq)]
pub enum VisionConfigError {
    /// The dictionary name is not one of OpenCV's predefined dictionaries.
    #[error("unknown ArUco dictionary {0:?} (expected e.g. \"4x4_50\", \"5x5_100\", \"6x6_250\", \"aruco_original\")")]
    UnknownDictionary(String),
    /// Two entries use the same marker id.
    #[error("marker id {0} is used more than once (robots and corner markers must be distinct)")]
    DuplicateMarker(i32),
    /// A marker id does not fit the dictionary.
    #[error("marker id {id} is out of range for dictionary {dictionary} (0..{size})")]
    MarkerOutOfRange {
        /// Offending id.
        id: i32,
        /// Dictionary name.
        dictionary: String,
        /// Number of markers in the dictionary.
        size: i32,
    },
    /// A value that must be positive is not.
    #[error("{0} must be positive")]
    NotPositive(&'static str),
    /// A marker is as high as (or above) the camera.
    #[error("marker height {height} m must be below the camera height {camera} m")]
    MarkerAboveCamera {
        /// Marker height above the floor, metres.
        height: f64,
        /// Camera height, metres.
        camera: f64,
    },
}

/// Known predefined dictionaries: (config name, OpenCV `PREDEFINED_DICTIONARY_NAME` value, size).
pub const DICTIONARIES: &[(&str, i32, i32)] = &[
    ("4x4_50", 0, 50),
    ("4x4_100", 1, 100),
    ("4x4_250", 2, 250),
    ("4x4_1000", 3, 1000),
    ("5x5_50", 4, 50),
    ("5x5_100", 5, 100),
    ("5x5_250", 6, 250),
    ("5x5_1000", 7, 1000),
    ("6x6_50", 8, 50),
    ("6x6_100", 9, 100),
    ("6x6_250", 10, 250),
    ("6x6_1000", 11, 1000),
    ("7x7_50", 12, 50),
    ("7x7_100", 13, 100),
    ("7x7_250", 14, 250),
    ("7x7_1000", 15, 1000),
    ("aruco_original", 16, 1024),
];

/// Looks up a dictionary name (case-insensitive, optional `DICT_` prefix): (OpenCV id, size).
pub fn dictionary_id(name: &str) -> Result<(i32, i32), VisionConfigError> {
    let n = name.trim().to_ascii_lowercase();
    let n = n.strip_prefix("dict_").unwrap_or(&n);
    DICTIONARIES
        .iter()
        .find(|(k, _, _)| *k == n)
        .map(|&(_, id, size)| (id, size))
        .ok_or_else(|| VisionConfigError::UnknownDictionary(name.to_string()))
}

/// One robot's marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotMarker {
    /// ArUco marker id on the robot.
    pub marker_id: i32,
    /// Robot id reported in poses.
    pub robot_id: u32,
    /// Robot centre relative to the marker centre, in the marker frame (x = marker right edge
    /// direction, y = marker top), metres.
    #[serde(default)]
    pub offset_m: [f64; 2],
    /// Robot heading minus marker heading, degrees.
    #[serde(default)]
    pub heading_offset_deg: f64,
    /// Height of the marker plane above the floor, metres.
    #[serde(default = "default_marker_height")]
    pub height_m: f64,
}

/// A fixed marker at an arena corner, lying on the floor, axis-aligned with the arena.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CornerMarker {
    /// ArUco marker id.
    pub marker_id: i32,
    /// Marker centre in arena coordinates, metres.
    pub position_m: [f64; 2],
}

/// Where frames come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum CaptureSource {
    /// A camera device index (`/dev/videoN`).
    Device(i32),
    /// A video file.
    File(PathBuf),
    /// A stream URL (rtsp://, http://, ...).
    Url(String),
}

/// Calibration quality gate: a trial refuses to start when exceeded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QualityGate {
    /// Maximum RMS reprojection error of the arena homography, pixels.
    pub max_reprojection_px: f64,
    /// Maximum RMS arena-position error of the corner-marker corners, millimetres.
    pub max_reprojection_mm: f64,
    /// Maximum RMS error of the intrinsics calibration, pixels.
    pub max_intrinsics_rms_px: f64,
}

impl Default for QualityGate {
    fn default() -> Self {
        Self {
            max_reprojection_px: 1.0,
            max_reprojection_mm: 2.0,
            max_intrinsics_rms_px: 1.0,
        }
    }
}

/// ArUco detector tuning (OpenCV `DetectorParameters`). The defaults suit markers of 20-160 px
/// side in a 1600 x 1200 frame: a single adaptive-threshold scale (13 px) and a perimeter
/// window keep detection fast; 8 px per cell bit sampling and a 0.8 error-correction rate keep
/// noisy, blurred markers decodable; the corner refinement window stays inside a ~5 px cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorTuning {
    /// Smallest adaptive-threshold window, pixels (odd).
    pub adaptive_thresh_win_min: i32,
    /// Largest adaptive-threshold window, pixels (odd).
    pub adaptive_thresh_win_max: i32,
    /// Step between windows, pixels.
    pub adaptive_thresh_win_step: i32,
    /// Minimum marker perimeter relative to the larger image side.
    pub min_perimeter_rate: f64,
    /// Maximum marker perimeter relative to the larger image side.
    pub max_perimeter_rate: f64,
    /// Half-size of the subpixel corner refinement window, pixels.
    pub refine_win_px: i32,
    /// Pixels per marker cell when sampling the bits (OpenCV default 4).
    pub bits_px_per_cell: i32,
    /// Fraction of the dictionary's correctable bits that may be corrected (OpenCV default 0.6).
    pub error_correction_rate: f64,
}

impl Default for DetectorTuning {
    fn default() -> Self {
        Self {
            adaptive_thresh_win_min: 13,
            adaptive_thresh_win_max: 13,
            adaptive_thresh_win_step: 10,
            min_perimeter_rate: 0.05,
            max_perimeter_rate: 0.4,
            refine_win_px: 3,
            bits_px_per_cell: 8,
            error_correction_rate: 0.8,
        }
    }
}

/// Complete vision configuration (`[vision]` table of the station config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// ArUco dictionary name, e.g. "4x4_50".
    #[serde(default = "default_dictionary")]
    pub dictionary: String,
    /// Side of the robot markers' black square, metres.
    #[serde(default = "default_marker_size")]
    pub marker_size_m: f64,
    /// Side of the corner markers' black square, metres.
    #[serde(default = "default_corner_marker_size")]
    pub corner_marker_size_m: f64,
    /// ArUco detector tuning.
    #[serde(default)]
    pub detector: DetectorTuning,
    /// Robots: marker id -> robot id, offsets, height.
    #[serde(default)]
    pub robots: Vec<RobotMarker>,
    /// Largest relative error of a robot marker's measured side before its pose is rejected.
    #[serde(default = "default_max_size_error")]
    pub max_marker_size_error: f64,
    /// The four fixed corner markers.
    #[serde(default = "default_corners")]
    pub corners: Vec<CornerMarker>,
    /// Height of the camera's optical centre above the floor, metres.
    #[serde(default = "default_camera_height")]
    pub camera_height_m: f64,
    /// Camera nadir (floor point below the optical centre) in arena metres; estimated from the
    /// homography and the intrinsics when absent.
    #[serde(default)]
    pub camera_nadir_m: Option<[f64; 2]>,
    /// Intrinsics JSON file written by `calibrate intrinsics`.
    #[serde(default)]
    pub intrinsics_file: Option<PathBuf>,
    /// Calibration quality gate.
    #[serde(default)]
    pub quality_gate: QualityGate,
    /// Frame source.
    #[serde(default = "default_source")]
    pub source: CaptureSource,
    /// Requested frame size, pixels (width, height); frames of another size are skipped.
    #[serde(default = "default_resolution")]
    pub resolution: [u32; 2],
    /// Requested frame rate, frames per second.
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// No frame for this long means the camera stalled, milliseconds.
    #[serde(default = "default_stall_ms")]
    pub stall_timeout_ms: u64,
    /// Tracking: side of the search region around each robot's last marker centre, pixels
    /// (0 = full-frame detection on every frame).
    #[serde(default = "default_tracking_roi")]
    pub tracking_roi_px: u32,
    /// Tracking: full-frame detection at least every n frames.
    #[serde(default = "default_full_detect_every")]
    pub full_detect_every: u32,
    /// Annotated JPEG view every n-th frame (0 = never).
    #[serde(default = "default_annotate_every")]
    pub annotate_every: u32,
    /// JPEG quality of the annotated view, 0-100.
    #[serde(default = "default_jpeg_quality")]
    pub jpeg_quality: i32,
}

fn default_dictionary() -> String {
    "4x4_50".into()
}
fn default_marker_size() -> f64 {
    0.05
}
fn default_corner_marker_size() -> f64 {
    0.08
}
fn default_marker_height() -> f64 {
    0.10
}
fn default_max_size_error() -> f64 {
    0.25
}
fn default_camera_height() -> f64 {
    1.0
}
fn default_source() -> CaptureSource {
    CaptureSource::Device(0)
}
fn default_resolution() -> [u32; 2] {
    [1600, 1200]
}
fn default_fps() -> f64 {
    20.0
}
fn default_stall_ms() -> u64 {
    250
}
fn default_tracking_roi() -> u32 {
    160
}
fn default_full_detect_every() -> u32 {
    20
}
fn default_annotate_every() -> u32 {
    4
}
fn default_jpeg_quality() -> i32 {
    80
}
fn default_corners() -> Vec<CornerMarker> {
    [
        (40, [0.05, 0.05]),
        (41, [1.95, 0.05]),
        (42, [1.95, 1.95]),
        (43, [0.05, 1.95]),
    ]
    .into_iter()
    .map(|(marker_id, position_m)| CornerMarker {
        marker_id,
        position_m,
    })
    .collect()
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            dictionary: default_dictionary(),
            marker_size_m: default_marker_size(),
            corner_marker_size_m: default_corner_marker_size(),
            detector: DetectorTuning::default(),
            robots: (0..4)
                .map(|i| RobotMarker {
                    marker_id: i,
                    robot_id: i as u32,
                    offset_m: [0.0, 0.0],
                    heading_offset_deg: 0.0,
                    height_m: default_marker_height(),
                })
                .collect(),
            max_marker_size_error: default_max_size_error(),
            corners: default_corners(),
            camera_height_m: default_camera_height(),
            camera_nadir_m: None,
            intrinsics_file: None,
            quality_gate: QualityGate::default(),
            source: default_source(),
            resolution: default_resolution(),
            fps: default_fps(),
            stall_timeout_ms: default_stall_ms(),
            tracking_roi_px: default_tracking_roi(),
            full_detect_every: default_full_detect_every(),
            annotate_every: default_annotate_every(),
            jpeg_quality: default_jpeg_quality(),
        }
    }
}

impl VisionConfig {
    /// Parses a TOML document holding the fields of [`VisionConfig`] and validates it.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let c: Self = toml::from_str(text).map_err(|e| e.to_string())?;
        c.validate().map_err(|e| e.to_string())?;
        Ok(c)
    }

    /// Checks ids, sizes and heights.
    pub fn validate(&self) -> Result<(), VisionConfigError> {
        let (_, size) = dictionary_id(&self.dictionary)?;
        let mut seen = std::collections::HashSet::new();
        let ids = self
            .robots
            .iter()
            .map(|r| r.marker_id)
            .chain(self.corners.iter().map(|c| c.marker_id));
        for id in ids {
            if id < 0 || id >= size {
                return Err(VisionConfigError::MarkerOutOfRange {
                    id,
                    dictionary: self.dictionary.clone(),
                    size,
                });
            }
            if !seen.insert(id) {
                return Err(VisionConfigError::DuplicateMarker(id));
            }
        }
        for (v, name) in [
            (self.marker_size_m, "marker_size_m"),
            (self.corner_marker_size_m, "corner_marker_size_m"),
            (self.camera_height_m, "camera_height_m"),
            (self.fps, "fps"),
        ] {
            if v.is_nan() || v <= 0.0 {
                return Err(VisionConfigError::NotPositive(name));
            }
        }
        if self.resolution[0] == 0 || self.resolution[1] == 0 {
            return Err(VisionConfigError::NotPositive("resolution"));
        }
        for r in &self.robots {
            if r.height_m >= self.camera_height_m || r.height_m.is_nan() {
                return Err(VisionConfigError::MarkerAboveCamera {
                    height: r.height_m,
                    camera: self.camera_height_m,
                });
            }
        }
        Ok(())
    }

    /// OpenCV dictionary id of the configured dictionary.
    pub fn dictionary_id(&self) -> Result<i32, VisionConfigError> {
        dictionary_id(&self.dictionary).map(|(id, _)| id)
    }

    /// The robot entry for a marker id.
    pub fn robot_for_marker(&self, marker_id: i32) -> Option<&RobotMarker> {
        self.robots.iter().find(|r| r.marker_id == marker_id)
    }

    /// The corner entry for a marker id.
    pub fn corner_for_marker(&self, marker_id: i32) -> Option<&CornerMarker> {
        self.corners.iter().find(|c| c.marker_id == marker_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_is_valid() {
        let c = VisionConfig::default();
        c.validate().unwrap();
        assert_eq!(c.dictionary_id().unwrap(), 0);
        assert_eq!(c.corners.len(), 4);
    }

    #[test]
    fn toml_round_trip_and_unknown_fields() {
        let c = VisionConfig::default();
        let text = toml::to_string(&c).unwrap();
        assert_eq!(VisionConfig::from_toml(&text).unwrap(), c);
        assert!(VisionConfig::from_toml("bogus = 1").is_err());
        let c = VisionConfig::from_toml("source = { file = \"a.mp4\" }\nfps = 10.0").unwrap();
        assert_eq!(c.source, CaptureSource::File("a.mp4".into()));
        assert_eq!(c.dictionary, "4x4_50");
    }

    #[test]
    fn validation_errors() {
        assert!(matches!(
            dictionary_id("9x9_7"),
            Err(VisionConfigError::UnknownDictionary(_))
        ));
        assert_eq!(dictionary_id("DICT_6X6_250"), Ok((10, 250)));
        let mut c = VisionConfig::default();
        c.robots[1].marker_id = 40;
        assert_eq!(c.validate(), Err(VisionConfigError::DuplicateMarker(40)));
        let mut c = VisionConfig::default();
        c.robots[0].marker_id = 50;
        assert!(matches!(
            c.validate(),
            Err(VisionConfigError::MarkerOutOfRange { .. })
        ));
        let mut c = VisionConfig::default();
        c.robots[0].height_m = 1.5;
        assert!(matches!(
            c.validate(),
            Err(VisionConfigError::MarkerAboveCamera { .. })
        ));
    }
}
