//! `swarmlab calibrate intrinsics`: board images to an intrinsics JSON (needs feature `vision`).

use super::cli::{BoardArg, IntrinsicsArgs};
use swarmlab::config::ConfigError;

fn check(args: &IntrinsicsArgs) -> Result<(), ConfigError> {
    let bad = |key: &str, reason: String| ConfigError::Invalid {
        key: key.into(),
        reason,
    };
    let min = if args.board == BoardArg::Chessboard {
        2
    } else {
        3
    };
    if args.cols < min || args.rows < min {
        return Err(bad(
            "--cols/--rows",
            format!("must be at least {min}, got {} x {}", args.cols, args.rows),
        ));
    }
    if !(args.square_m.is_finite() && args.square_m > 0.0) {
        return Err(bad(
            "--square-m",
            format!("must be > 0, got {}", args.square_m),
        ));
    }
    if args.board == BoardArg::Charuco
        && !(args.marker_m.is_finite() && args.marker_m > 0.0 && args.marker_m < args.square_m)
    {
        return Err(bad(
            "--marker-m",
            format!("must be in (0, --square-m), got {}", args.marker_m),
        ));
    }
    Ok(())
}

/// Runs the calibration and writes the JSON; prints the RMS reprojection error.
#[cfg(feature = "vision")]
pub fn intrinsics(args: &IntrinsicsArgs) -> anyhow::Result<()> {
    use swarmlab::vision::calibrate::images::{calibrate_dir, Board};
    check(args)?;
    let board = match args.board {
        BoardArg::Chessboard => Board::Chessboard {
            inner: (args.cols, args.rows),
            square_m: args.square_m,
        },
        BoardArg::Charuco => Board::Charuco {
            squares: (args.cols, args.rows),
            square_m: args.square_m,
            marker_m: args.marker_m,
            dictionary: swarmlab::vision::config::dictionary_id(&args.dictionary)
                .map_err(|e| ConfigError::Invalid {
                    key: "--dictionary".into(),
                    reason: e.to_string(),
                })?
                .0,
        },
    };
    let i = calibrate_dir(&args.images, board)?;
    i.save_json(&args.out)?;
    let (fx, fy) = i.focal();
    println!(
        "intrinsics {}x{}: fx {:.1} fy {:.1} px, RMS reprojection {:.3} px -> {}",
        i.image_size[0],
        i.image_size[1],
        fx,
        fy,
        i.rms_px,
        args.out.display()
    );
    Ok(())
}

/// Without the `vision` feature: a clear error.
#[cfg(not(feature = "vision"))]
pub fn intrinsics(args: &IntrinsicsArgs) -> anyhow::Result<()> {
    check(args)?;
    anyhow::bail!(
        "calibrate intrinsics --images {} --dictionary {} --out {}: needs swarmlab built with \
         `--features vision` (system OpenCV: scripts/install-vision-deps.sh)",
        args.images.display(),
        args.dictionary,
        args.out.display()
    )
}
