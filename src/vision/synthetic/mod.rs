//! Synthetic overhead camera: renders the arena (floor, corner markers, robot markers) or a
//! calibration board through a pinhole camera with radial distortion, blur, lighting and noise.
//!
//! Rendering: planes (floor texture, marker bitmaps from `aruco::draw_marker`, boards) are warped
//! with homographies (`warpPerspective`) into an ideal, distortion-free canvas large enough for
//! the distorted field of view; `remap` then applies the lens distortion (the map is the
//! undistortion of every output pixel, computed once). Output is 8-bit gray. Everything is
//! deterministic for a given seed.

mod camera;
mod scene;

pub use camera::{RenderOptions, SyntheticCamera};
pub use scene::{chessboard_image, scene_markers, RobotTruth, SceneMarker};

use crate::vision::config::{dictionary_id, VisionConfig, VisionConfigError};
use nalgebra::{Matrix3, Vector3};
use opencv::core::{
    self, Mat, Ptr, Rect, Scalar, Size, TermCriteria, Vec2f, CV_32F, CV_32FC2, CV_8UC1,
};
use opencv::prelude::*;
use opencv::{aruco, calib3d, imgproc};
use std::collections::HashMap;
use thiserror::Error;

/// Rendering errors.
#[derive(Debug, Error)]
pub enum SyntheticError {
    /// OpenCV failed.
    #[error("OpenCV error: {0}")]
    OpenCv(#[from] opencv::Error),
    /// Bad dictionary.
    #[error(transparent)]
    Config(#[from] VisionConfigError),
    /// Robot not in the configuration.
    #[error("robot {0} is not in the vision configuration")]
    UnknownRobot(u32),
}

pub(crate) type Result<T, E = SyntheticError> = std::result::Result<T, E>;
/// Renderer for one camera; caches the distortion map, floor and marker bitmaps.
pub struct Renderer {
    camera: SyntheticCamera,
    /// Ideal canvas pixel = ideal pixel + offset.
    offset: [f64; 2],
    canvas: Size,
    map: Mat,
    floor: Mat,
    dictionary: Ptr<aruco::Dictionary>,
    cells: i32,
    bitmaps: HashMap<i32, Mat>,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("camera", &self.camera)
            .field("canvas", &self.canvas)
            .finish_non_exhaustive()
    }
}

const CELL_PX: i32 = 10;
const FLOOR_M_PER_PX: f64 = 0.004;
const FLOOR_EXTENT_M: [f64; 2] = [-2.0, 4.0];

impl Renderer {
    /// Builds the distortion map and the floor texture (seeded) for `camera`.
    pub fn new(camera: SyntheticCamera, dictionary: &str, seed: u64) -> Result<Self> {
        let (w, h) = (camera.width as i32, camera.height as i32);
        // Undistort every output pixel centre.
        let mut pts = Mat::new_rows_cols_with_default(1, w * h, CV_32FC2, Scalar::all(0.0))?;
        {
            let data = pts.data_typed_mut::<Vec2f>()?;
            for (i, p) in data.iter_mut().enumerate() {
                *p = Vec2f::from([(i as i32 % w) as f32, (i as i32 / w) as f32]);
            }
        }
        let intr = camera.intrinsics();
        let k = intr.camera_mat().map_err(calib_to_cv)?;
        let d = intr.dist_mat().map_err(calib_to_cv)?;
        let mut und = Mat::default();
        let crit = TermCriteria::new(core::TermCriteria_COUNT + core::TermCriteria_EPS, 40, 1e-10)?;
        calib3d::undistort_points_iter(&pts, &mut und, &k, &d, &core::no_array(), &k, crit)?;
        let (mut minx, mut miny, mut maxx, mut maxy) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for p in und.data_typed::<Vec2f>()? {
            minx = minx.min(p[0]);
            miny = miny.min(p[1]);
            maxx = maxx.max(p[0]);
            maxy = maxy.max(p[1]);
        }
        let offset = [4.0 - minx.floor() as f64, 4.0 - miny.floor() as f64];
        let canvas = Size::new(
            (maxx - minx).ceil() as i32 + 9,
            (maxy - miny).ceil() as i32 + 9,
        );
        let mut map = Mat::default();
        core::add(
            &und,
            &Scalar::new(offset[0], offset[1], 0.0, 0.0),
            &mut map,
            &core::no_array(),
            -1,
        )?;
        let map = map.reshape(2, h)?.try_clone()?;

        let (dict_id, _) = dictionary_id(dictionary)?;
        let dict = aruco::get_predefined_dictionary_i32(dict_id)?;
        let cells = dict.marker_size() + 2;
        let mut r = Self {
            camera,
            offset,
            canvas,
            map,
            floor: Mat::default(),
            dictionary: dict,
            cells,
            bitmaps: HashMap::new(),
        };
        r.floor = r.render_floor(seed)?;
        Ok(r)
    }

    /// The camera.
    pub fn camera(&self) -> &SyntheticCamera {
        &self.camera
    }

    /// Canvas camera matrix (ideal pixels shifted by the canvas offset).
    fn kc(&self) -> Matrix3<f64> {
        let [cx, cy] = self.camera.principal();
        let f = self.camera.focal_px;
        Matrix3::new(
            f,
            0.0,
            cx + self.offset[0],
            0.0,
            f,
            cy + self.offset[1],
            0.0,
            0.0,
            1.0,
        )
    }

    /// Homography from bitmap pixels to canvas pixels for a plane given in camera coordinates
    /// by the position of bitmap pixel (0, 0) and the steps per pixel along u and v.
    fn plane_h_camera(
        &self,
        origin: Vector3<f64>,
        du: Vector3<f64>,
        dv: Vector3<f64>,
    ) -> Matrix3<f64> {
        self.kc() * Matrix3::from_columns(&[du, dv, origin])
    }

    fn plane_h_world(&self, origin: [f64; 3], du: [f64; 3], dv: [f64; 3]) -> Matrix3<f64> {
        let r = self.camera.rotation();
        self.plane_h_camera(
            self.camera.to_camera(origin),
            r * Vector3::from(du),
            r * Vector3::from(dv),
        )
    }

    fn render_floor(&self, seed: u64) -> Result<Mat> {
        let n = ((FLOOR_EXTENT_M[1] - FLOOR_EXTENT_M[0]) / FLOOR_M_PER_PX).round() as i32;
        let mut rng = core::RNG::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)?;
        // Blotchy concrete-like texture: coarse noise upsampled, plus fine grain.
        let mut coarse = Mat::new_rows_cols_with_default(n / 25, n / 25, CV_32F, Scalar::all(0.0))?;
        rng.fill(
            &mut coarse,
            core::RNG_UNIFORM,
            &Scalar::all(110.0),
            &Scalar::all(170.0),
            false,
        )?;
        let mut tex = Mat::default();
        imgproc::resize(
            &coarse,
            &mut tex,
            Size::new(n, n),
            0.0,
            0.0,
            imgproc::INTER_CUBIC,
        )?;
        let mut grain = Mat::new_rows_cols_with_default(n, n, CV_32F, Scalar::all(0.0))?;
        rng.fill(
            &mut grain,
            core::RNG_NORMAL,
            &Scalar::all(0.0),
            &Scalar::all(6.0),
            false,
        )?;
        let mut sum = Mat::default();
        core::add(&tex, &grain, &mut sum, &core::no_array(), -1)?;
        let mut floor = Mat::default();
        sum.convert_to(&mut floor, CV_8UC1, 1.0, 0.0)?;
        // Arena outline, 1 cm dark tape along the 2 m square.
        let px = |m: f64| ((m - FLOOR_EXTENT_M[0]) / FLOOR_M_PER_PX).round() as i32;
        let py = |m: f64| ((FLOOR_EXTENT_M[1] - m) / FLOOR_M_PER_PX).round() as i32;
        imgproc::rectangle_points(
            &mut floor,
            core::Point::new(px(-0.01), py(2.01)),
            core::Point::new(px(2.01), py(-0.01)),
            Scalar::all(60.0),
            (0.01 / FLOOR_M_PER_PX) as i32,
            imgproc::LINE_8,
            0,
        )?;
        let m = FLOOR_M_PER_PX;
        let h = self.plane_h_world(
            [
                FLOOR_EXTENT_M[0] + 0.5 * m,
                FLOOR_EXTENT_M[1] - 0.5 * m,
                0.0,
            ],
            [m, 0.0, 0.0],
            [0.0, -m, 0.0],
        );
        let mut canvas = Mat::default();
        imgproc::warp_perspective(
            &floor,
            &mut canvas,
            &na_to_mat(&h)?,
            self.canvas,
            imgproc::INTER_LINEAR,
            core::BORDER_CONSTANT,
            Scalar::all(128.0),
        )?;
        Ok(canvas)
    }

    fn bitmap(&mut self, id: i32) -> Result<&Mat> {
        if !self.bitmaps.contains_key(&id) {
            let mut m = Mat::default();
            aruco::draw_marker(&self.dictionary, id, (self.cells) * CELL_PX, &mut m, 1)?;
            let mut b = Mat::default();
            core::copy_make_border(
                &m,
                &mut b,
                CELL_PX,
                CELL_PX,
                CELL_PX,
                CELL_PX,
                core::BORDER_CONSTANT,
                Scalar::all(255.0),
            )?;
            self.bitmaps.insert(id, b);
        }
        Ok(&self.bitmaps[&id])
    }

    /// Warps `bitmap` through `h` (bitmap px -> canvas px) onto `canvas`, touching only the
    /// covered region.
    fn composite(&self, canvas: &mut Mat, bitmap: &Mat, h: &Matrix3<f64>) -> Result<()> {
        let (bw, bh) = (bitmap.cols() as f64, bitmap.rows() as f64);
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for (u, v) in [
            (-0.5, -0.5),
            (bw - 0.5, -0.5),
            (bw - 0.5, bh - 0.5),
            (-0.5, bh - 0.5),
        ] {
            let p = h * Vector3::new(u, v, 1.0);
            if p[2] <= 0.0 {
                return Ok(());
            }
            let (x, y) = (p[0] / p[2], p[1] / p[2]);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
        let rx0 = (x0.floor() as i32 - 2).max(0);
        let ry0 = (y0.floor() as i32 - 2).max(0);
        let rx1 = (x1.ceil() as i32 + 2).min(canvas.cols());
        let ry1 = (y1.ceil() as i32 + 2).min(canvas.rows());
        if rx1 <= rx0 || ry1 <= ry0 {
            return Ok(());
        }
        let rect = Rect::new(rx0, ry0, rx1 - rx0, ry1 - ry0);
        let shift = Matrix3::new(1.0, 0.0, -rx0 as f64, 0.0, 1.0, -ry0 as f64, 0.0, 0.0, 1.0);
        let mut roi = Mat::roi_mut(canvas, rect)?;
        imgproc::warp_perspective(
            bitmap,
            &mut roi,
            &na_to_mat(&(shift * h))?,
            rect.size(),
            imgproc::INTER_LINEAR,
            core::BORDER_TRANSPARENT,
            Scalar::all(0.0),
        )?;
        Ok(())
    }

    /// Renders markers over the floor.
    pub fn render(&mut self, markers: &[SceneMarker], opts: &RenderOptions) -> Result<Mat> {
        let mut canvas = self.floor.try_clone()?;
        for m in markers {
            let n = (self.cells + 2) as f64 * CELL_PX as f64;
            let full = m.size_m * (self.cells + 2) as f64 / self.cells as f64;
            let step = full / n;
            let (s, c) = m.heading_rad.sin_cos();
            let rot = |x: f64, y: f64| [c * x - s * y, s * x + c * y];
            let o = rot(-full / 2.0 + 0.5 * step, full / 2.0 - 0.5 * step);
            let du = rot(step, 0.0);
            let dv = rot(0.0, -step);
            let h = self.plane_h_world(
                [m.centre_m[0] + o[0], m.centre_m[1] + o[1], m.height_m],
                [du[0], du[1], 0.0],
                [dv[0], dv[1], 0.0],
            );
            let bitmap = self.bitmap(m.id)?.try_clone()?;
            self.composite(&mut canvas, &bitmap, &h)?;
        }
        self.finish(&canvas, opts)
    }

    /// Renders the configured corner markers and the robots' markers.
    pub fn render_arena(
        &mut self,
        cfg: &VisionConfig,
        robots: &[RobotTruth],
        opts: &RenderOptions,
    ) -> Result<Mat> {
        let markers = scene_markers(cfg, robots)?;
        self.render(&markers, opts)
    }

    /// Renders a planar board image (e.g. [`chessboard_image`]) with `m_per_px` metres per
    /// bitmap pixel, posed by `rotation` (board -> camera; board x = bitmap u, y = bitmap v)
    /// and `translation` (camera coordinates of the bitmap's top-left edge, metres), over a
    /// uniform grey background.
    pub fn render_board(
        &self,
        board: &Mat,
        m_per_px: f64,
        rotation: &Matrix3<f64>,
        translation: [f64; 3],
        opts: &RenderOptions,
    ) -> Result<Mat> {
        let mut canvas = Mat::new_size_with_default(self.canvas, CV_8UC1, Scalar::all(100.0))?;
        let du = rotation * Vector3::new(m_per_px, 0.0, 0.0);
        let dv = rotation * Vector3::new(0.0, m_per_px, 0.0);
        let origin = Vector3::from(translation) + (du + dv) * 0.5;
        let h = self.plane_h_camera(origin, du, dv);
        self.composite(&mut canvas, board, &h)?;
        self.finish(&canvas, opts)
    }

    /// Distortion, blur, lighting, noise.
    fn finish(&self, canvas: &Mat, opts: &RenderOptions) -> Result<Mat> {
        let mut img = Mat::default();
        imgproc::remap(
            canvas,
            &mut img,
            &self.map,
            &core::no_array(),
            imgproc::INTER_LINEAR,
            core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )?;
        let clean = opts.blur_sigma <= 0.0
            && opts.noise_sigma <= 0.0
            && opts.gain == 1.0
            && opts.offset == 0.0;
        if clean {
            return Ok(img);
        }
        let mut f = Mat::default();
        img.convert_to(&mut f, CV_32F, opts.gain, opts.offset)?;
        if opts.blur_sigma > 0.0 {
            let mut b = Mat::default();
            imgproc::gaussian_blur(
                &f,
                &mut b,
                Size::new(0, 0),
                opts.blur_sigma,
                0.0,
                core::BORDER_REPLICATE,
            )?;
            f = b;
        }
        if opts.noise_sigma > 0.0 {
            let mut rng = core::RNG::new(opts.seed.wrapping_mul(0x2545_F491_4F6C_DD1D) | 1)?;
            let mut noise = Mat::new_size_with_default(f.size()?, CV_32F, Scalar::all(0.0))?;
            rng.fill(
                &mut noise,
                core::RNG_NORMAL,
                &Scalar::all(0.0),
                &Scalar::all(opts.noise_sigma),
                false,
            )?;
            let mut s = Mat::default();
            core::add(&f, &noise, &mut s, &core::no_array(), -1)?;
            f = s;
        }
        let mut out = Mat::default();
        f.convert_to(&mut out, CV_8UC1, 1.0, 0.0)?;
        Ok(out)
    }
}

fn calib_to_cv(e: crate::vision::calibrate::CameraCalibrationError) -> opencv::Error {
    opencv::Error::new(core::StsError, e.to_string())
}

fn na_to_mat(m: &Matrix3<f64>) -> Result<Mat> {
    let rows: [[f64; 3]; 3] = [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ];
    Ok(Mat::from_slice_2d(&rows)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_is_deterministic_and_sized() {
        let cam = SyntheticCamera {
            width: 400,
            height: 300,
            focal_px: 155.0,
            ..Default::default()
        };
        let cfg = VisionConfig::default();
        let mut r = Renderer::new(cam, "4x4_50", 3).unwrap();
        let robots = [RobotTruth {
            robot_id: 1,
            x_m: 0.7,
            y_m: 1.2,
            heading_rad: 0.4,
        }];
        let opts = RenderOptions {
            seed: 9,
            noise_sigma: 3.0,
            blur_sigma: 0.8,
            gain: 0.8,
            offset: 10.0,
        };
        let a = r.render_arena(&cfg, &robots, &opts).unwrap();
        let b = r.render_arena(&cfg, &robots, &opts).unwrap();
        assert_eq!((a.cols(), a.rows(), a.typ()), (400, 300, CV_8UC1));
        let mut diff = Mat::default();
        core::absdiff(&a, &b, &mut diff).unwrap();
        assert_eq!(core::count_non_zero(&diff).unwrap(), 0);
    }
}
