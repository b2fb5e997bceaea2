//! One closed-loop tick of a fully virtual swarm: desired density, estimate, control field,
//! sampled inputs, interaction and a forward Euler step, with the tick's metrics.

use std::time::Instant;

use serde::Serialize;

use super::desired::{Desired, DesiredError, DesiredSpec};
use super::external::{check_answer, ExternalController, ExternalError, TickState};
use super::grid::Grid;
use super::kernel::{Kernel, KernelParams};
use super::law::{ControlParams, Controller, StageTimes};
use super::metrics::{ErrorTracker, Metrics};
use super::order::{CellOrder, SORT_EVERY, SORT_MIN_AGENTS};
use super::stability::resolution;
use super::swarm::{euler_step, Interaction, InteractionMethod};

/// Everything a closed loop needs, independent of where it came from.
#[derive(Debug, Clone)]
pub struct LoopSetup {
    pub dim: usize,
    pub mesh: usize,
    pub bandwidth: f64,
    pub kernel: KernelParams,
    pub control: ControlParams,
    pub dt: f64,
    pub interaction: InteractionMethod,
    pub desired: DesiredSpec,
    /// Initial positions, flat with stride `dim`.
    pub positions: Vec<f64>,
}

/// What one tick produced.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TickReport {
    pub tick: u64,
    /// Time at which the tick's fields were computed (before the Euler step).
    pub t: f64,
    pub metrics: Metrics,
    pub stages: StageTimes,
    pub interaction_us: f64,
    /// The largest displacement of an agent in the tick's Euler step, max_i |dt (v_i + u_i)|
    /// (domain units).
    pub max_step: f64,
    /// The share of the agents displaced further than [`ClosedLoop::step_limit`] in the step.
    pub long_step_share: f64,
}

/// A steppable closed loop; it reads no clock for its dynamics (wall time is only measured).
#[derive(Debug)]
pub struct ClosedLoop {
    grid: Grid,
    dt: f64,
    controller: Controller,
    desired: Desired,
    interaction: Interaction,
    /// Agent positions in storage order (agent id order unless `order` sorts them by cell).
    positions: Vec<f64>,
    control: Vec<f64>,
    drift: Vec<f64>,
    tracker: ErrorTracker,
    tick: u64,
    /// Large swarms: the cell order of the storage slots.
    order: Option<CellOrder>,
    /// `positions` in agent-id order, built on demand when the slots are sorted.
    by_id: IdView,
    /// The longest step per tick the controller resolves, max(sigma, h).
    step_limit: f64,
    /// An external controller's answer (agent-id order), reused.
    external_answer: Vec<f64>,
}

/// A lazily built copy of the positions in agent-id order, reusing one buffer.
#[derive(Default)]
struct IdView {
    view: std::cell::OnceCell<Vec<f64>>,
    spare: std::cell::Cell<Vec<f64>>,
}

impl std::fmt::Debug for IdView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IdView")
            .field("built", &self.view.get().is_some())
            .finish()
    }
}

impl IdView {
    /// Forgets the view (the positions changed), keeping its buffer.
    fn invalidate(&mut self) {
        if let Some(v) = self.view.take() {
            self.spare.set(v);
        }
    }
}

impl ClosedLoop {
    /// Plans the loop; the setup is assumed validated except for the desired density.
    pub fn new(setup: LoopSetup) -> Result<Self, DesiredError> {
        let grid = Grid::new(setup.dim, setup.mesh);
        let n = setup.positions.len() / setup.dim;
        let kernel = Kernel::new(setup.kernel, setup.dim);
        let desired = Desired::new(&setup.desired, setup.dim, n as f64)?;
        let mut controller =
            Controller::new(grid, &kernel, setup.bandwidth, setup.control, n as f64);
        let interaction = Interaction::new(kernel, setup.interaction, n, grid);
        // particle-mesh interaction on this grid reads every mode of the density's counts
        controller.set_full_counts(interaction.method() == InteractionMethod::Mesh);
        let order = (n >= SORT_MIN_AGENTS).then(|| CellOrder::new(grid, n, SORT_EVERY));
        let by_id = IdView::default();
        if order.is_some() {
            by_id.spare.set(vec![0.0; setup.positions.len()]);
        }
        Ok(Self {
            grid,
            dt: setup.dt,
            controller,
            desired,
            interaction,
            control: vec![0.0; setup.positions.len()],
            drift: vec![0.0; setup.positions.len()],
            positions: setup.positions,
            tracker: ErrorTracker::default(),
            tick: 0,
            order,
            by_id,
            step_limit: resolution(setup.bandwidth, grid.spacing()),
            external_answer: Vec::new(),
        })
    }

    /// Keeps the agents stored in cell order, re-sorted every `every` ticks, or (None) in id
    /// order. The default sorts swarms of [`SORT_MIN_AGENTS`] and more every [`SORT_EVERY`]
    /// ticks. Results agree either way to round-off (the deposit sums in another order).
    pub fn set_cell_order(&mut self, every: Option<u32>) {
        if let Some(o) = self.order.take() {
            let mut by_id = vec![0.0; self.positions.len()];
            o.to_id_order(&self.positions, &mut by_id);
            self.positions = by_id;
        }
        self.by_id.invalidate();
        let n = self.positions.len() / self.grid.dim();
        self.order = every.map(|e| CellOrder::new(self.grid, n, e));
        if self.order.is_some() {
            let mut spare = self.by_id.spare.take();
            spare.resize(self.positions.len(), 0.0);
            self.by_id.spare.set(spare);
        }
    }

    /// Agent id held in each storage slot of [`Self::control`] (None: id order).
    pub fn agent_ids(&self) -> Option<&[u32]> {
        self.order.as_ref().map(|o| o.ids())
    }

    pub fn grid(&self) -> Grid {
        self.grid
    }

    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn time(&self) -> f64 {
        self.tick as f64 * self.dt
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Agent positions in agent-id order (flat, stride d).
    pub fn positions(&self) -> &[f64] {
        let Some(order) = &self.order else {
            return &self.positions;
        };
        self.by_id.view.get_or_init(|| {
            let mut v = self.by_id.spare.take();
            v.resize(self.positions.len(), 0.0);
            order.to_id_order(&self.positions, &mut v);
            v
        })
    }

    /// Control inputs of the last tick in storage order: slot s belongs to agent
    /// `agent_ids()[s]` when the swarm is kept in cell order, else to agent s.
    pub fn control(&self) -> &[f64] {
        &self.control
    }

    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    pub fn interaction_method(&self) -> InteractionMethod {
        self.interaction.method()
    }

    /// Replaces the live control parameters from the next tick on.
    pub fn set_params(&mut self, params: ControlParams) {
        self.controller.set_params(params);
    }

    /// Replaces the density bandwidth from the next tick on.
    pub fn set_bandwidth(&mut self, sigma: f64) {
        self.controller.set_bandwidth(sigma);
        self.step_limit = resolution(sigma, self.grid.spacing());
    }

    /// The longest step per tick the controller resolves, max(sigma, 2 pi / M): the length
    /// [`TickReport::long_step_share`] counts the agents beyond.
    pub fn step_limit(&self) -> f64 {
        self.step_limit
    }

    /// Replaces the desired density from the next tick on (trajectories restart at `now`).
    pub fn set_desired(&mut self, spec: &DesiredSpec) -> Result<(), DesiredError> {
        let n = self.positions.len() / self.grid.dim();
        self.desired = Desired::new(spec, self.grid.dim(), n as f64)?;
        Ok(())
    }

    /// Means of the desired modes at the current time.
    pub fn desired_means(&self) -> Vec<([f64; 3], [f64; 3])> {
        self.desired.means(self.time())
    }

    /// U and the particle-mesh interaction velocity of every agent in one pass.
    fn fused_gather(&mut self) {
        use rayon::prelude::*;
        let d = self.grid.dim();
        let (c, it) = (&self.controller, &self.interaction);
        let run = |p: &[f64], u: &mut [f64], v: &mut [f64]| {
            c.sample_serial(p, u);
            it.gather_mesh(p, v);
        };
        if super::swarm::parallel_agents(self.positions.len() / d) {
            let chunk = super::swarm::AGENT_CHUNK * d;
            self.positions
                .par_chunks(chunk)
                .zip(self.control.par_chunks_mut(chunk))
                .zip(self.drift.par_chunks_mut(chunk))
                .for_each(|((p, u), v)| run(p, u, v));
        } else {
            run(&self.positions, &mut self.control, &mut self.drift);
        }
    }

    /// Recomputes the last tick's estimate and field from the current positions, changing
    /// nothing the next [`Self::step`] computes: brings the working set back into cache, as the
    /// station's controller thread does shortly before a deadline.
    pub fn warm_up(&mut self) {
        self.controller.estimate(&self.positions);
        self.controller.compute_for(&self.positions);
    }

    /// Runs one tick and advances time by dt.
    pub fn step(&mut self) -> TickReport {
        let built_in = |_: &mut Self, _: f64| Ok::<(), std::convert::Infallible>(());
        match self.advance(built_in) {
            Ok(r) => r,
            Err(never) => match never {},
        }
    }

    /// Runs one tick with `law`'s control inputs in place of the built-in law's (the
    /// interaction, the Euler step and the metrics stay the loop's) and advances time by dt.
    /// The built-in inputs are still computed (the estimate and metrics need the same stages).
    pub fn step_with(
        &mut self,
        law: &mut dyn ExternalController,
    ) -> Result<TickReport, ExternalError> {
        self.advance(|lp: &mut Self, t| lp.ask(law, t))
    }

    /// `law`'s answer for this tick in agent-id order, written into `control` in storage
    /// order.
    fn ask(&mut self, law: &mut dyn ExternalController, t: f64) -> Result<(), ExternalError> {
        let d = self.grid.dim();
        let mut answer = std::mem::take(&mut self.external_answer);
        answer.clear();
        answer.resize(self.control.len(), 0.0);
        let r = {
            // the positions in agent-id order (a view kept until the positions change)
            let positions = self.positions();
            let state = TickState {
                tick: self.tick,
                t,
                dt: self.dt,
                dim: d,
                mesh: self.grid.mesh(),
                positions,
                virtual_agents: positions.len() / d,
                robots: &[],
                rho_d: self.controller.rho_d(),
                rho_d_dot: self.controller.rho_d_dot(),
                deadline: None,
            };
            law.velocities(&state, &mut answer)
                .and_then(|()| check_answer(&answer))
        };
        if r.is_ok() {
            match self.order.as_ref().map(|o| o.ids()) {
                None => self.control.copy_from_slice(&answer),
                Some(ids) => {
                    for (slot, &id) in self.control.chunks_exact_mut(d).zip(ids) {
                        let i = id as usize * d;
                        slot.copy_from_slice(&answer[i..i + d]);
                    }
                }
            }
        }
        self.external_answer = answer;
        r
    }

    /// One tick; `replace` may replace the sampled inputs (`control`) before the metrics and
    /// the Euler step, or fail the tick.
    fn advance<E>(
        &mut self,
        mut replace: impl FnMut(&mut Self, f64) -> Result<(), E>,
    ) -> Result<TickReport, E> {
        let t = self.time();
        let mut stages = StageTimes::default();
        let t0 = Instant::now();
        self.by_id.invalidate();
        {
            let (rd, rdt) = self.controller.desired_buffers();
            if !self.desired.evaluate_if_moved(&self.grid, t, rd, rdt) {
                self.controller.desired_unchanged();
            }
        }
        let t1 = Instant::now();
        // the periodic cell sort counts as part of the density stage, whose deposit it serves
        if let Some(o) = self.order.as_mut() {
            o.maybe_sort(&mut self.positions);
        }
        self.controller.estimate(&self.positions);
        let t2 = Instant::now();
        self.controller.compute_for(&self.positions);
        let t3 = Instant::now();
        let (t4, t5) = if self
            .interaction
            .mesh_fields_from(&self.grid, self.controller.counts_hat())
        {
            // particle-mesh on the controller's grid: the density's deposit is reused and U
            // and the interaction velocity are gathered in one pass over the agents
            let t4 = Instant::now();
            self.fused_gather();
            (t4, Instant::now())
        } else {
            self.controller.sample(&self.positions, &mut self.control);
            let t4 = Instant::now();
            self.interaction.compute(&self.positions, &mut self.drift);
            (t4, Instant::now())
        };
        replace(self, t)?;
        let (l2, kl) = self.controller.l2_and_kl();
        let metrics = Metrics {
            l2_error_sq: l2,
            ebar_pct: self.tracker.update(l2),
            kl,
        };
        let steps = euler_step(
            &mut self.positions,
            &self.drift,
            &self.control,
            self.dt,
            self.grid.dim(),
            self.step_limit,
        );
        let us = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e6;
        stages.desired_us = us(t0, t1);
        stages.density_us = us(t1, t2);
        stages.field_us = us(t2, t3);
        let fused = self.interaction_method() == InteractionMethod::Mesh;
        // fused: the interaction field's transforms are timed before the shared gather
        stages.sample_us = if fused { us(t4, t5) } else { us(t3, t4) };
        let report = TickReport {
            tick: self.tick,
            t,
            metrics,
            stages,
            interaction_us: if fused { us(t3, t4) } else { us(t4, t5) },
            max_step: steps.max,
            long_step_share: steps.beyond as f64 / (self.positions.len() / self.grid.dim()) as f64,
        };
        self.tick += 1;
        Ok(report)
    }
}
