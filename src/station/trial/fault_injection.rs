//! Fault injection into the running trial (feature `fault-injection`, tests only): the handler of
//! [`InjectFault`] and its application to the next tick's compute.

use actix::prelude::*;

use super::Supervisor;
use crate::station::faults::{Fault, InjectFault};

impl Handler<InjectFault> for Supervisor {
    type Result = ();
    fn handle(&mut self, m: InjectFault, _: &mut Context<Self>) {
        self.run.fault = Some(m.0);
    }
}

impl Supervisor {
    /// Applies a pending injected fault to this tick's compute (once).
    pub(in crate::station) fn apply_fault(&mut self) {
        let c = &mut self.run.compute;
        let Some(Fault::NanRobotPosition { robot }) = self.run.fault.take() else {
            return;
        };
        if let Some(s) = self.slots.iter().find(|s| s.id == robot) {
            let r = s.ref_index;
            if let Some(x) = c.density_positions.get_mut(2 * r) {
                *x = f64::NAN;
            }
        }
    }
}
