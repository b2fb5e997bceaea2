//! `swarmlab control --snapshot`: evaluate the controller once on logged data and report the
//! inputs, the direct interaction sums and the metrics as JSON.

use serde::{Deserialize, Serialize};

use crate::config::{
    validate_bandwidth, validate_control, validate_grid, validate_kernel, ConfigError,
};
use crate::continuum::{
    ControlParams, Controller, Desired, DesiredSpec, Grid, InteractionMethod, Kernel, KernelParams,
    Law, Sampling,
};

/// The snapshot input document: the grid, the bandwidth, the kernel, every key of `[control]`
/// at the top level (`kp` required, the others default as in the configuration), the desired
/// density and the positions.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SnapshotInput {
    pub dim: usize,
    pub mesh: usize,
    pub kp: f64,
    #[serde(default)]
    pub law: Law,
    /// `control.rho_floor` (unset: the configuration's default).
    #[serde(default)]
    pub rho_floor: Option<f64>,
    /// `control.speed_limit` (unset: none).
    #[serde(default)]
    pub speed_limit: Option<f64>,
    /// `control.sampling` (unset: the configuration's default, `auto`).
    #[serde(default)]
    pub sampling: Option<Sampling>,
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
        let key = crate::config::path_key(e.path(), "snapshot");
        ConfigError::invalid(key, e.into_inner().to_string())
    })?;
    validate_grid("snapshot", input.dim, input.mesh).map_err(|e| rename(e, "snapshot.", ""))?;
    validate_bandwidth("bandwidth", input.bandwidth)?;
    validate_kernel("kernel", &input.kernel)?;
    validate_control("control", &input.control()).map_err(|e| rename(e, "control.", ""))?;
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

impl SnapshotInput {
    /// The control parameters: the snapshot's keys over the configuration's defaults.
    pub fn control(&self) -> ControlParams {
        let d = ControlParams::default();
        ControlParams {
            law: self.law,
            kp: self.kp,
            rho_floor: self.rho_floor.unwrap_or(d.rho_floor),
            speed_limit: self.speed_limit,
            sampling: self.sampling.unwrap_or(d.sampling),
        }
    }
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
        // the kernel as it acts on a swarm of this size (mean-field strength); the snapshot
        // reports the direct interaction sums, so its agents interact pairwise
        let kernel = Kernel::new(
            input.kernel.effective(agents, InteractionMethod::Pairwise),
            d,
        );
        let mut controller = Controller::new(
            grid,
            &kernel,
            input.bandwidth,
            input.control(),
            agents as f64,
        );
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
        self.controller.compute_for(&self.wrapped);
        self.controller.sample(&self.wrapped, out);
        self.evaluated = true;
    }

    /// [`Self::evaluate`] with the target given: `rho_d` and `rho_d_dot` at the grid's nodes
    /// replace the snapshot's desired density. A target equal bit for bit to the last one is
    /// held (its flux reused), as a trial's closed loop holds a target that did not move, so
    /// that the inputs equal the trial's own bit for bit. The caller checks the lengths.
    pub fn evaluate_desired(
        &mut self,
        positions: &[f64],
        rho_d: &[f64],
        rho_d_dot: &[f64],
        out: &mut [f64],
    ) {
        let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        let held = self.evaluated
            && same(self.controller.rho_d(), rho_d)
            && same(self.controller.rho_d_dot(), rho_d_dot);
        if !held {
            let (rd, rdt) = self.controller.desired_buffers();
            rd.copy_from_slice(rho_d);
            rdt.copy_from_slice(rho_d_dot);
        }
        for (w, x) in self.wrapped.iter_mut().zip(positions) {
            *w = crate::continuum::grid::wrap(*x);
        }
        if held {
            self.controller.desired_unchanged();
        }
        self.controller.estimate(&self.wrapped);
        self.controller.compute_for(&self.wrapped);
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

    /// The controller, for diagnostics that transform what the last evaluation left out
    /// ([`Controller::velocity_field`]).
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.controller
    }
}

/// The snapshot document of a trial's configuration, without positions: its grid, bandwidth,
/// kernel (zero strength without interaction), every `[control]` key and its desired density
/// with the modes at their initial means (a snapshot's target is static; the trial's target
/// of each tick is given with the positions to [`SnapshotController::evaluate_desired`]).
pub fn document_of(cfg: &crate::config::Config) -> serde_json::Value {
    let mut kernel = cfg.kernel;
    if cfg.sim.interaction == InteractionMethod::None {
        kernel.strength = 0.0;
    }
    let mut desired = cfg.desired.clone();
    for m in &mut desired.modes {
        m.trajectory.clear();
    }
    let c = cfg.control;
    serde_json::json!({
        "dim": cfg.grid.dim,
        "mesh": cfg.grid.mesh,
        "kp": c.kp,
        "law": c.law,
        "rho_floor": c.rho_floor,
        "speed_limit": c.speed_limit,
        "sampling": c.sampling,
        "bandwidth": cfg.density.bandwidth,
        "kernel": kernel,
        "desired": desired,
    })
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

    /// OK with `extra` merged into its top level.
    fn with(extra: serde_json::Value) -> String {
        let mut doc: serde_json::Value = serde_json::from_str(OK).unwrap();
        for (k, v) in extra.as_object().unwrap() {
            doc[k] = v.clone();
        }
        doc.to_string()
    }

    #[test]
    fn every_control_key_is_accepted() {
        // every key `[control]` has, each off its default, comes back as the snapshot's control
        let want = ControlParams {
            law: Law::Paper,
            kp: 7.0,
            rho_floor: 0.02,
            speed_limit: Some(0.05),
            sampling: Sampling::Cubic,
        };
        let keys = serde_json::to_value(want).unwrap();
        assert_eq!(keys.as_object().unwrap().len(), 5, "{keys}");
        let input = parse(&with(keys)).unwrap();
        assert_eq!(input.control(), want);
        // unset keys are the configuration's defaults
        let bare = parse(OK).unwrap().control();
        let d = crate::config::Config::defaults().unwrap().control;
        assert_eq!(
            (bare.rho_floor, bare.speed_limit, bare.sampling),
            (d.rho_floor, d.speed_limit, d.sampling)
        );
    }

    #[test]
    fn control_keys_act_on_the_velocities() {
        let speeds = |extra: serde_json::Value| {
            let out = evaluate(&parse(&with(extra)).unwrap());
            out.velocities
                .iter()
                .map(|u| u.iter().map(|x| x * x).sum::<f64>().sqrt())
                .collect::<Vec<_>>()
        };
        let free = speeds(serde_json::json!({}));
        assert!(free.iter().any(|s| *s > 0.05), "{free:?}");
        let capped = speeds(serde_json::json!({"speed_limit": 0.05}));
        assert!(capped.iter().all(|s| *s <= 0.05 + 1e-12), "{capped:?}");
        // M = 32, sigma = 0.3: auto resolves to cubic (linear is off by more than 1 %)
        let grid = Grid::new(2, 32);
        assert_eq!(Sampling::Auto.resolve(&grid, 0.3), Sampling::Cubic);
        assert_eq!(
            speeds(serde_json::json!({})),
            speeds(serde_json::json!({"sampling": "cubic"}))
        );
        assert_ne!(free, speeds(serde_json::json!({"sampling": "linear"})));
        // a floor above the estimate everywhere scales every velocity down
        let floored = speeds(serde_json::json!({"rho_floor": 1.0}));
        assert!(
            floored.iter().zip(&free).all(|(a, b)| a <= b),
            "{floored:?} {free:?}"
        );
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
        for (extra, key) in [
            (serde_json::json!({"rho_floor": 0.0}), "rho_floor:"),
            (serde_json::json!({"rho_floor": 2.0}), "rho_floor:"),
            (serde_json::json!({"speed_limit": -1.0}), "speed_limit:"),
            (serde_json::json!({"sampling": "quadratic"}), "sampling:"),
            (serde_json::json!({"law": "pid"}), "law:"),
        ] {
            let msg = e(&with(extra));
            assert!(msg.starts_with(key), "{key} {msg}");
        }
        assert!(e("{").starts_with("snapshot:") || e("{").contains("EOF"));
        // an empty key is the snapshot's unknown field
        assert!(e("{\"\"").starts_with("snapshot:"), "{}", e("{\"\""));
        assert!(e("{\"\": 1}").starts_with("snapshot:"));
    }
}
