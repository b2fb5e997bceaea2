//! Operator interventions in a running trial: pause and resume, resuming a robot held by the
//! e-stop latch, and the scratch state a live change is checked on (a child of
//! `trial::api`, so these handlers see its state).

use std::sync::Arc;
use std::time::Instant;

use actix::prelude::*;

use super::{ended, Lifecycle, Supervisor};
use crate::model::StationError;
use crate::recording::Event;
use crate::station::live_check::Scratch;

/// Let a robot held by `StopRobot` or the e-stop drive again (refused while the e-stop is
/// latched).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<(), StationError>")]
pub struct ResumeRobot(pub u16);

/// Pause (`true`) or resume (`false`) the running trial: while paused its tick is parked, so
/// the clock waits and time stands still; robots are stopped, the swarm does not move and
/// nothing is recorded. Answered with the tick it paused or resumed at.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<u64, StationError>")]
pub struct ApiPause(pub bool);

/// The running configuration, positions and time a live change is tried against.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Result<Scratch, StationError>")]
pub struct GetScratch;

impl Supervisor {
    /// Hook at the arrival of a tick: a paused trial parks it (unanswered, so the clock does
    /// not advance) and `None` tells the caller to do nothing now.
    pub(in crate::station) fn park_if_paused(
        &mut self,
        tick: crate::station::clock::Tick,
    ) -> Option<crate::station::clock::Tick> {
        if self.run.api.paused && self.run.in_flight.is_none() {
            self.run.api.parked_tick = Some(tick);
            return None;
        }
        Some(tick)
    }

    /// Answers the parked tick so the clock is free (on stop).
    pub(super) fn release_parked(&mut self) {
        self.run.api.paused = false;
        if let Some(t) = self.run.api.parked_tick.take() {
            self.clock
                .do_send(crate::station::clock::TickDone { seq: t.seq });
        }
    }
}

impl Handler<ApiPause> for Supervisor {
    type Result = Result<u64, StationError>;
    fn handle(&mut self, m: ApiPause, ctx: &mut Context<Self>) -> Self::Result {
        if self.run.state != Lifecycle::Running {
            return Err(ended());
        }
        if self.run.api.paused == m.0 {
            let what = if m.0 { "already paused" } else { "not paused" };
            return Err(StationError::Conflict(format!("the trial is {what}")));
        }
        self.run.api.paused = m.0;
        self.clock.do_send(crate::station::clock::PauseClock(m.0));
        if m.0 {
            for l in self.links.values() {
                l.addr.stop();
            }
            self.event(Event::Pause {});
        } else {
            self.event(Event::Resume {});
            if let Some(mut t) = self.run.api.parked_tick.take() {
                // it runs now: latency counts from here, not from when it was parked
                t.fired_at = Instant::now();
                t.deadline = t.fired_at;
                ctx.notify(t);
            }
        }
        if let Some(tx) = &self.frames {
            let mut f = (**tx.borrow()).clone();
            f.paused = m.0;
            tx.send_replace(Arc::new(f));
        }
        Ok(self.run.tick)
    }
}

impl Handler<ResumeRobot> for Supervisor {
    type Result = Result<(), StationError>;
    fn handle(&mut self, m: ResumeRobot, _: &mut Context<Self>) -> Self::Result {
        if !self.slots.iter().any(|s| s.id == m.0) {
            return Err(StationError::NotFound {
                what: "robot",
                id: m.0.to_string(),
            });
        }
        self.latches.resume(m.0)?;
        tracing::info!(robot = m.0, "robot resumed");
        // it rejoins the swarm at its next tick (the tick's drive stage checks the latches)
        self.event(Event::RobotResumed { robot: m.0 });
        Ok(())
    }
}

impl Handler<GetScratch> for Supervisor {
    type Result = Result<Scratch, StationError>;
    fn handle(&mut self, _: GetScratch, _: &mut Context<Self>) -> Self::Result {
        if !self.run.live() {
            return Err(ended());
        }
        Ok(Scratch {
            cfg: Box::new(self.cfg.clone()),
            positions: self.run.positions.clone(),
            t: self.run.t,
        })
    }
}
