//! Station trial with the synthetic vision camera: rendered frames through the real ArUco pipeline steer two robots in lockstep.
#![cfg(feature = "vision")]

mod common;

use swarmlab::station::trial::Lifecycle;
use swarmlab::station::StationHandle;

/// 12 lockstep ticks at 1600 x 1200 (the expensive part: one render + detection per tick).
#[test]
fn synthetic_camera_lockstep_trial_tracks_two_robots_within_millimetres() {
    let cfg = common::lockstep(
        12,
        &[
            "robots.ids=[1,2]",
            "robots.initial=[]",
            "camera.source=\"synthetic\"",
            "camera.synthetic_resolution=[1600,1200]",
            // pass-through estimator: the estimate is the camera's measurement
            "camera.alpha=1.0",
            "camera.beta=0.0",
        ],
    );
    let st = StationHandle::start(cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let s = st.run_trial(Some(dir.path().join("v"))).unwrap();
    let errors = st.world.truth_errors();
    st.shutdown();
    assert_eq!(s.state, Lifecycle::Completed, "{:?}", s.error);
    assert_eq!(s.lockstep_ack_timeouts, 0);
    assert!(errors.frames >= 12, "{errors:?}");
    assert_eq!(errors.robots_seen, errors.robots_truth, "{errors:?}");
    assert!(errors.robots_seen >= 2 * 12, "{errors:?}");
    assert!(errors.pos_max_m < 0.004, "{errors:?}");
    assert!(errors.pos_rms_m() < 0.002, "{errors:?}");
    assert!(errors.heading_max_rad < 1.5f64.to_radians(), "{errors:?}");
    for r in &s.robots {
        assert_eq!(
            r.track,
            Some(swarmlab::station::estimator::TrackStatus::Tracked),
            "{r:?}"
        );
    }
}

#[test]
fn bad_vision_config_is_a_clear_error_at_start() {
    let cfg = common::lockstep(
        2,
        &[
            "camera.source=\"synthetic\"",
            "camera.vision_config=\"/nonexistent/vision.toml\"",
        ],
    );
    let e = StationHandle::start(cfg).unwrap_err().to_string();
    assert!(e.contains("camera.vision_config"), "{e}");
}

#[test]
fn missing_device_is_a_clear_error_at_start() {
    let cfg = common::lockstep(
        2,
        &[
            "camera.source=\"file\"",
            "camera.path=\"/nonexistent/video.mp4\"",
        ],
    );
    // a real source needs the camera's intrinsics before it opens the source, so the start
    // stops at the missing intrinsics file, not at the missing video
    let e = StationHandle::start(cfg).unwrap_err().to_string();
    assert!(
        e.contains("no intrinsics_file configured: run `swarmlab calibrate intrinsics` first"),
        "{e}"
    );
}
