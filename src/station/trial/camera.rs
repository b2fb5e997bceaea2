//! The trial's side of the camera: stall and recovery events from the camera source, written
//! to the event log (`events.jsonl`) with the camera's tick, and the stall policy applied —
//! every robot is commanded to stop at once; under `continue_virtual` the robots also leave
//! the swarm (their references go on as virtual agents) until frames return, while under
//! `stop_and_pause` the camera parks the tick so the trial does not advance. Also hands the
//! camera view to the operator API.

use actix::prelude::*;

use super::Supervisor;
use crate::config::StallPolicy;
use crate::recording::Event;
use crate::station::camera::events::CameraEvent;
use crate::station::camera::view::CameraView;

/// Ask for the camera view slot.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "CameraView")]
pub struct GetCameraView;

impl Supervisor {
    /// Robots are out of the swarm while a `continue_virtual` stall lasts.
    pub(super) fn camera_excludes_robots(&self) -> bool {
        self.camera_stalled && self.cfg.camera.stall_policy == StallPolicy::ContinueVirtual
    }
}

impl StreamHandler<CameraEvent> for Supervisor {
    fn handle(&mut self, ev: CameraEvent, _: &mut Context<Self>) {
        match ev {
            CameraEvent::Stalled { tick, waited_ms } => {
                self.camera_stalled = true;
                self.run.counters.camera_stalls += 1;
                let stopped: Vec<u16> = self
                    .links
                    .iter()
                    .map(|(id, l)| {
                        l.addr.stop();
                        *id
                    })
                    .collect();
                let stall = Event::CameraStall {
                    waited_ms: (waited_ms * 10.0).round() / 10.0,
                    timeout_ms: self.cfg.camera.stall_timeout_ms,
                    policy: self.cfg.camera.stall_policy,
                    robots_stopped: stopped,
                };
                self.event_at(tick, stall);
            }
            CameraEvent::Recovered { tick, stalled_ms } => {
                self.camera_stalled = false;
                let stalled_ms = (stalled_ms * 10.0).round() / 10.0;
                self.event_at(tick, Event::CameraRecovered { stalled_ms });
            }
        }
    }

    /// The camera source went away (or never reports): nothing to stop.
    fn finished(&mut self, _: &mut Context<Self>) {}
}

impl Handler<GetCameraView> for Supervisor {
    type Result = MessageResult<GetCameraView>;
    fn handle(&mut self, _: GetCameraView, _: &mut Context<Self>) -> Self::Result {
        MessageResult(self.camera_view.clone())
    }
}
