//! The stability guard of a configuration, run by `config check` and at every trial start: the
//! displacement of an agent per tick estimated from the configuration against the longest step
//! the controller resolves, and the control gain against the time step.
//!
//! **The estimate.** At its target the swarm's interaction velocity is the mean field
//! V_d = f * rho_d (the effective kernel, [`Config::effective_kernel`]); the control cancels
//! it there and carries the swarm along with the target, so each tick the interaction moves an
//! agent by up to dt max |V_d| and the control by up to dt (max |V_d| + the target's speed).
//! The estimate is that sum, computed on a coarse grid at a few times of the trial. It is not
//! a worst case: (N - 1) max |f| bounds the pairwise sum (100 per time unit for the default
//! kernel, a step of 1.0), but only for every agent at one point, and the controlled swarm
//! never is. The first ticks of a uniform start step further (0.44 with the defaults, 3.3 at
//! Kp = 150) while the error decays at the rate Kp; they settle, so they are not counted.
//!
//! **The limit** is the controller's resolution, max(sigma, 2 pi / M): the interaction is
//! compensated through the density estimate, which resolves nothing finer. Measured at
//! N = 10^4 (monomodal regulation, M = 256, random start): an estimate of 0.13 (the defaults)
//! to 0.34 is stable with a final E of 2.6 to 8.5 %; realised interaction steps of 2.0 and
//! more (kernel.reference_agents = 5000 and up) are unstable, every tick then moving agents
//! further than sigma and E wandering between 55 and 92 %.
//!
//! **The gain.** The error obeys e_{n+1} = (1 - Kp dt) e_n under forward Euler, which grows
//! beyond Kp dt = 2. Measured (monomodal regulation, N = 100): Kp dt = 1.5, 1.9, 2.0 settle
//! (final E 0.25, 0.19, 0.19 %), 2.5 is unstable.

use serde::Serialize;

use super::{Config, ConfigError};
use crate::continuum::stability::resolution;
use crate::continuum::{ControlParams, Controller, Desired, Grid, Kernel, Law, Sampling};

/// Nodes per axis of the grid the interaction estimate is computed on, per dimension (at most
/// the trial's): V_d is a convolution of smooth fields, so a coarse grid gives it closely.
const ESTIMATE_MESH: [usize; 3] = [256, 64, 32];

/// Times in the trial at which V_d is evaluated (modes can move relative to each other).
const ESTIMATE_TIMES: usize = 8;

/// Times in the trial at which the target's speed is sampled.
const SPEED_TIMES: usize = 256;

/// The largest Kp dt the guard accepts: forward Euler's stability limit for the error.
pub const MAX_KP_DT: f64 = 2.0;

/// The guard's figures for one configuration (domain units per tick).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepEstimate {
    /// dt max |V_d|: the interaction's step at the target density.
    pub interaction: f64,
    /// dt times the fastest desired mode's speed.
    pub target: f64,
    /// The longest step the controller resolves, max(sigma, 2 pi / M).
    pub limit: f64,
    /// Kp dt.
    pub kp_dt: f64,
}

impl StepEstimate {
    /// The estimated largest step per tick of an agent, control and interaction:
    /// dt (max |V_d| + target speed).
    pub fn step(&self) -> f64 {
        self.interaction + self.target
    }
}

impl Config {
    /// The stability guard's estimate for this configuration.
    pub fn step_estimate(&self) -> StepEstimate {
        let dt = self.sim.dt;
        StepEstimate {
            interaction: dt * target_interaction_speed(self),
            target: dt * target_speed(self),
            limit: resolution(
                self.density.bandwidth,
                2.0 * std::f64::consts::PI / self.grid.mesh as f64,
            ),
            kp_dt: self.control.kp * dt,
        }
    }

    /// The stability guard: its problems, each naming the keys to change (none with
    /// `sim.stability = "watch"`, which runs such a trial and only watches it).
    pub fn stability_problems(&self) -> Vec<ConfigError> {
        if self.sim.stability == super::StabilityPolicy::Watch {
            return Vec::new();
        }
        let e = self.step_estimate();
        let mut out = Vec::new();
        if e.kp_dt > MAX_KP_DT {
            out.push(ConfigError::invalid(
                "control.kp, sim.dt",
                format!(
                    "Kp * dt = {:.3} exceeds {MAX_KP_DT}: the error would grow (forward Euler gives e_next = (1 - Kp dt) e); lower control.kp or sim.dt",
                    e.kp_dt
                ),
            ));
        }
        if e.step() > e.limit {
            out.push(ConfigError::invalid(
                "kernel.strength, kernel.reference_agents, sim.dt",
                format!(
                    "a tick would move an agent by up to {:.3} (interaction at the target {:.3}, target motion {:.3}), more than the controller resolves, max(density.bandwidth, 2 pi / grid.mesh) = {:.3}; lower kernel.strength or kernel.reference_agents (the interaction acts with strength * reference_agents / agents.count), or sim.dt, or set sim.stability = \"watch\" to run it anyway",
                    e.step(),
                    e.interaction,
                    e.target,
                    e.limit
                ),
            ));
        }
        out
    }

    /// [`Self::stability_problems`] as one error (the first problem alone when there is one).
    pub fn check_stability(&self) -> Result<(), ConfigError> {
        let mut p = self.stability_problems();
        match p.len() {
            0 => Ok(()),
            1 => Err(p.remove(0)),
            _ => Err(ConfigError::Problems {
                path: "stability guard".into(),
                problems: p,
            }),
        }
    }
}

/// max |f_eff * rho_d| over the grid and the trial's duration, domain units per time unit.
fn target_interaction_speed(cfg: &Config) -> f64 {
    let kernel_params = cfg.effective_kernel();
    if kernel_params.strength == 0.0 {
        return 0.0;
    }
    let d = cfg.grid.dim;
    let grid = Grid::new(d, cfg.grid.mesh.min(ESTIMATE_MESH[d - 1]));
    let total = cfg.agents.count as f64;
    let Ok(mut desired) = Desired::new(&cfg.desired, d, total) else {
        return 0.0;
    };
    let kernel = Kernel::new(kernel_params, d);
    // the tracking law's V is f * rho itself
    let params = ControlParams {
        law: Law::Tracking,
        sampling: Sampling::Linear,
        ..cfg.control
    };
    let mut ctl = Controller::new(grid, &kernel, cfg.density.bandwidth, params, total);
    let (mut rho, mut rho_t) = (vec![0.0; grid.len()], vec![0.0; grid.len()]);
    let mut fastest = 0.0f64;
    for i in 0..ESTIMATE_TIMES {
        let t = cfg.sim.duration * i as f64 / ESTIMATE_TIMES as f64;
        desired.evaluate(&grid, t, &mut rho, &mut rho_t);
        ctl.set_density(&rho);
        ctl.compute();
        let v = ctl.interaction_field();
        for node in 0..grid.len() {
            let s: f64 = v.iter().map(|a| a[node] * a[node]).sum();
            fastest = fastest.max(s.sqrt());
        }
    }
    fastest
}

/// The fastest speed of a desired mode's mean over the trial, domain units per time unit.
fn target_speed(cfg: &Config) -> f64 {
    let Ok(desired) = Desired::new(&cfg.desired, cfg.grid.dim, 1.0) else {
        return 0.0;
    };
    (0..=SPEED_TIMES)
        .flat_map(|i| desired.means(cfg.sim.duration * i as f64 / SPEED_TIMES as f64))
        .map(|(_, v)| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::super::check::tests::problems;
    use super::*;

    fn cfg(sets: &[&str]) -> Config {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::from_layers(None, &sets).unwrap()
    }

    #[test]
    fn the_defaults_pass_at_every_swarm_size() {
        for n in ["100", "10000", "1000000"] {
            let c = cfg(&[&format!("agents.count={n}")]);
            let e = c.step_estimate();
            // measured with the defaults: the interaction steps 0.13 per tick at the target
            assert!((0.10..0.16).contains(&e.interaction), "N = {n}: {e:?}");
            assert_eq!(e.limit, 0.4);
            assert!(c.stability_problems().is_empty(), "N = {n}: {e:?}");
        }
    }

    #[test]
    fn a_swarm_too_strong_for_its_step_is_refused_with_the_keys() {
        // the case: 10^4 agents with the strength of 10^4 (unnormalised)
        let c = cfg(&["agents.count=10000", "kernel.reference_agents=10000"]);
        let e = c.step_estimate();
        assert!(e.interaction > 10.0, "{e:?}");
        let p: Vec<String> = c
            .stability_problems()
            .iter()
            .map(|p| p.to_string())
            .collect();
        assert_eq!(p.len(), 1, "{p:?}");
        assert!(
            p[0].starts_with("kernel.strength, kernel.reference_agents, sim.dt:"),
            "{p:?}"
        );
        assert!(
            p[0].contains("density.bandwidth") && p[0].contains("sim.stability"),
            "{p:?}"
        );
        // a smaller step passes; no interaction passes; `watch` only watches
        assert!(cfg(&["kernel.strength=2"]).stability_problems().is_empty());
        assert!(!cfg(&["kernel.strength=4"]).stability_problems().is_empty());
        let none = cfg(&["kernel.strength=50", "sim.interaction=\"none\""]);
        assert_eq!(none.step_estimate().interaction, 0.0);
        let watch = cfg(&[
            "agents.count=10000",
            "kernel.reference_agents=10000",
            "sim.stability=\"watch\"",
        ]);
        assert!(watch.stability_problems().is_empty());
        // the gain
        assert!(cfg(&["control.kp=200"]).stability_problems().is_empty());
        let p = cfg(&["control.kp=250"]).stability_problems();
        assert!(
            p[0].to_string()
                .starts_with("control.kp, sim.dt: Kp * dt = 2.500"),
            "{p:?}"
        );
    }

    #[test]
    fn config_check_reports_the_guard() {
        let p = problems("[agents]\ncount = 10000\n[kernel]\nreference_agents = 10000\n");
        assert!(
            p.iter()
                .any(|l| l.starts_with("kernel.strength, kernel.reference_agents, sim.dt:")),
            "{p:#?}"
        );
        assert!(problems("").is_empty());
    }
}
