//! [`GetMetrics`], the message that hands out the trial supervisor's metrics registry
//! (counters and histograms the control path writes lock-free; served at `/metrics`).

use std::sync::Arc;

use actix::prelude::*;

use super::trial::Supervisor;
use crate::obs::StationMetrics;

/// Ask the supervisor for its metrics registry.
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Arc<StationMetrics>")]
pub struct GetMetrics;

impl Handler<GetMetrics> for Supervisor {
    type Result = MessageResult<GetMetrics>;
    fn handle(&mut self, _: GetMetrics, _: &mut Context<Self>) -> Self::Result {
        MessageResult(self.metrics.clone())
    }
}
