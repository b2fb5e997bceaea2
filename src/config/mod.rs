//! The one validated configuration tree: the embedded defaults (`config/default.toml`, the one
//! place default values live), a scenario file, `SWARMLAB__*` environment and dotted
//! `--set key=value` overrides are merged, deserialised strictly (an unknown key is an error)
//! and checked for ranges. [`Config::validate_for_station`] is the one check before the
//! station runs a configuration.

mod check;
pub mod log;
pub mod network;
mod overrides;
pub mod params;
pub mod presets;
mod ranges;
pub mod robot_control;
mod stability;
pub mod station;

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::continuum::{ControlParams, Desired, DesiredSpec, InteractionMethod, KernelParams};

pub use network::{HttpConfig, LinkConfig};
pub use overrides::{apply_override, env_overrides, ENV_PREFIX};
use ranges::in_range;
pub use ranges::positive;
pub(crate) use ranges::{validate_bandwidth, validate_control, validate_grid, validate_kernel};
pub use robot_control::{RobotSafetyConfig, RobotTrackingConfig};
pub use stability::{StepEstimate, MAX_KP_DT};
pub use station::{
    next_port, pose_listen, ArenaConfig, CameraConfig, CameraSource, ClockMode, ExternalConfig,
    RecordingConfig, RecordingFormat, RobotsConfig, StallPolicy, StationConfig,
};

/// The defaults every configuration is layered on: the one place default values live. The
/// sections' `Default` impls return this file's values ([`embedded`]), serde fills nothing in.
pub(crate) const DEFAULT_TOML: &str = include_str!("../../config/default.toml");

/// The embedded defaults, parsed and checked once.
///
/// `config/default.toml` is compiled in and checked by this module's tests, so parsing it
/// cannot fail in a build whose tests pass; if it does, the panic names the key at fault.
pub(crate) fn embedded() -> &'static Config {
    static DEFAULTS: std::sync::OnceLock<Config> = std::sync::OnceLock::new();
    DEFAULTS.get_or_init(|| match Config::defaults() {
        Ok(c) => c,
        Err(e) => panic!("config/default.toml: {e}"),
    })
}

/// `Default` of each configuration section: its value in `config/default.toml`.
macro_rules! default_from_file {
    ($($ty:ty => $($field:ident).+;)*) => {
        $(impl Default for $ty {
            fn default() -> Self {
                embedded().$($field).+.clone()
            }
        })*
    };
}

default_from_file! {
    StationConfig => station;
    station::RealtimeConfig => station.realtime;
    station::ExternalConfig => station.external;
    ArenaConfig => arena;
    RobotsConfig => robots;
    CameraConfig => camera;
    RobotTrackingConfig => tracking;
    RobotSafetyConfig => safety;
    RecordingConfig => recording;
    HttpConfig => http;
    LinkConfig => link;
    log::LogConfig => log;
}

/// A range check of one section.
type SectionCheck = fn(&Config) -> Result<(), ConfigError>;

/// Largest grid, in nodes, the controller will plan.
pub(crate) const MAX_NODES: usize = 1 << 24;

/// Largest swarm a configuration describes (`agents.count`, `kernel.reference_agents`).
pub(crate) const MAX_AGENTS: usize = 10_000_000;

/// A configuration problem, always naming the key at fault.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {path}: {reason}")]
    Io { path: String, reason: String },
    #[error("{path}: invalid TOML: {reason}")]
    Syntax { path: String, reason: String },
    #[error("{key}: {reason}")]
    Invalid { key: String, reason: String },
    #[error("--set {arg}: {reason}")]
    Override { arg: String, reason: String },
    #[error("environment {var}: {reason}")]
    Env { var: String, reason: String },
    #[error("{path}: {} problem(s):\n{}", .problems.len(), .problems.iter().map(|p| format!("  {p}")).collect::<Vec<_>>().join("\n"))]
    Problems {
        path: String,
        problems: Vec<ConfigError>,
    },
}

impl ConfigError {
    pub(crate) fn invalid(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            key: key.into(),
            reason: reason.into(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// Dimension d of Omega, 1..=3.
    pub dim: usize,
    /// Nodes per axis M.
    pub mesh: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DensityConfig {
    /// Gaussian KDE bandwidth sigma.
    pub bandwidth: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub dt: f64,
    pub duration: f64,
    pub interaction: InteractionMethod,
    /// What the stability guard does with a configuration whose step it estimates too long.
    pub stability: StabilityPolicy,
}

/// `sim.stability`: the stability guard's policy ([`Config::stability_problems`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StabilityPolicy {
    /// `config check` and every trial start refuse it, naming the keys to change.
    Refuse,
    /// It runs; the trial is still watched and ends as `unstable` if its steps stay too long.
    Watch,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AgentInit {
    /// A regular lattice filling Omega (uniform initial density), as in the paper.
    Lattice,
    /// Uniform random positions from the seed.
    Random,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentsConfig {
    pub count: usize,
    pub init: AgentInit,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// Write agent positions every k-th tick.
    pub(crate) positions_every: usize,
    /// Draw PNG plots at the end of a trial.
    pub plots: bool,
}

/// The whole configuration of a trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub name: String,
    pub seed: u64,
    pub grid: GridConfig,
    pub density: DensityConfig,
    pub kernel: KernelParams,
    pub control: ControlParams,
    pub sim: SimConfig,
    pub agents: AgentsConfig,
    pub output: OutputConfig,
    pub desired: DesiredSpec,
    pub station: StationConfig,
    pub arena: ArenaConfig,
    pub robots: RobotsConfig,
    pub camera: CameraConfig,
    pub tracking: RobotTrackingConfig,
    pub safety: RobotSafetyConfig,
    pub recording: RecordingConfig,
    // the operator API and the robot link (src/config/network.rs)
    pub http: HttpConfig,
    pub link: LinkConfig,
    pub log: log::LogConfig,
}

impl Config {
    /// The embedded defaults alone.
    pub fn defaults() -> Result<Self, ConfigError> {
        Self::from_layers(None, &[])
    }

    /// Loads a scenario file over the defaults and applies `SWARMLAB__*` environment overrides,
    /// then `--set` overrides (which win).
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Self, ConfigError> {
        let tree = Self::load_tree(path, &overrides::process_env())?;
        let mut tree = tree;
        for o in overrides {
            apply_override(&mut tree, o)?;
        }
        Self::from_tree(tree)
    }

    /// Every problem of a file (with the environment's overrides), each naming its key.
    pub fn check_file(path: &Path) -> Result<Self, ConfigError> {
        let tree = Self::load_tree(Some(path), &overrides::process_env())?;
        Self::check_tree(&path.display().to_string(), tree)
    }

    /// Every problem of a merged tree, as one [`ConfigError::Problems`]: the keys' own, then
    /// (for a tree without any) the stability guard's.
    pub fn check_tree(name: &str, tree: toml::Value) -> Result<Self, ConfigError> {
        let defaults = parse("config/default.toml", DEFAULT_TOML)?;
        let mut problems = check::check_tree(tree.clone(), &defaults);
        if problems.is_empty() {
            let cfg = Self::from_tree(tree)?;
            problems = cfg.stability_problems();
            if problems.is_empty() {
                return Ok(cfg);
            }
        }
        Err(ConfigError::Problems {
            path: name.to_string(),
            problems,
        })
    }

    /// Defaults, an optional file and environment overrides, merged (not yet checked).
    pub fn load_tree(
        path: Option<&Path>,
        env: &[(String, String)],
    ) -> Result<toml::Value, ConfigError> {
        let layer = match path {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|e| ConfigError::Io {
                    path: p.display().to_string(),
                    reason: e.to_string(),
                })?;
                Some((p.display().to_string(), text))
            }
            None => None,
        };
        let mut tree = parse("config/default.toml", DEFAULT_TOML)?;
        if let Some((name, text)) = layer {
            merge(&mut tree, parse(&name, &text)?);
        }
        overrides::apply_env(&mut tree, env)?;
        Ok(tree)
    }

    /// Merges the defaults, an optional (name, TOML text) layer and overrides.
    pub fn from_layers(
        layer: Option<(&str, &str)>,
        overrides: &[String],
    ) -> Result<Self, ConfigError> {
        let mut tree = parse("config/default.toml", DEFAULT_TOML)?;
        if let Some((name, text)) = layer {
            let top = parse(name, text)?;
            merge(&mut tree, top);
        }
        for o in overrides {
            apply_override(&mut tree, o)?;
        }
        Self::from_tree(tree)
    }

    /// Deserialises a merged tree strictly and validates it.
    pub(crate) fn from_tree(tree: toml::Value) -> Result<Self, ConfigError> {
        let cfg: Config = serde_path_to_error::deserialize(tree).map_err(de_error)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Range checks that types alone cannot express.
    pub fn validate(&self) -> Result<(), ConfigError> {
        match self.problems().into_iter().next() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// The range checks section by section: the first problem of each section, and every
    /// problem of `[http]` and `[link]`.
    pub fn problems(&self) -> Vec<ConfigError> {
        let sections: [SectionCheck; 8] = [
            |c| validate_grid("grid", c.grid.dim, c.grid.mesh),
            |c| validate_bandwidth("density.bandwidth", c.density.bandwidth),
            |c| validate_kernel("kernel", &c.kernel),
            |c| validate_control("control", &c.control),
            Config::validate_core,
            |c| {
                Desired::new(&c.desired, c.grid.dim, c.agents.count as f64)
                    .map(|_| ())
                    .map_err(|e| ConfigError::invalid(e.field, e.message))
            },
            station::validate,
            log::validate,
        ];
        let mut out: Vec<ConfigError> = sections.iter().filter_map(|f| f(self).err()).collect();
        out.extend(network::validate(self));
        out
    }

    fn validate_core(&self) -> Result<(), ConfigError> {
        in_range("sim.dt", self.sim.dt, 0.0, 1.0)?;
        positive("sim.duration", self.sim.duration)?;
        if self.sim.duration / self.sim.dt > 1e8 {
            return Err(ConfigError::invalid("sim.duration", "more than 1e8 ticks"));
        }
        if self.agents.count == 0 || self.agents.count > MAX_AGENTS {
            return Err(ConfigError::invalid(
                "agents.count",
                format!("must be in 1..={MAX_AGENTS}, got {}", self.agents.count),
            ));
        }
        if self.output.positions_every == 0 {
            return Err(ConfigError::invalid(
                "output.positions_every",
                "must be >= 1",
            ));
        }
        Ok(())
    }

    /// The kernel as it acts on this configuration's swarm of `agents.count` agents (the
    /// robots' reference agents included): `kernel.strength * kernel.reference_agents / N`,
    /// 0 with `sim.interaction = "none"` ([`KernelParams::effective`]). Every path that runs a
    /// configuration's swarm (headless trials, the station's controller and virtual swarm)
    /// takes its kernel from here.
    pub fn effective_kernel(&self) -> KernelParams {
        self.kernel
            .effective(self.agents.count, self.sim.interaction)
    }

    /// Number of ticks of the trial.
    pub fn ticks(&self) -> usize {
        (self.sim.duration / self.sim.dt).round() as usize
    }

    /// The resolved configuration as TOML.
    pub(crate) fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

/// The key a deserialisation error's `path` names, or `whole` where it names the document
/// itself: the root (".") or an empty key (`"" = 1`, `{"": 1}`, whose path is "").
pub(crate) fn path_key(path: &serde_path_to_error::Path, whole: &str) -> String {
    let path = path.to_string();
    match path.trim_end_matches('.') {
        "" => whole.to_string(),
        key => key.to_string(),
    }
}

/// A deserialisation error as the key at fault and serde's first line.
pub(crate) fn de_error(e: serde_path_to_error::Error<toml::de::Error>) -> ConfigError {
    let key = path_key(e.path(), "config");
    let inner = e.into_inner().to_string();
    let inner = inner.lines().next().unwrap_or_default().to_string();
    ConfigError::invalid(key, inner)
}

fn parse(name: &str, text: &str) -> Result<toml::Value, ConfigError> {
    text.parse::<toml::Table>()
        .map(toml::Value::Table)
        .map_err(|e| ConfigError::Syntax {
            path: name.to_string(),
            reason: e.message().to_string(),
        })
}

/// Deep-merges `top` into `base`: tables merge key by key, everything else replaces.
pub(crate) fn merge(base: &mut toml::Value, top: toml::Value) {
    match (base, top) {
        (toml::Value::Table(b), toml::Value::Table(t)) => {
            for (k, v) in t {
                match b.get_mut(&k) {
                    Some(existing) if existing.is_table() && v.is_table() => merge(existing, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, t) => *b = t,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(layer: &str, sets: &[&str]) -> String {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        Config::from_layers(Some(("test.toml", layer)), &sets)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn defaults_are_valid() {
        let c = Config::defaults().unwrap();
        assert_eq!(c.grid.dim, 2);
        assert_eq!(c.ticks(), 1000);
    }

    /// Paths (dotted) where two trees differ.
    fn differences(a: &toml::Value, b: &toml::Value, at: &str, out: &mut Vec<String>) {
        match (a, b) {
            (toml::Value::Table(x), toml::Value::Table(y)) => {
                for k in x.keys().chain(y.keys().filter(|k| !x.contains_key(*k))) {
                    let path = format!("{at}{k}");
                    match (x.get(k), y.get(k)) {
                        (Some(u), Some(v)) => differences(u, v, &format!("{path}."), out),
                        _ => out.push(path),
                    }
                }
            }
            (toml::Value::Array(x), toml::Value::Array(y)) if x.len() == y.len() => {
                for (i, (u, v)) in x.iter().zip(y).enumerate() {
                    differences(u, v, &format!("{at}[{i}]."), out);
                }
            }
            _ if a != b => out.push(at.trim_end_matches('.').to_string()),
            _ => {}
        }
    }

    #[test]
    fn default_toml_is_the_only_source_of_defaults() {
        // every field the configuration serialises is written out in default.toml with the
        // value the structs end up with, and default.toml holds nothing else: a field added
        // without its line (which would need a default from elsewhere) fails here
        let file = parse("config/default.toml", DEFAULT_TOML).unwrap();
        let resolved: toml::Value = toml::from_str(&Config::defaults().unwrap().to_toml()).unwrap();
        let mut diff = Vec::new();
        differences(&resolved, &file, "", &mut diff);
        assert!(
            diff.is_empty(),
            "default.toml differs from the defaults at {diff:?}"
        );
        // sections without a serde default: a file missing a key of one is an error
        let mut bare = file.clone();
        bare["camera"].as_table_mut().unwrap().remove("alpha");
        let e = Config::from_tree(bare).unwrap_err().to_string();
        assert!(e.starts_with("camera: missing field `alpha`"), "{e}");
        // the sections' Default is the file's value; the numerics' own defaults agree with it
        let d = Config::defaults().unwrap();
        assert_eq!(CameraConfig::default(), d.camera);
        assert_eq!(HttpConfig::default(), d.http);
        assert_eq!(KernelParams::default(), d.kernel);
        assert_eq!(ControlParams::default(), d.control);
    }

    #[test]
    fn every_scenario_file_loads() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/scenarios");
        let mut n = 0;
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            Config::load(Some(&p), &[]).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
        assert!(n >= 4);
    }

    #[test]
    fn errors_name_the_key() {
        assert!(err("[control]\nkpp = 1", &[]).starts_with("control.kpp: unknown field `kpp`"));
        // an empty key names its table, or the document at the top
        assert!(err("\"\" = 1", &[]).starts_with("config: unknown field ``"));
        assert!(err("[control]\n\"\" = 1", &[]).starts_with("control: unknown field ``"));
        assert!(err("", &["control.kp=-1"]).starts_with("control.kp: must be a finite number > 0"));
        assert!(err("", &["control.kp=nan"]).starts_with("control.kp:"));
        assert!(err("", &["density.bandwidth=0"]).starts_with("density.bandwidth:"));
        assert!(err("", &["grid.mesh=4"]).starts_with("grid.mesh: must be in 8..=1024"));
        assert!(err("", &["grid.dim=4"]).starts_with("grid.dim:"));
        assert!(err("", &["grid.dim=3", "grid.mesh=300"]).contains("8..=256"));
        assert!(err("", &["agents.count=0"]).starts_with("agents.count:"));
        // the robot controller's checks, reported with the station's key names
        assert!(err("", &["safety.gamma=100"]).starts_with("safety.gamma:"));
        assert!(err("", &["safety.max_speed_m_s=0"]).starts_with("safety.max_speed_m_s:"));
        assert!(err("", &["safety.arena_margin_m=0.98"]).starts_with("safety.arena_margin_m:"));
        // the references' shaping: no faster than the robots may drive
        let e = err("", &["tracking.reference_speed_m_s=0.3"]);
        assert!(e.starts_with("tracking.reference_speed_m_s: must be at most safety.max_speed_m_s"));
        assert!(err("", &["tracking.reference_speed_m_s=0"])
            .starts_with("tracking.reference_speed_m_s:"));
        assert!(err("", &["tracking.reference_margin_m=-0.1"])
            .starts_with("tracking.reference_margin_m:"));
        assert!(err("", &["sim.dt=0"]).starts_with("sim.dt:"));
        assert!(err("", &["sim.dt=inf"]).starts_with("sim.dt:"));
        assert!(err("", &["grid.dim=3"]).starts_with("desired.modes[0].mean"));
        assert!(
            err("[control]\nlaw = \"pid\"", &[]).starts_with("control.law: unknown variant `pid`")
        );
        assert!(err("[grid\n", &[]).starts_with("test.toml: invalid TOML"));
        assert!(err("", &["nosuch.key=1"]).contains("unknown field `nosuch`"));
    }
}
