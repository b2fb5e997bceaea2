//! Which camera runs: [`start_camera`] starts the source named by `camera.source`.

use std::time::Duration;

use actix::prelude::*;

use super::poses::PoseCamera;
use super::sim::SimCamera;
use super::{Observe, SimWorld};

/// Starts the configured camera source: the simulated tracker, the pose streams
/// ([`PoseCamera`]), or (feature `vision`) the synthetic / device / file / url camera of
/// [`super::vision`]. Without the feature a
/// vision source is a configuration error naming the fix.
/// `hooks` take the vision camera's stall events and annotated view.
pub fn start_camera(
    cfg: &crate::config::Config,
    world: SimWorld,
    wait: Duration,
    time_unit_s: f64,
    hooks: super::events::CameraHooks,
) -> Result<Recipient<Observe>, crate::station::LifecycleError> {
    use crate::config::CameraSource;
    match cfg.camera.source {
        CameraSource::Simulated => {
            let _ = (time_unit_s, hooks);
            Ok(SimCamera::new(world, cfg.camera.clone(), cfg.seed, wait)
                .start()
                .recipient())
        }
        CameraSource::Poses => {
            let _ = hooks;
            let fresh = Duration::from_millis(cfg.camera.stall_timeout_ms);
            let realtime = cfg.station.mode == crate::config::ClockMode::Realtime;
            Ok(
                PoseCamera::new(world, wait, fresh, realtime.then_some(time_unit_s))
                    .start()
                    .recipient(),
            )
        }
        #[cfg(feature = "vision")]
        _ => super::vision::start(cfg, world, wait, time_unit_s, hooks)
            .map(|(addr, _stats)| addr.recipient()),
        #[cfg(not(feature = "vision"))]
        other => Err(crate::station::LifecycleError::Config(format!(
            "camera.source = \"{}\" needs swarmlab built with `--features vision` \
             (system OpenCV: scripts/install-vision-deps.sh); this binary has only the \
             simulated camera",
            other.as_str()
        ))),
    }
}
