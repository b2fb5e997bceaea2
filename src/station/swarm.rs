//! VirtualSwarm actor: owns every agent of the extended domain (virtual agents first, then one
//! reference point per robot) and integrates them with the controller's inputs: a single
//! integrator as in the paper, or optionally a damped double integrator. After each step the
//! driven robots' references are shaped so that their robots can reach them
//! (`robotics::references`: speed, leash, spacing, arena); the virtual agents are not touched.

use actix::prelude::*;

use nalgebra::Vector2;

use crate::continuum::grid::wrap;
use crate::continuum::{Grid, Interaction, InteractionMethod, Kernel, KernelParams};
use crate::robotics::references::{shape, ReferenceShape, ShapedRobot};
use crate::units::ArenaMap;

/// Agent dynamics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Dynamics {
    /// x' = u + interaction.
    SingleIntegrator,
    /// v' = (u + interaction - v) / tau, x' = v.
    DampedDoubleIntegrator { tau: f64 },
}

/// Integrate one tick, then shape the robots' references in `references`.
#[derive(Debug, Clone, Message)]
#[rtype(result = "Vec<f64>")]
pub struct Integrate {
    pub seq: u64,
    /// Periods of `dt` to step (more than 1 after skipped periods: the real elapsed time).
    pub periods: u64,
    /// Inputs, flat with stride 2, one per agent.
    pub control: Vec<f64>,
    /// Every robot with a usable pose.
    pub references: Vec<ReferenceRobot>,
}

/// One robot in the references' shaping (see [`Integrate`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceRobot {
    /// Index of its reference among the agents.
    pub index: usize,
    /// Its measured point B (m).
    pub point_b_m: [f64; 2],
    /// Driven this tick: its reference is shaped; a stopped robot is an obstacle.
    pub driven: bool,
}

/// How the swarm shapes the robots' references: the shape (metres), the arena's map between
/// metres and core units, and the seconds one step of `dt` lasts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct References {
    pub shape: ReferenceShape,
    pub map: ArenaMap,
    pub step_s: f64,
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
    references: Option<References>,
    /// The shaping's per-tick scratch, one per robot.
    shaped: Vec<ShapedRobot>,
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
            references: None,
            shaped: Vec::new(),
        }
    }

    /// Shapes the robots' references after each step (without: they move as virtual agents).
    pub fn with_references(mut self, references: References) -> Self {
        self.references = Some(references);
        self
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

    /// Steps like [`advance`](Self::advance), then shapes the robots' references (when
    /// configured): each from where it was before the steps to where they took it.
    pub fn step_references(&mut self, control: &[f64], periods: u64, robots: &[ReferenceRobot]) {
        let Some(cfg) = self.references else {
            return self.advance(control, periods);
        };
        let n = self.positions.len() / 2;
        let at = |p: &[f64], i: usize| {
            let m = cfg.map.to_m([p[2 * i], p[2 * i + 1]]);
            Vector2::new(m[0], m[1])
        };
        self.shaped.clear();
        for r in robots.iter().filter(|r| r.index < n) {
            let previous = at(&self.positions, r.index);
            self.shaped.push(ShapedRobot {
                previous,
                reference: previous,
                point_b: Vector2::new(r.point_b_m[0], r.point_b_m[1]),
                driven: r.driven,
            });
        }
        self.advance(control, periods);
        for (s, r) in self
            .shaped
            .iter_mut()
            .zip(robots.iter().filter(|r| r.index < n))
        {
            // unwrapped: a reference near the domain's seam moves by its short way round
            let moved = at(&self.positions, r.index) - s.previous;
            let span = cfg.map.to_m([std::f64::consts::TAU, std::f64::consts::TAU]);
            let unwrap = |d: f64, l: f64| d - l * (d / l).round();
            s.reference =
                s.previous + Vector2::new(unwrap(moved.x, span[0]), unwrap(moved.y, span[1]));
        }
        shape(
            &cfg.shape,
            cfg.step_s * periods.max(1) as f64,
            &mut self.shaped,
        );
        for (s, r) in self
            .shaped
            .iter()
            .zip(robots.iter().filter(|r| r.index < n))
        {
            if s.driven {
                let q = cfg.map.to_core([s.reference.x, s.reference.y]);
                self.positions[2 * r.index] = wrap(q[0]);
                self.positions[2 * r.index + 1] = wrap(q[1]);
            }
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
        self.step_references(&msg.control, msg.periods, &msg.references);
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
