//! The virtual pinhole camera (pose in the arena, focal length, radial distortion) and the
//! image degradation options.

use crate::vision::calibrate::Intrinsics;
use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// A virtual pinhole camera with radial distortion, placed in the arena frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SyntheticCamera {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Radial distortion k1 (negative = barrel).
    pub k1: f64,
    /// Radial distortion k2.
    pub k2: f64,
    /// Optical centre in arena metres (x, y, height).
    pub position_m: [f64; 3],
    /// Rotation about the vertical axis, degrees.
    pub yaw_deg: f64,
    /// Tilt about the arena x and y axes, degrees.
    pub tilt_deg: [f64; 2],
}

impl Default for SyntheticCamera {
    /// 1600 x 1200, f = 620 px (about 104 x 88 degrees after the barrel distortion), 1 m above
    /// the centre of the 2 m arena.
    fn default() -> Self {
        Self {
            width: 1600,
            height: 1200,
            focal_px: 620.0,
            k1: -0.12,
            k2: 0.015,
            position_m: [1.0, 1.0, 1.0],
            yaw_deg: 0.0,
            tilt_deg: [0.0, 0.0],
        }
    }
}

impl SyntheticCamera {
    /// Principal point, pixels (image centre).
    pub fn principal(&self) -> [f64; 2] {
        [
            (self.width as f64 - 1.0) / 2.0,
            (self.height as f64 - 1.0) / 2.0,
        ]
    }

    /// The camera's true intrinsics.
    pub fn intrinsics(&self) -> Intrinsics {
        let [cx, cy] = self.principal();
        let f = self.focal_px;
        Intrinsics {
            image_size: [self.width, self.height],
            camera_matrix: [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]],
            dist_coeffs: vec![self.k1, self.k2, 0.0, 0.0, 0.0],
            rms_px: 0.0,
        }
    }

    /// World (arena) to camera rotation: camera x along arena +x, camera y along arena -y,
    /// optical axis down, then yaw and tilt.
    pub fn rotation(&self) -> Matrix3<f64> {
        let base = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), self.yaw_deg.to_radians());
        let tx = Rotation3::from_axis_angle(&Vector3::x_axis(), self.tilt_deg[0].to_radians());
        let ty = Rotation3::from_axis_angle(&Vector3::y_axis(), self.tilt_deg[1].to_radians());
        base * (tx * ty * yaw).matrix().transpose()
    }

    /// Arena point (metres) in camera coordinates.
    pub fn to_camera(&self, p: [f64; 3]) -> Vector3<f64> {
        let c = Vector3::from(self.position_m);
        self.rotation() * (Vector3::from(p) - c)
    }

    fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let r2 = x * x + y * y;
        let k = 1.0 + self.k1 * r2 + self.k2 * r2 * r2;
        (x * k, y * k)
    }

    /// Raw (distorted) pixel of a point in camera coordinates.
    pub fn project_camera(&self, pc: Vector3<f64>) -> [f64; 2] {
        let (xd, yd) = self.distort(pc[0] / pc[2], pc[1] / pc[2]);
        let [cx, cy] = self.principal();
        [cx + self.focal_px * xd, cy + self.focal_px * yd]
    }

    /// Raw (distorted) pixel of an arena point.
    pub fn project(&self, p: [f64; 3]) -> [f64; 2] {
        self.project_camera(self.to_camera(p))
    }

    /// Ideal (undistorted) pixel of an arena point.
    pub fn project_ideal(&self, p: [f64; 3]) -> [f64; 2] {
        let pc = self.to_camera(p);
        let [cx, cy] = self.principal();
        [
            cx + self.focal_px * pc[0] / pc[2],
            cy + self.focal_px * pc[1] / pc[2],
        ]
    }
}

/// Image degradations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RenderOptions {
    /// Seed of the sensor noise.
    pub seed: u64,
    /// Gaussian sensor noise standard deviation, grey levels.
    pub noise_sigma: f64,
    /// Gaussian blur standard deviation, pixels (0 = none).
    pub blur_sigma: f64,
    /// Lighting gain (1 = unchanged).
    pub gain: f64,
    /// Lighting offset, grey levels.
    pub offset: f64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            noise_sigma: 0.0,
            blur_sigma: 0.0,
            gain: 1.0,
            offset: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projection_and_undistortion_agree() {
        let cam = SyntheticCamera {
            yaw_deg: 2.0,
            tilt_deg: [0.5, -0.7],
            position_m: [1.02, 0.97, 1.0],
            ..Default::default()
        };
        let intr = cam.intrinsics();
        let pts = [
            [0.05, 0.05, 0.0],
            [1.95, 1.95, 0.0],
            [1.3, 0.2, 0.1],
            [1.0, 1.0, 0.1],
        ];
        let raw: Vec<[f64; 2]> = pts.iter().map(|&p| cam.project(p)).collect();
        let und = intr.undistort(&raw).unwrap();
        for (p, u) in pts.iter().zip(und) {
            let ideal = cam.project_ideal(*p);
            assert!(
                (ideal[0] - u[0]).hypot(ideal[1] - u[1]) < 2e-3,
                "{ideal:?} vs {u:?}"
            );
        }
        for r in &raw {
            assert!(
                r[0] > 0.0 && r[0] < 1599.0 && r[1] > 0.0 && r[1] < 1199.0,
                "{r:?}"
            );
        }
    }
}
