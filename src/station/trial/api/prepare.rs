//! Preparing the station for a new trial with a new configuration: a fresh controller thread,
//! virtual swarm and positions, the robots' references where the robots are, counters reset.

use std::sync::Arc;

use actix::prelude::*;

use super::{ApiState, PrepareTrial};
use crate::continuum::{Desired, Grid};
use crate::model::StationError;
use crate::station::arena::core_kernel;
use crate::station::controller::ControllerHandle;
use crate::station::swarm::{Dynamics, VirtualSwarm};
use crate::station::trial::{Lifecycle, Trial};

impl Handler<PrepareTrial> for Trial {
    type Result = Result<(), StationError>;
    fn handle(&mut self, m: PrepareTrial, _: &mut Context<Self>) -> Self::Result {
        if self.live() {
            return Err(StationError::Conflict("a trial is already running".into()));
        }
        if self.in_flight.is_some() {
            return Err(StationError::Unavailable(
                "the previous trial is finishing; try again".into(),
            ));
        }
        let cfg = *m.cfg;
        let k = self.slots.len();
        if cfg.agents.count <= k {
            return Err(StationError::invalid(
                "agents.count",
                format!("needs more agents than the station's {k} robots"),
            ));
        }
        let desired = Desired::new(&cfg.desired, 2, cfg.agents.count as f64)
            .map_err(|e| StationError::invalid(e.field.clone(), e.message.clone()))?;
        let controller = ControllerHandle::start(&cfg, cfg.agents.count)
            .map_err(|e| StationError::invalid("desired", e.to_string()))?;
        let n_virtual = cfg.agents.count - k;
        let mut positions = crate::station::initial_virtual(&cfg, n_virtual);
        let poses = crate::station::initial_robot_poses(&cfg);
        for (i, slot) in self.slots.iter_mut().enumerate() {
            // a robot's reference starts where the robot is (or at its initial pose)
            let p = slot
                .estimate
                .map(|e| e.pose)
                .or_else(|| poses.get(&slot.id).copied())
                .unwrap_or_default();
            positions.extend_from_slice(&self.arena.to_core([p.x, p.y]));
            slot.ref_index = n_virtual + i;
            slot.tracking_error_m = 0.0;
            slot.active = false;
        }
        self.swarm = VirtualSwarm::new(
            positions.clone(),
            core_kernel(&cfg.kernel),
            cfg.sim.interaction,
            Grid::new(2, cfg.grid.mesh),
            cfg.sim.dt,
            Dynamics::SingleIntegrator,
        )
        .start();
        self.controller = controller; // the previous trial's thread stops and is joined
        self.positions = positions;
        self.n_virtual = n_virtual;
        self.max_ticks = cfg.ticks() as u64;
        self.time_unit_s = 1.0 / (cfg.sim.dt * cfg.station.tick_hz);
        self.state = Lifecycle::Idle;
        self.tick = 0;
        self.t = 0.0;
        self.ack_wait = None;
        self.pending_ack = None;
        self.expect.clear();
        self.last = Default::default();
        self.counters = crate::station::trial::Counters {
            min_dist: f64::INFINITY,
            ..Default::default()
        };
        self.out_dir = None;
        self.error = None;
        self.latencies.clear();
        self.cfg = cfg;
        let frames = self.api.frames.take();
        let battery = std::mem::take(&mut self.api.battery);
        // the E/KL history grows by one entry a tick: reserved here, so the tick does not
        // reallocate it (capped; a longer trial grows past the cap as usual)
        let cap = self.cfg.ticks().min(1 << 20) + 1;
        self.latencies.reserve(cap);
        let series = (
            Vec::with_capacity(cap),
            Vec::with_capacity(cap),
            Vec::with_capacity(cap),
        );
        self.api = ApiState {
            frames,
            battery,
            series,
            id: Some(m.id),
            desired: Some(desired),
            desired_spec: Some(Arc::new(self.cfg.desired.clone())),
            ..ApiState::default()
        };
        Ok(())
    }
}
