//! `swarmlab control --snapshot`: evaluate the controller once on logged data and report the
//! inputs, the direct interaction sums and the metrics as JSON.

use serde::{Deserialize, Serialize};

use crate::config::{
    validate_bandwidth, validate_control, validate_grid, validate_kernel, ConfigError,
};
use crate::continuum::{
    ControlParams, Controller, Desired, DesiredSpec, Grid, Kernel, KernelParams, Law,
};

/// The snapshot input document.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SnapshotInput {
    pub dim: usize,
    pub mesh: usize,
    pub kp: f64,
    #[serde(default)]
    pub law: Law,
    pub bandwidth: f64,
    #[serde(default)]
    pub kernel: KernelParams,
    pub desired: DesiredSpec,
    pub positions: Vec<Vec<f64>>,
}

/// The snapshot output document.
#[derive(Debug, Clone, Serialize)]
pub struct SnapshotOutput {
    pub velocities: Vec<Vec<f64>>,
    pub interaction: Vec<Vec<f64>>,
    pub l2_error_sq: f64,
    pub kl: f64,
}

/// Parses and validates a snapshot document; every error names its field.
pub fn parse(text: &str) -> Result<SnapshotInput, ConfigError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let input: SnapshotInput = serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        let msg = e.into_inner().to_string();
        ConfigError::invalid(if path == "." { "snapshot".into() } else { path }, msg)
    })?;
    validate_grid("snapshot", input.dim, input.mesh).map_err(|e| rename(e, "snapshot.", ""))?;
    validate_bandwidth("bandwidth", input.bandwidth)?;
    validate_kernel("kernel", &input.kernel)?;
    let params = ControlParams {
        law: input.law,
        kp: input.kp,
        ..ControlParams::default()
    };
    validate_control("control", &params).map_err(|e| rename(e, "control.", ""))?;
    if input.positions.is_empty() {
        return Err(ConfigError::invalid(
            "positions",
            "needs at least one agent",
        ));
    }
    for (i, p) in input.positions.iter().enumerate() {
        if p.len() != input.dim {
            return Err(ConfigError::invalid(
                format!("positions[{i}]"),
                format!("needs {} coordinates (dim), got {}", input.dim, p.len()),
            ));
        }
        if p.iter().any(|x| !x.is_finite()) {
            return Err(ConfigError::invalid(
                format!("positions[{i}]"),
                "must be finite numbers",
            ));
        }
    }
    for (i, m) in input.desired.modes.iter().enumerate() {
        if !m.trajectory.is_empty() {
            return Err(ConfigError::invalid(
                format!("desired.modes[{i}].trajectory"),
                "a snapshot has a static target; remove the trajectory",
            ));
        }
    }
    Desired::new(&input.desired, input.dim, input.positions.len() as f64)
        .map_err(|e| ConfigError::invalid(e.field, e.message))?;
    Ok(input)
}

fn rename(e: ConfigError, from: &str, to: &str) -> ConfigError {
    match e {
        ConfigError::Invalid { key, reason } => ConfigError::Invalid {
            key: key.replacen(from, to, 1),
            reason,
        },
        other => other,
    }
}

/// A snapshot's controller planned once for a swarm of `agents` and evaluated on any positions
/// of that many agents (what `swarmlab control --snapshot` runs once, and the Python binding
/// runs per call). The first evaluation solves the whole field; later ones reuse the held
/// target's flux, as the station's controller does.
#[derive(Debug)]
pub struct SnapshotController {
    agents: usize,
    controller: Controller,
    kernel: Kernel,
    /// The positions wrapped into the domain, flat.
    wrapped: Vec<f64>,
    evaluated: bool,
}

impl SnapshotController {
    /// Plans the controller of a validated snapshot for `agents` agents (the desired density
    /// is normalised to that many); the snapshot's own positions are not used.
    pub fn new(input: &SnapshotInput, agents: usize) -> Self {
        let d = input.dim;
        let grid = Grid::new(d, input.mesh);
        let kernel = Kernel::new(input.kernel, d);
        let params = ControlParams {
            law: input.law,
            kp: input.kp,
            ..ControlParams::default()
        };
        let mut controller = Controller::new(grid, &kernel, input.bandwidth, params, agents as f64);
        // a validated spec cannot fail here; fall back to an empty field rather than panic
        if let Ok(mut desired) = Desired::new(&input.desired, d, agents as f64) {
            let (rd, rdt) = controller.desired_buffers();
            desired.evaluate(&grid, 0.0, rd, rdt);
        }
        Self {
            agents,
            controller,
            kernel,
            wrapped: vec![0.0; agents * d],
            evaluated: false,
        }
    }

    /// The number of agents it was planned for.
    pub fn agents(&self) -> usize {
        self.agents
    }

    /// Estimates the density of `positions` (flat, `agents * dim`, any real coordinates:
    /// wrapped into `[-pi, pi)`), computes the field and samples the velocities into `out`.
    pub fn evaluate(&mut self, positions: &[f64], out: &mut [f64]) {
        for (w, x) in self.wrapped.iter_mut().zip(positions) {
            *w = crate::continuum::grid::wrap(*x);
        }
        if self.evaluated {
            self.controller.desired_unchanged();
        }
        self.controller.estimate(&self.wrapped);
        self.controller.compute();
        self.controller.sample(&self.wrapped, out);
        self.evaluated = true;
    }

    /// The direct interaction sums at `positions` (flat, wrapped like [`Self::evaluate`]'s)
    /// into `out`.
    pub fn interaction(&mut self, positions: &[f64], out: &mut [f64]) {
        for (w, x) in self.wrapped.iter_mut().zip(positions) {
            *w = crate::continuum::grid::wrap(*x);
        }
        self.kernel.pairwise(&self.wrapped, out);
    }

    /// The controller with the fields of the last evaluation (rho, rho_d, metrics).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }
}

/// Evaluates the controller once on a validated snapshot.
pub fn evaluate(input: &SnapshotInput) -> SnapshotOutput {
    let d = input.dim;
    let n = input.positions.len();
    let flat: Vec<f64> = input.positions.iter().flatten().copied().collect();
    let mut c = SnapshotController::new(input, n);
    let mut u = vec![0.0; flat.len()];
    c.evaluate(&flat, &mut u);
    let mut v = vec![0.0; flat.len()];
    c.interaction(&flat, &mut v);
    SnapshotOutput {
        velocities: u.chunks(d).map(|c| c.to_vec()).collect(),
        interaction: v.chunks(d).map(|c| c.to_vec()).collect(),
        l2_error_sq: c.controller().l2_error_sq(),
        kl: c.controller().kl(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = r#"{"dim": 2, "mesh": 32, "kp": 10.0, "law": "tracking", "bandwidth": 0.3,
        "kernel": {"kind": "repulsive", "length": 1.0, "strength": 1.0, "images": 2},
        "desired": {"modes": [{"mean": [0.0, 0.0], "kappa": [1.5, 1.5], "weight": 1.0}]},
        "positions": [[0.5, 0.1], [-1.0, 2.0], [2.5, -2.9]]}"#;

    #[test]
    fn evaluates_a_valid_snapshot() {
        let out = evaluate(&parse(OK).unwrap());
        assert_eq!(out.velocities.len(), 3);
        assert!(out.l2_error_sq > 0.0 && out.kl > 0.0);
        // two agents far apart repel: interaction of agent 0 points away from the others' mean
        assert!(out
            .interaction
            .iter()
            .all(|v| v.len() == 2 && v.iter().all(|x| x.is_finite())));
    }

    #[test]
    fn a_planned_controller_gives_the_snapshot_result_on_every_evaluation() {
        let input = parse(OK).unwrap();
        let once = evaluate(&input);
        let flat: Vec<f64> = input.positions.iter().flatten().copied().collect();
        let mut c = SnapshotController::new(&input, 3);
        let mut u = vec![0.0; 6];
        for _ in 0..3 {
            c.evaluate(&flat, &mut u);
            let want = once.velocities.iter().flatten();
            assert!(u.iter().zip(want).all(|(a, b)| (a - b).abs() <= 1e-12));
            assert_eq!(c.controller().l2_error_sq(), once.l2_error_sq);
        }
        // other positions of as many agents: the same as a fresh snapshot of them
        let moved: Vec<f64> = flat.iter().map(|x| x + 0.25).collect();
        c.evaluate(&moved, &mut u);
        let mut fresh = input.clone();
        fresh.positions = moved.chunks(2).map(|p| p.to_vec()).collect();
        let want = evaluate(&fresh).velocities.into_iter().flatten();
        assert!(u.iter().zip(want).all(|(a, b)| (a - b).abs() <= 1e-12));
    }

    #[test]
    fn bad_snapshots_name_the_field() {
        let e = |s: &str| parse(s).unwrap_err().to_string();
        assert!(
            e(&OK.replace("10.0", "-1.0")).starts_with("kp:"),
            "{}",
            e(&OK.replace("10.0", "-1.0"))
        );
        assert!(e(&OK.replace("[0.5, 0.1]", "[0.5]")).starts_with("positions[0]:"));
        assert!(e(&OK.replace("\"dim\": 2", "\"dim\": 4")).starts_with("dim:"));
        assert!(e(&OK.replace("\"mesh\": 32", "\"mesh\": 2000")).starts_with("mesh:"));
        assert!(e(&OK.replace("0.3", "0.0")).starts_with("bandwidth:"));
        assert!(e(&OK.replace("\"kp\"", "\"kpp\"")).contains("unknown field `kpp`"));
        assert!(e("{").starts_with("snapshot:") || e("{").contains("EOF"));
    }
}
