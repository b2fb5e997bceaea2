//! `swarmlab calibrate intrinsics` on rendered chessboard images written to a directory.
#![cfg(feature = "vision")]

mod common;

use opencv::core::Vector;
use opencv::imgcodecs;
use opencv::prelude::*;
use swarmlab::vision::synthetic::chessboard_image;
use swarmlab::vision::{Intrinsics, RenderOptions, Renderer, SyntheticCamera};

#[test]
fn calibrate_intrinsics_cli_writes_json_close_to_the_true_camera() {
    let cam = SyntheticCamera {
        width: 800,
        height: 600,
        focal_px: 420.0,
        ..Default::default()
    };
    let r = Renderer::new(cam.clone(), "4x4_50", 5).unwrap();
    let (inner, sq_px, square_m) = ((9, 6), 40, 0.04);
    let board = chessboard_image(inner, sq_px).unwrap();
    let m_per_px = square_m / f64::from(sq_px);
    let (bw, bh) = (
        f64::from(board.cols()) * m_per_px,
        f64::from(board.rows()) * m_per_px,
    );
    let dir = tempfile::tempdir().unwrap();
    let poses = [
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.7),
        (25.0, 0.0, 10.0, -0.2, -0.1, 0.7),
        (-25.0, 10.0, -5.0, 0.2, 0.1, 0.7),
        (0.0, 30.0, 20.0, -0.25, 0.15, 0.75),
        (10.0, -30.0, -15.0, 0.25, -0.15, 0.75),
        (-20.0, -20.0, 30.0, -0.3, -0.2, 0.8),
        (20.0, 20.0, -30.0, 0.3, 0.2, 0.8),
    ];
    for (i, &(ax, ay, az, ox, oy, z)) in poses.iter().enumerate() {
        let rm = *nalgebra::Rotation3::from_euler_angles(
            f64::to_radians(ax),
            f64::to_radians(ay),
            f64::to_radians(az),
        )
        .matrix();
        let c = rm * nalgebra::Vector3::new(bw / 2.0, bh / 2.0, 0.0);
        let t = [ox * z - c[0], oy * z - c[1], z - c[2]];
        let img = r
            .render_board(&board, m_per_px, &rm, t, &RenderOptions::default())
            .unwrap();
        let path = dir.path().join(format!("view{i}.png"));
        assert!(imgcodecs::imwrite(&path.to_string_lossy(), &img, &Vector::new()).unwrap());
    }
    std::fs::write(dir.path().join("notes.txt"), "not an image").unwrap();
    let out = dir.path().join("intrinsics.json");
    let o = common::run(&[
        "calibrate",
        "intrinsics",
        "--images",
        &dir.path().to_string_lossy(),
        "--board",
        "chessboard",
        "--cols",
        "9",
        "--rows",
        "6",
        "--square-m",
        "0.04",
        "--out",
        &out.to_string_lossy(),
    ]);
    assert!(o.status.success(), "{}", common::stderr(&o));
    let i = Intrinsics::load_json(&out).unwrap();
    assert_eq!(i.image_size, [800, 600]);
    assert!((i.focal().0 / cam.focal_px - 1.0).abs() < 0.03, "{i:?}");
    assert!(i.rms_px < 0.5, "{i:?}");

    let empty = tempfile::tempdir().unwrap();
    let o = common::run(&[
        "calibrate",
        "intrinsics",
        "--images",
        &empty.path().to_string_lossy(),
        "--board",
        "charuco",
        "--out",
        &out.to_string_lossy(),
    ]);
    assert!(!o.status.success());
    assert!(
        common::stderr(&o).contains("no images"),
        "{}",
        common::stderr(&o)
    );
}
