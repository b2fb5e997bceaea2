//! Vision integration tests on synthetic 1600 x 1200 frames of the 2 m arena.
#![cfg(feature = "vision")]

use opencv::core::{Mat, Scalar, Vector, CV_32FC1, CV_8UC3};
use opencv::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;
use std::time::{Duration, Instant};
use swarmlab::vision::calibrate::{
    calibrate_charuco, calibrate_chessboard, CameraCalibrationError,
};
use swarmlab::vision::capture::{CaptureError, FrameSource, SkipReason};
use swarmlab::vision::pose::wrap_angle;
use swarmlab::vision::synthetic::{chessboard_image, scene_markers};
use swarmlab::vision::*;

/// A slightly imperfect mounting: off-centre, yawed and tilted, so the nadir is not the
/// principal point.
fn camera() -> SyntheticCamera {
    SyntheticCamera {
        position_m: [1.02, 0.985, 1.0],
        yaw_deg: 1.5,
        tilt_deg: [0.6, -0.4],
        ..Default::default()
    }
}

fn config() -> VisionConfig {
    let mut cfg = VisionConfig::default();
    for (i, r) in cfg.robots.iter_mut().enumerate() {
        r.offset_m = [0.01 * i as f64, -0.005];
        r.heading_offset_deg = 0.0;
        r.height_m = 0.08 + 0.01 * i as f64;
    }
    cfg
}

/// Four robots at random, non-overlapping poses inside the arena.
fn random_robots(rng: &mut ChaCha8Rng) -> Vec<RobotTruth> {
    let mut out: Vec<RobotTruth> = Vec::new();
    while out.len() < 4 {
        let (x, y) = (rng.gen_range(0.2..1.8), rng.gen_range(0.2..1.8));
        if out.iter().any(|r| (r.x_m - x).hypot(r.y_m - y) < 0.2) {
            continue;
        }
        out.push(RobotTruth {
            robot_id: out.len() as u32,
            x_m: x,
            y_m: y,
            heading_rad: rng.gen_range(-PI..PI),
        });
    }
    out
}

struct Accuracy {
    rate: f64,
    pos_rms_mm: f64,
    heading_rms_deg: f64,
    max_pos_mm: f64,
}

fn run_accuracy(frames: usize, opts: impl Fn(u64) -> RenderOptions, seed: u64) -> Accuracy {
    let cfg = config();
    let cam = camera();
    let mut r = Renderer::new(cam.clone(), &cfg.dictionary, seed).unwrap();
    let cal_frame = r
        .render_arena(&cfg, &[], &RenderOptions::default())
        .unwrap();
    let mut p = Pipeline::calibrate(&cfg, cam.intrinsics(), &cal_frame).unwrap();
    p.check_quality().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut found, mut total, mut se_pos, mut se_head, mut max_pos) =
        (0usize, 0usize, 0.0, 0.0, 0.0f64);
    for i in 0..frames {
        let truth = random_robots(&mut rng);
        let frame = r.render_arena(&cfg, &truth, &opts(i as u64)).unwrap();
        let out = p.process(&frame).unwrap();
        total += truth.len();
        for t in &truth {
            let Some(pose) = out.poses.iter().find(|q| q.robot_id == t.robot_id) else {
                continue;
            };
            found += 1;
            let e = (pose.x_m - t.x_m).hypot(pose.y_m - t.y_m) * 1000.0;
            max_pos = max_pos.max(e);
            se_pos += e * e;
            se_head += wrap_angle(pose.heading_rad - t.heading_rad)
                .to_degrees()
                .powi(2);
        }
    }
    let n = found.max(1) as f64;
    let acc = Accuracy {
        rate: found as f64 / total as f64,
        pos_rms_mm: (se_pos / n).sqrt(),
        heading_rms_deg: (se_head / n).sqrt(),
        max_pos_mm: max_pos,
    };
    eprintln!(
        "frames {frames}: detection {:.1} %, position RMS {:.2} mm (max {:.2}), heading RMS {:.3} deg",
        acc.rate * 100.0,
        acc.pos_rms_mm,
        acc.max_pos_mm,
        acc.heading_rms_deg
    );
    acc
}

#[test]
fn accuracy_on_clean_frames() {
    let acc = run_accuracy(20, |_| RenderOptions::default(), 11);
    assert!(acc.rate >= 0.99, "detection rate {}", acc.rate);
    assert!(acc.pos_rms_mm < 5.0, "position RMS {} mm", acc.pos_rms_mm);
    assert!(
        acc.heading_rms_deg < 1.0,
        "heading RMS {} deg",
        acc.heading_rms_deg
    );
}

#[test]
fn accuracy_with_noise_blur_and_lighting() {
    let opts = |i: u64| RenderOptions {
        seed: 100 + i,
        noise_sigma: 8.0,
        blur_sigma: 1.5,
        gain: if i.is_multiple_of(2) { 0.75 } else { 1.15 },
        offset: if i.is_multiple_of(2) { 20.0 } else { -15.0 },
    };
    let acc = run_accuracy(20, opts, 12);
    assert!(acc.rate >= 0.95, "detection rate {}", acc.rate);
    assert!(acc.pos_rms_mm < 5.0, "position RMS {} mm", acc.pos_rms_mm);
    assert!(
        acc.heading_rms_deg < 1.0,
        "heading RMS {} deg",
        acc.heading_rms_deg
    );
}

#[test]
fn tracking_regions_match_full_frame_detection_on_moving_robots() {
    let cam = camera();
    let full_cfg = VisionConfig {
        tracking_roi_px: 0,
        ..config()
    };
    let track_cfg = VisionConfig {
        tracking_roi_px: 160,
        full_detect_every: 10,
        ..config()
    };
    let mut r = Renderer::new(cam.clone(), &full_cfg.dictionary, 21).unwrap();
    let cal = r
        .render_arena(&full_cfg, &[], &RenderOptions::default())
        .unwrap();
    let mut full = Pipeline::calibrate(&full_cfg, cam.intrinsics(), &cal).unwrap();
    let mut tracked = Pipeline::calibrate(&track_cfg, cam.intrinsics(), &cal).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut robots = random_robots(&mut rng);
    let mut n_tracked = 0;
    for i in 0..12 {
        // 0.3 m/s and 90 deg/s at 20 fps.
        for rb in &mut robots {
            rb.x_m += 0.015 * rb.heading_rad.cos();
            rb.y_m += 0.015 * rb.heading_rad.sin();
            rb.heading_rad = wrap_angle(rb.heading_rad + 0.08);
        }
        let opts = RenderOptions {
            seed: i,
            noise_sigma: 3.0,
            blur_sigma: 0.7,
            ..Default::default()
        };
        let frame = r.render_arena(&full_cfg, &robots, &opts).unwrap();
        let a = full.process(&frame).unwrap();
        let b = tracked.process(&frame).unwrap();
        assert!(a.full_frame);
        n_tracked += usize::from(!b.full_frame);
        assert_eq!(a.poses.len(), 4);
        assert_eq!(b.poses.len(), 4, "frame {i}");
        for (p, q) in a.poses.iter().zip(&b.poses) {
            assert_eq!(p.robot_id, q.robot_id);
            let d = (p.x_m - q.x_m).hypot(p.y_m - q.y_m);
            assert!(d < 5e-4, "frame {i}: {p:?} vs {q:?}");
        }
    }
    // Frame 0 and frame 10 are full detections.
    assert_eq!(n_tracked, 10);
}

#[test]
fn homography_calibration_round_trip_and_reestimation() {
    let cfg = config();
    let cam = camera();
    let mut r = Renderer::new(cam.clone(), &cfg.dictionary, 3).unwrap();
    let frame = r
        .render_arena(&cfg, &[], &RenderOptions::default())
        .unwrap();
    let mut p = Pipeline::calibrate(&cfg, cam.intrinsics(), &frame).unwrap();
    let a = p.arena().clone();
    eprintln!(
        "report {:?}, nadir {:?}, height {:.4}",
        a.report, a.nadir_m, a.estimated_camera_height_m
    );
    assert!(
        a.report.rms_px < 0.75 && a.report.rms_mm < 1.2,
        "{:?}",
        a.report
    );
    assert_eq!(a.report.per_marker.len(), 4);
    // Nadir of the tilted camera, and its height.
    assert!(
        (a.nadir_m[0] - 1.02).hypot(a.nadir_m[1] - 0.985) < 0.02,
        "nadir {:?}",
        a.nadir_m
    );
    assert!((a.estimated_camera_height_m - 1.0).abs() < 0.02);
    // Floor points: true ideal pixel -> arena and back.
    let mut worst: f64 = 0.0;
    for i in 0..=8 {
        for j in 0..=8 {
            let q = [0.1 + 0.225 * i as f64, 0.1 + 0.225 * j as f64];
            let m = a.image_to_floor(cam.project_ideal([q[0], q[1], 0.0]));
            worst = worst.max((m[0] - q[0]).hypot(m[1] - q[1]));
            let back = a.image_to_floor(a.floor_to_image(q));
            assert!((back[0] - q[0]).hypot(back[1] - q[1]) < 1e-9);
        }
    }
    assert!(worst < 0.002, "worst floor error {worst} m");
    // Camera bumped: re-estimation on demand follows it.
    let moved = SyntheticCamera {
        position_m: [0.98, 1.01, 1.0],
        yaw_deg: -1.0,
        ..camera()
    };
    let mut r2 = Renderer::new(moved.clone(), &cfg.dictionary, 3).unwrap();
    let f2 = r2
        .render_arena(&cfg, &[], &RenderOptions::default())
        .unwrap();
    let probe = [1.5, 0.5];
    let before = p
        .arena()
        .image_to_floor(moved.project_ideal([probe[0], probe[1], 0.0]));
    assert!((before[0] - probe[0]).hypot(before[1] - probe[1]) > 0.01);
    let after = p
        .recalibrate(&f2)
        .unwrap()
        .image_to_floor(moved.project_ideal([probe[0], probe[1], 0.0]));
    assert!(
        (after[0] - probe[0]).hypot(after[1] - probe[1]) < 0.002,
        "{after:?}"
    );
}

#[test]
fn quality_gate_refuses_wrong_intrinsics() {
    let cfg = config();
    let cam = camera();
    let mut r = Renderer::new(cam.clone(), &cfg.dictionary, 4).unwrap();
    let frame = r
        .render_arena(&cfg, &[], &RenderOptions::default())
        .unwrap();
    let mut wrong = cam.intrinsics();
    wrong.dist_coeffs = vec![0.0; 5];
    wrong.camera_matrix[0][2] += 40.0;
    let p = Pipeline::calibrate(&cfg, wrong, &frame).unwrap();
    let err = p.check_quality().unwrap_err();
    assert!(
        matches!(err, CameraCalibrationError::QualityGate(_)),
        "{err}"
    );
    eprintln!("{err}");
    // Right intrinsics but a poor intrinsics calibration RMS: refused as well.
    let mut poor = cam.intrinsics();
    poor.rms_px = 2.5;
    let p = Pipeline::calibrate(&cfg, poor, &frame).unwrap();
    let err = p.check_quality().unwrap_err().to_string();
    assert!(err.contains("intrinsics RMS"), "{err}");
    Pipeline::calibrate(&cfg, cam.intrinsics(), &frame)
        .unwrap()
        .check_quality()
        .unwrap();
    // Missing corner marker: a clear error.
    let mut cfg2 = cfg.clone();
    cfg2.corners[2].marker_id = 44;
    let err = Pipeline::calibrate(&cfg2, cam.intrinsics(), &frame).unwrap_err();
    assert!(err.to_string().contains("44"), "{err}");
}

/// Ten views of a planar board bitmap: tilted up to 45 degrees, spread over the image.
fn board_views(r: &Renderer, board: &Mat, m_per_px: f64) -> Vec<Mat> {
    let (bw, bh) = (
        board.cols() as f64 * m_per_px,
        board.rows() as f64 * m_per_px,
    );
    let poses = [
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.55),
        (25.0, 0.0, 10.0, -0.25, -0.15, 0.6),
        (-25.0, 10.0, -5.0, 0.25, 0.15, 0.6),
        (0.0, 30.0, 20.0, -0.3, 0.2, 0.65),
        (10.0, -30.0, -15.0, 0.3, -0.2, 0.65),
        (-20.0, -20.0, 30.0, -0.35, -0.3, 0.7),
        (20.0, 20.0, -30.0, 0.35, 0.3, 0.7),
        (15.0, -15.0, 45.0, 0.0, 0.35, 0.6),
        (-15.0, 15.0, -45.0, 0.0, -0.35, 0.6),
        (30.0, 0.0, 0.0, 0.45, 0.0, 0.65),
    ];
    poses
        .iter()
        .enumerate()
        .map(|(i, &(ax, ay, az, ox, oy, z))| {
            let rot = nalgebra::Rotation3::from_euler_angles(
                f64::to_radians(ax),
                f64::to_radians(ay),
                f64::to_radians(az),
            );
            let rm = *rot.matrix();
            // Board centre at (ox, oy, 1) * z in camera coordinates.
            let centre = rm * nalgebra::Vector3::new(bw / 2.0, bh / 2.0, 0.0);
            let t = [ox * z - centre[0], oy * z - centre[1], z - centre[2]];
            let opts = RenderOptions {
                seed: i as u64,
                noise_sigma: 2.0,
                blur_sigma: 0.6,
                ..Default::default()
            };
            r.render_board(board, m_per_px, &rm, t, &opts).unwrap()
        })
        .collect()
}

fn check_intrinsics(intr: &Intrinsics, cam: &SyntheticCamera) {
    let (fx, fy) = intr.focal();
    eprintln!("intrinsics {intr:?}");
    assert!((fx / cam.focal_px - 1.0).abs() < 0.03, "fx {fx}");
    assert!((fy / cam.focal_px - 1.0).abs() < 0.03, "fy {fy}");
    assert!(intr.rms_px < 0.5, "rms {}", intr.rms_px);
    assert!(
        (intr.dist_coeffs[0] - cam.k1).abs() < 0.03,
        "k1 {}",
        intr.dist_coeffs[0]
    );
}

#[test]
fn chessboard_intrinsics_recover_focal_length() {
    let cam = camera();
    let r = Renderer::new(cam.clone(), "4x4_50", 5).unwrap();
    let inner = (9, 6);
    let sq_px = 40;
    let board = chessboard_image(inner, sq_px).unwrap();
    let square_m = 0.04;
    let images = board_views(&r, &board, square_m / sq_px as f64);
    let intr = calibrate_chessboard(&images, inner, square_m).unwrap();
    check_intrinsics(&intr, &cam);
    // JSON round trip.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("intrinsics.json");
    intr.save_json(&path).unwrap();
    assert_eq!(Intrinsics::load_json(&path).unwrap(), intr);
}

#[test]
fn charuco_intrinsics_recover_focal_length() {
    let cam = camera();
    let r = Renderer::new(cam.clone(), "4x4_50", 5).unwrap();
    let (squares, square_m, marker_m, sq_px) = ((7, 5), 0.06, 0.045, 60);
    let dict = opencv::aruco::get_predefined_dictionary_i32(0).unwrap();
    let mut board = opencv::aruco::CharucoBoard::create(
        squares.0,
        squares.1,
        square_m as f32,
        marker_m as f32,
        &dict,
    )
    .unwrap();
    let mut img = Mat::default();
    let margin = sq_px / 2;
    let size = opencv::core::Size::new(
        squares.0 * sq_px + 2 * margin,
        squares.1 * sq_px + 2 * margin,
    );
    board.draw(size, &mut img, margin, 1).unwrap();
    let images = board_views(&r, &img, square_m / sq_px as f64);
    let intr = calibrate_charuco(&images, squares, square_m, marker_m, 0).unwrap();
    check_intrinsics(&intr, &cam);
}

#[test]
fn unknown_marker_ids_are_ignored_and_counted() {
    let cfg = config();
    let cam = camera();
    let mut r = Renderer::new(cam.clone(), &cfg.dictionary, 6).unwrap();
    let truth = [RobotTruth {
        robot_id: 1,
        x_m: 0.8,
        y_m: 1.1,
        heading_rad: 0.3,
    }];
    let mut markers = scene_markers(&cfg, &truth).unwrap();
    markers.push(SceneMarker {
        id: 17,
        centre_m: [1.4, 0.7],
        heading_rad: -0.5,
        height_m: 0.1,
        size_m: cfg.marker_size_m,
    });
    let frame = r.render(&markers, &RenderOptions::default()).unwrap();
    let mut p = Pipeline::calibrate(&cfg, cam.intrinsics(), &frame).unwrap();
    let out = p.process(&frame).unwrap();
    assert_eq!(out.unknown_ids, 1);
    assert!(out.detections.iter().all(|d| d.id != 17));
    assert_eq!(out.poses.len(), 1);
    assert!(
        p.detector().stats().unknown_ids >= 2,
        "calibration frame + processed frame"
    );
}

#[test]
fn capture_from_missing_device_or_file_is_a_clear_error() {
    let mut cfg = VisionConfig {
        source: CaptureSource::Device(93),
        ..Default::default()
    };
    let e = Capture::from_config(&cfg).unwrap_err();
    assert!(matches!(e, CaptureError::DeviceNotFound(93)), "{e}");
    assert!(e.to_string().contains("camera device 93"));
    cfg.source = CaptureSource::File("/no/such/arena.mp4".into());
    let e = Capture::from_config(&cfg).unwrap_err();
    assert!(matches!(e, CaptureError::FileNotFound(_)), "{e}");
}

/// A live source replaying queued frames, then delivering nothing (a camera that stopped).
struct Replay(std::collections::VecDeque<Mat>);

impl FrameSource for Replay {
    fn read_frame(&mut self, into: &mut Mat) -> Result<bool, CaptureError> {
        match self.0.pop_front() {
            Some(m) => {
                *into = m;
                Ok(true)
            }
            None => Ok(false),
        }
    }
    fn is_finite(&self) -> bool {
        false
    }
}

#[test]
fn capture_skips_and_counts_wrong_size_and_corrupt_frames_then_reports_stall() {
    let good = Mat::new_rows_cols_with_default(120, 160, CV_8UC3, Scalar::all(90.0)).unwrap();
    let wrong = Mat::new_rows_cols_with_default(60, 80, CV_8UC3, Scalar::all(90.0)).unwrap();
    let corrupt = Mat::new_rows_cols_with_default(120, 160, CV_32FC1, Scalar::all(0.5)).unwrap();
    let frames = [
        good.clone(),
        wrong.clone(),
        corrupt,
        good.clone(),
        wrong,
        Mat::default(),
        good,
    ];
    let src = Replay(frames.into_iter().collect());
    let stall = Duration::from_millis(250);
    let mut cap = Capture::with_source(src, "replay".into(), (160, 120), stall, stall).unwrap();
    let (mut got, mut skipped) = (Vec::new(), Vec::new());
    let start = Instant::now();
    let stalled_after = loop {
        match cap.next_event().unwrap() {
            CaptureEvent::Frame(f) => got.push(f),
            CaptureEvent::Skipped(s) => skipped.push(s),
            CaptureEvent::Stalled { since_last } => break since_last,
            CaptureEvent::EndOfStream => panic!("a live source does not end"),
        }
    };
    assert_eq!(got.len(), 3);
    assert!(got
        .windows(2)
        .all(|w| w[0].captured_at <= w[1].captured_at && w[0].seq + 1 == w[1].seq));
    let wrong_size = SkipReason::WrongSize {
        width: 80,
        height: 60,
    };
    assert_eq!(
        skipped,
        vec![
            wrong_size,
            SkipReason::Corrupt,
            wrong_size,
            SkipReason::Corrupt
        ]
    );
    let s = cap.stats();
    assert_eq!((s.frames, s.wrong_size, s.corrupt, s.stalls), (3, 2, 2, 1));
    // Detected within the 250 ms budget (plus scheduling slack).
    assert!(
        stalled_after >= stall && stalled_after < Duration::from_millis(400),
        "{stalled_after:?}"
    );
    assert!(start.elapsed() < Duration::from_secs(1));
}

#[test]
fn capture_reads_an_image_sequence_file_source() {
    let dir = tempfile::tempdir().unwrap();
    let cam = SyntheticCamera {
        width: 160,
        height: 120,
        focal_px: 62.0,
        ..Default::default()
    };
    let cfg0 = VisionConfig::default();
    let mut r = Renderer::new(cam, &cfg0.dictionary, 7).unwrap();
    let good = r
        .render_arena(&cfg0, &[], &RenderOptions::default())
        .unwrap();
    for i in 0..3 {
        let path = dir.path().join(format!("frame_{i:03}.png"));
        opencv::imgcodecs::imwrite(path.to_str().unwrap(), &good, &Vector::new()).unwrap();
    }
    let mut cfg = VisionConfig {
        source: CaptureSource::File(dir.path().join("frame_%03d.png")),
        resolution: [160, 120],
        ..Default::default()
    };
    let mut cap = Capture::from_config(&cfg).unwrap();
    let mut n = 0;
    while let Some(f) = cap.next_frame().unwrap() {
        assert_eq!((f.image.cols(), f.image.rows()), (160, 120));
        n += 1;
    }
    assert_eq!(n, 3);
    assert!(matches!(
        cap.next_event().unwrap(),
        CaptureEvent::EndOfStream
    ));
    // The same files at another configured resolution: every frame skipped and counted.
    cfg.resolution = [1600, 1200];
    let mut cap = Capture::from_config(&cfg).unwrap();
    assert!(cap.next_frame().unwrap().is_none());
    assert_eq!(cap.stats().wrong_size, 3);
}
