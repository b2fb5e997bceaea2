//! Operator interventions in a running trial: pause and resume, resuming a robot held by the
//! e-stop latch, and the scratch state a live change is checked on (a child of
//! `trial::api`, so these handlers see its state).

use std::sync::Arc;
use std::time::Instant;

use actix::prelude::*;

use super::{ended, Lifecycle, Trial};
use crate::model::StationError;
use crate::station::live_check::Scratch;

/// Let a robot stopped by `StopRobot` or the e-stop drive again.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<(), StationError>")]
pub struct ResumeRobot(pub u16);

/// Pause (`true`) or resume (`false`) the running trial: while paused its tick is held, so
/// the clock waits and time stands still; robots are stopped, the swarm does not move and
/// nothing is recorded. Answered with the tick it paused or resumed at.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<u64, StationError>")]
pub struct ApiPause(pub bool);

/// The running configuration, positions and time a live change is tried against.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<Scratch, StationError>")]
pub struct GetScratch;

impl Trial {
    /// Hook at the arrival of a tick: a paused trial keeps it (unanswered, so the clock does
    /// not advance) and `None` tells the caller to do nothing now.
    pub(in crate::station) fn api_hold(
        &mut self,
        tick: crate::station::clock::Tick,
    ) -> Option<crate::station::clock::Tick> {
        if self.api.paused && self.in_flight.is_none() {
            self.api.held_tick = Some(tick);
            return None;
        }
        Some(tick)
    }

    /// Answers a held tick so the clock is free (on stop).
    pub(super) fn release_held(&mut self) {
        self.api.paused = false;
        if let Some(t) = self.api.held_tick.take() {
            self.clock
                .do_send(crate::station::clock::TickDone { seq: t.seq });
        }
    }
}

impl Handler<ApiPause> for Trial {
    type Result = Result<u64, StationError>;
    fn handle(&mut self, m: ApiPause, ctx: &mut Context<Self>) -> Self::Result {
        if self.state != Lifecycle::Running {
            return Err(ended());
        }
        if self.api.paused == m.0 {
            let what = if m.0 { "already paused" } else { "not paused" };
            return Err(StationError::Conflict(format!("the trial is {what}")));
        }
        self.api.paused = m.0;
        self.clock.do_send(crate::station::clock::PauseClock(m.0));
        if m.0 {
            for l in self.links.values() {
                l.addr.stop();
            }
            self.event("pause", serde_json::json!({}), true);
        } else {
            self.event("resume", serde_json::json!({}), true);
            if let Some(mut t) = self.api.held_tick.take() {
                // it runs now: latency counts from here, not from when it was held
                t.fired_at = Instant::now();
                t.deadline = t.fired_at;
                ctx.notify(t);
            }
        }
        if let Some(tx) = &self.api.frames {
            let mut f = (**tx.borrow()).clone();
            f.paused = m.0;
            tx.send_replace(Arc::new(f));
        }
        Ok(self.tick)
    }
}

impl Handler<ResumeRobot> for Trial {
    type Result = Result<(), StationError>;
    fn handle(&mut self, m: ResumeRobot, _: &mut Context<Self>) -> Self::Result {
        if !self.slots.iter().any(|s| s.id == m.0) {
            return Err(StationError::NotFound {
                what: "robot",
                id: m.0.to_string(),
            });
        }
        if !self.api.held.remove(&m.0) {
            return Err(StationError::Conflict(format!("robot {} is not held", m.0)));
        }
        // it rejoins the swarm at its next tick (trial_tick.rs checks `held`)
        self.event("robot_resumed", serde_json::json!({ "robot": m.0 }), true);
        Ok(())
    }
}

impl Handler<GetScratch> for Trial {
    type Result = Result<Scratch, StationError>;
    fn handle(&mut self, _: GetScratch, _: &mut Context<Self>) -> Self::Result {
        if !self.live() {
            return Err(ended());
        }
        Ok(Scratch {
            cfg: Box::new(self.cfg.clone()),
            positions: self.positions.clone(),
            t: self.t,
        })
    }
}
