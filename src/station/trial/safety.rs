//! The station's safety latches, which outlive every trial: robots held by the operator (or
//! by the e-stop) and the e-stop latch itself. Each invariant is enforced here, in one place:
//!
//! - a held robot receives only `stop` until it is resumed, in this trial and every later one
//!   (the stepper treats it as inactive: stopped, kept as an obstacle, its reference virtual);
//! - a latched e-stop refuses everything that would move a robot (a trial start, a robot's
//!   resume, a motor calibration) with a conflict until it is reset; resetting it keeps the
//!   robots it held held, each until its own resume;
//! - calibration and trials exclude each other ([`Latches::may_move`] with what is going on).

use std::collections::BTreeSet;

use crate::model::{EstopState, StationError};

/// Holds and the e-stop latch (one per station).
#[derive(Debug, Default)]
pub struct Latches {
    held: BTreeSet<u16>,
    estop: EstopState,
}

/// What a request that would move robots is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Motion {
    /// A trial is prepared or started.
    TrialStart,
    /// One robot resumes.
    Resume(u16),
    /// One robot's motors are calibrated (its wheels spin).
    Calibrate(u16),
}

impl Latches {
    /// The robot is held: it receives only `stop`.
    pub fn held(&self, id: u16) -> bool {
        self.held.contains(&id)
    }

    /// Every held robot.
    pub fn held_ids(&self) -> &BTreeSet<u16> {
        &self.held
    }

    /// Holds `id`; true when it was not held before.
    pub fn hold(&mut self, id: u16) -> bool {
        self.held.insert(id)
    }

    /// Lets a held robot drive again (refused while the e-stop is latched or if it is not held).
    pub fn resume(&mut self, id: u16) -> Result<(), StationError> {
        self.may_move(Motion::Resume(id))?;
        if !self.held.remove(&id) {
            return Err(StationError::Conflict(format!("robot {id} is not held")));
        }
        Ok(())
    }

    /// Latches the e-stop and holds every robot in `robots` (the first e-stop's time and
    /// sender are kept while it stays latched).
    pub fn latch(
        &mut self,
        robots: impl IntoIterator<Item = u16>,
        now_ms: u64,
        peer: Option<String>,
    ) {
        self.held.extend(robots);
        if !self.estop.latched {
            self.estop = EstopState {
                latched: true,
                since_ms: Some(now_ms),
                peer,
            };
        }
    }

    /// Resets the e-stop latch; the robots it held stay held until each is resumed.
    pub fn reset(&mut self) -> Result<EstopState, StationError> {
        if !self.estop.latched {
            return Err(StationError::Conflict(
                "the emergency stop is not latched".into(),
            ));
        }
        tracing::warn!(since_ms = ?self.estop.since_ms, peer = ?self.estop.peer, held = ?self.held, "emergency stop reset; held robots stay held until resumed");
        self.estop = EstopState::default();
        Ok(self.estop.clone())
    }

    /// The e-stop latch as the API reports it.
    pub fn estop(&self) -> &EstopState {
        &self.estop
    }

    /// Refuses `what` while the e-stop is latched; a calibration of a held robot is refused
    /// too (a hold means the wheels do not turn).
    pub fn may_move(&self, what: Motion) -> Result<(), StationError> {
        if self.estop.latched {
            let verb = match what {
                Motion::TrialStart => "no trial starts".to_string(),
                Motion::Resume(id) => format!("robot {id} does not resume"),
                Motion::Calibrate(id) => format!("robot {id} is not calibrated"),
            };
            return Err(StationError::Conflict(format!(
                "the emergency stop is latched: {verb}; POST /api/v1/estop/reset first"
            )));
        }
        if let Motion::Calibrate(id) = what {
            if self.held(id) {
                return Err(StationError::Conflict(format!(
                    "robot {id} is held: POST /api/v1/robots/{id}/resume first"
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estop_holds_every_robot_and_refuses_motion_until_reset() {
        let mut l = Latches::default();
        l.latch([1, 2, 3], 10, Some("127.0.0.1".into()));
        assert!(l.estop().latched);
        for m in [Motion::TrialStart, Motion::Resume(2), Motion::Calibrate(1)] {
            assert!(
                matches!(l.may_move(m), Err(StationError::Conflict(_))),
                "{m:?}"
            );
        }
        assert!(l.resume(2).is_err());
        assert!(l.held(2));
        // a second e-stop keeps the first one's time
        l.latch([4], 99, None);
        assert_eq!(l.estop().since_ms, Some(10));
        l.reset().unwrap();
        assert!(l.reset().is_err(), "reset twice");
        // held robots stay held after the reset, each until its own resume
        assert!(l.held(1) && l.held(4));
        assert!(l.may_move(Motion::TrialStart).is_ok());
        assert!(
            l.may_move(Motion::Calibrate(1)).is_err(),
            "held: not calibrated"
        );
        l.resume(1).unwrap();
        assert!(!l.held(1));
        assert!(l.may_move(Motion::Calibrate(1)).is_ok());
        assert!(matches!(l.resume(1), Err(StationError::Conflict(_))));
    }

    #[test]
    fn an_operator_hold_lasts_until_resume() {
        let mut l = Latches::default();
        assert!(l.hold(2));
        assert!(!l.hold(2));
        assert!(l.held(2) && !l.held(3));
        l.resume(2).unwrap();
        assert!(!l.held(2));
    }
}
