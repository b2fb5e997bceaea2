//! VirtualSwarm actor: owns every agent of the extended domain (virtual agents first, then one
//! reference point per robot) and integrates them with the controller's inputs: a single
//! integrator as in the paper, or optionally a damped double integrator.

use actix::prelude::*;

use crate::continuum::grid::wrap;
use crate::continuum::{Grid, Interaction, InteractionMethod, Kernel, KernelParams};

/// Agent dynamics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Dynamics {
    /// x' = u + interaction.
    SingleIntegrator,
    /// v' = (u + interaction - v) / tau, x' = v.
    DampedDoubleIntegrator { tau: f64 },
}

/// Integrate one tick. `leash` pulls agent `index` to within `radius` of `centre` (core units)
/// after the step (robots' references are kept near their robots).
#[derive(Debug, Clone, Message)]
#[rtype(result = "Vec<f64>")]
pub struct Integrate {
    pub seq: u64,
    /// Periods of `dt` to step (more than 1 after skipped periods: the real elapsed time).
    pub periods: u64,
    /// Inputs, flat with stride 2, one per agent.
    pub control: Vec<f64>,
    pub leash: Vec<Leash>,
}

/// See [`Integrate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leash {
    pub index: usize,
    pub centre: [f64; 2],
    pub radius: f64,
}

/// The current positions (flat, stride 2, core units).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "Vec<f64>")]
pub struct GetPositions;

/// Move one agent (a reference handed back to its reconnected robot).
#[derive(Debug, Clone, Copy, Message)]
#[rtype(result = "()")]
pub struct PlaceAgent {
    pub index: usize,
    pub pos: [f64; 2],
}

/// The virtual swarm.
#[derive(Debug)]
pub struct VirtualSwarm {
    positions: Vec<f64>,
    velocities: Vec<f64>,
    drift: Vec<f64>,
    interaction: Interaction,
    dynamics: Dynamics,
    dt: f64,
}

impl VirtualSwarm {
    pub fn new(
        positions: Vec<f64>,
        kernel: KernelParams,
        method: InteractionMethod,
        grid: Grid,
        dt: f64,
        dynamics: Dynamics,
    ) -> Self {
        let n = positions.len() / 2;
        Self {
            velocities: vec![0.0; positions.len()],
            drift: vec![0.0; positions.len()],
            interaction: Interaction::new(Kernel::new(kernel, 2), method, n, grid),
            positions,
            dynamics,
            dt,
        }
    }
}

impl VirtualSwarm {
    /// Steps `periods` times by `dt` with the same inputs (the interaction recomputed at each
    /// step): the swarm covers the real elapsed time after skipped periods.
    pub fn advance(&mut self, control: &[f64], periods: u64) {
        for _ in 0..periods.max(1) {
            self.interaction.compute(&self.positions, &mut self.drift);
            step(
                &mut self.positions,
                &mut self.velocities,
                &self.drift,
                control,
                self.dt,
                self.dynamics,
            );
        }
    }

    /// The current positions (flat, stride 2, core units).
    pub fn positions(&self) -> &[f64] {
        &self.positions
    }
}

fn step(p: &mut [f64], v: &mut [f64], drift: &[f64], u: &[f64], dt: f64, dynamics: Dynamics) {
    for i in 0..p.len() {
        let a = drift[i] + u.get(i).copied().filter(|x| x.is_finite()).unwrap_or(0.0);
        match dynamics {
            Dynamics::SingleIntegrator => p[i] = wrap(p[i] + dt * a),
            Dynamics::DampedDoubleIntegrator { tau } => {
                v[i] += dt * (a - v[i]) / tau;
                p[i] = wrap(p[i] + dt * v[i]);
            }
        }
    }
}

impl Actor for VirtualSwarm {
    type Context = Context<Self>;
}

impl Handler<Integrate> for VirtualSwarm {
    type Result = MessageResult<Integrate>;
    fn handle(&mut self, msg: Integrate, _: &mut Context<Self>) -> Self::Result {
        self.advance(&msg.control, msg.periods);
        for l in msg.leash {
            let i = 2 * l.index;
            if i + 1 >= self.positions.len() {
                continue;
            }
            let dx = wrap(self.positions[i] - l.centre[0]);
            let dy = wrap(self.positions[i + 1] - l.centre[1]);
            let d = (dx * dx + dy * dy).sqrt();
            if d > l.radius {
                let k = l.radius / d;
                self.positions[i] = wrap(l.centre[0] + dx * k);
                self.positions[i + 1] = wrap(l.centre[1] + dy * k);
            }
        }
        MessageResult(self.positions.clone())
    }
}

impl Handler<GetPositions> for VirtualSwarm {
    type Result = MessageResult<GetPositions>;
    fn handle(&mut self, _: GetPositions, _: &mut Context<Self>) -> Self::Result {
        MessageResult(self.positions.clone())
    }
}

impl Handler<PlaceAgent> for VirtualSwarm {
    type Result = ();
    fn handle(&mut self, msg: PlaceAgent, _: &mut Context<Self>) {
        let i = 2 * msg.index;
        if i + 1 < self.positions.len() {
            self.positions[i] = wrap(msg.pos[0]);
            self.positions[i + 1] = wrap(msg.pos[1]);
            self.velocities[i] = 0.0;
            self.velocities[i + 1] = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::continuum::InteractionMethod;

    #[test]
    fn two_periods_advance_by_two_dt() {
        let kernel = KernelParams {
            strength: 0.0,
            ..KernelParams::default()
        };
        let mk = || {
            VirtualSwarm::new(
                vec![0.1, 0.2, -0.3, 0.4],
                kernel,
                InteractionMethod::Pairwise,
                Grid::new(2, 16),
                0.01,
                Dynamics::SingleIntegrator,
            )
        };
        let u = [1.0, -2.0, 0.5, 0.0];
        let mut a = mk();
        a.advance(&u, 2);
        let mut b = mk();
        b.advance(&u, 1);
        b.advance(&u, 1);
        assert_eq!(a.positions(), b.positions());
        assert!((a.positions()[0] - (0.1 + 2.0 * 0.01 * 1.0)).abs() < 1e-9);
        assert!((a.positions()[1] - (0.2 - 2.0 * 0.01 * 2.0)).abs() < 1e-9);
    }
}
