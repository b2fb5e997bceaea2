//! The live parameters of a trial (Kp, law, bandwidth, speed limit, the desired density)
//! and the one table of their documented ranges: `GET /api/v1/params` describes it, the
//! OpenAPI document quotes it, and every live change is checked against it before the
//! station tries the change on a scratch controller.

use serde::{Deserialize, Serialize};

use super::{Config, ConfigError};
use crate::continuum::{DesiredSpec, Law, Segment};

/// Largest proportional gain a live change may set (1 / time unit).
pub(crate) const KP_MAX: f64 = 1000.0;
/// Largest speed limit (scenario units per time unit).
pub(crate) const SPEED_LIMIT_MAX: f64 = 1000.0;
/// Largest von Mises concentration of a desired mode: at 500 a mode's width 1/sqrt(kappa)
/// is 0.045, below one cell of a 200-node grid (0.063); sharper modes are not resolved.
pub(crate) const KAPPA_MAX: f64 = 500.0;
/// Largest relative weight of a mode.
pub(crate) const WEIGHT_MAX: f64 = 1e6;
/// Largest angular speed of an orbit (rad per time unit).
pub(crate) const ANGULAR_SPEED_MAX: f64 = 100.0;
/// Longest trajectory segment (time units).
pub(crate) const DURATION_MAX: f64 = 1e6;
/// Largest speed of a mode's mean along a line or orbit (scenario units per time unit).
pub(crate) const MODE_SPEED_MAX: f64 = 1000.0;
/// Most modes of a desired density.
pub(crate) const MAX_MODES: usize = 64;
/// Most segments of one mode's trajectory.
pub(crate) const MAX_SEGMENTS: usize = 256;

const PI: f64 = std::f64::consts::PI;

/// The running values of the live-changeable control parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct LiveParams {
    pub kp: f64,
    #[schema(value_type = String)]
    pub law: Law,
    /// KDE bandwidth sigma (scenario units).
    pub bandwidth: f64,
    /// `null`: no limit.
    pub speed_limit: Option<f64>,
}

impl LiveParams {
    pub fn of(cfg: &Config) -> Self {
        Self {
            kp: cfg.control.kp,
            law: cfg.control.law,
            bandwidth: cfg.density.bandwidth,
            speed_limit: cfg.control.speed_limit,
        }
    }
}

/// A documented range: numbers in `[min, max]` (an end excluded when marked), or one of
/// a set of names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(untagged)]
pub enum Range {
    Number {
        min: f64,
        max: f64,
        min_exclusive: bool,
        max_exclusive: bool,
    },
    Values {
        values: Vec<String>,
    },
}

impl Range {
    const fn closed(min: f64, max: f64) -> Self {
        Self::Number {
            min,
            max,
            min_exclusive: false,
            max_exclusive: false,
        }
    }

    const fn above(min: f64, max: f64) -> Self {
        Self::Number {
            min,
            max,
            min_exclusive: true,
            max_exclusive: false,
        }
    }

    /// Whether `x` is finite and inside.
    pub fn contains(&self, x: f64) -> bool {
        match *self {
            Self::Number {
                min,
                max,
                min_exclusive,
                max_exclusive,
            } => {
                x.is_finite()
                    && (if min_exclusive { x > min } else { x >= min })
                    && (if max_exclusive { x < max } else { x <= max })
            }
            Self::Values { .. } => false,
        }
    }

    fn describe(&self) -> String {
        match self {
            Self::Number {
                min,
                max,
                min_exclusive,
                max_exclusive,
            } => format!(
                "{}{min}, {max}{}",
                if *min_exclusive { "(" } else { "[" },
                if *max_exclusive { ")" } else { "]" }
            ),
            Self::Values { values } => values.join(" | "),
        }
    }
}

/// One row of the parameter table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ParamSpec {
    /// The field as a request names it (`kp`, `modes[].kappa`).
    pub name: String,
    pub unit: String,
    pub description: String,
    pub range: Range,
    /// `null` is accepted (and means "none").
    pub(crate) nullable: bool,
}

fn row(name: &str, unit: &str, description: &str, range: Range, nullable: bool) -> ParamSpec {
    ParamSpec {
        name: name.into(),
        unit: unit.into(),
        description: description.into(),
        range,
        nullable,
    }
}

/// One grid spacing of a `mesh`-node grid in scenario units (the grid spans 4 pi).
pub(crate) fn grid_spacing(mesh: usize) -> f64 {
    4.0 * PI / mesh.max(1) as f64
}

/// The parameter table for a trial on a `mesh`-node grid (the bandwidth's lower end is one
/// grid spacing).
pub fn table(mesh: usize) -> Vec<ParamSpec> {
    let time = "time unit";
    vec![
        row(
            "kp",
            "1/time unit",
            "proportional gain of the density error",
            Range::above(0.0, KP_MAX),
            false,
        ),
        row(
            "law",
            "",
            "macroscopic control law: tracking (e_t = -Kp e) or paper (equation 10)",
            Range::Values {
                values: vec!["tracking".into(), "paper".into()],
            },
            false,
        ),
        row(
            "bandwidth",
            "scenario length",
            "KDE bandwidth sigma; at least one grid spacing (4 pi / grid.mesh)",
            Range::closed(grid_spacing(mesh), PI),
            false,
        ),
        row(
            "speed_limit",
            "scenario length/time unit",
            "bound on each agent's speed; null: none",
            Range::above(0.0, SPEED_LIMIT_MAX),
            true,
        ),
        row(
            "modes[].mean",
            "scenario length",
            "mean of a desired mode at t = 0, each coordinate inside the arena",
            Range::closed(-PI, PI),
            false,
        ),
        row(
            "modes[].kappa",
            "",
            "von Mises concentration per axis (0: uniform along it)",
            Range::closed(0.0, KAPPA_MAX),
            false,
        ),
        row(
            "modes[].weight",
            "",
            "relative weight of a mode",
            Range::above(0.0, WEIGHT_MAX),
            false,
        ),
        row(
            "modes[].trajectory[].duration",
            time,
            "duration of a hold, line or orbit segment",
            Range::above(0.0, DURATION_MAX),
            false,
        ),
        row(
            "modes[].trajectory[].to",
            "scenario length",
            "end of a line segment, inside the arena",
            Range::closed(-PI, PI),
            false,
        ),
        row(
            "modes[].trajectory[].center",
            "scenario length",
            "centre of an orbit, inside the arena",
            Range::closed(-PI, PI),
            false,
        ),
        row(
            "modes[].trajectory[].radius",
            "scenario length",
            "radius of an orbit",
            Range::above(0.0, 2.0 * PI),
            false,
        ),
        row(
            "modes[].trajectory[].angular_speed",
            "rad/time unit",
            "angular speed of an orbit (positive: counter-clockwise)",
            Range::closed(-ANGULAR_SPEED_MAX, ANGULAR_SPEED_MAX),
            false,
        ),
        row(
            "modes[].trajectory[].phase",
            "rad",
            "start angle of an orbit",
            Range::closed(-1e6, 1e6),
            false,
        ),
        row(
            "modes[].speed",
            "scenario length/time unit",
            "speed of a mode's mean along a line or orbit",
            Range::closed(0.0, MODE_SPEED_MAX),
            false,
        ),
    ]
}

/// The finest grid a configuration allows: the table's ranges are widest there (the
/// bandwidth's lower end is one grid spacing).
pub fn finest_mesh() -> usize {
    crate::continuum::grid::MESH_RANGE.1
}

/// The range of `name` over every grid a trial may run on (see [`finest_mesh`]): what the
/// OpenAPI document states, and what a request is checked against before the running
/// trial's own range is.
pub fn widest_range(name: &str) -> Option<Range> {
    table(finest_mesh())
        .into_iter()
        .find(|r| r.name == name)
        .map(|r| r.range)
}

/// Checks `x` against the widest range of the table row `name`, naming `field`.
pub fn check_widest(field: &str, name: &str, x: f64) -> Result<(), ConfigError> {
    check(field.into(), name, x, finest_mesh())
}

fn range_of(name: &str, mesh: usize) -> Range {
    table(mesh)
        .into_iter()
        .find(|r| r.name == name)
        .map(|r| r.range)
        .unwrap_or(Range::closed(f64::NEG_INFINITY, f64::INFINITY))
}

fn check(field: String, name: &str, x: f64, mesh: usize) -> Result<(), ConfigError> {
    let r = range_of(name, mesh);
    if r.contains(x) {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            field,
            format!("must be in {}, got {x}", r.describe()),
        ))
    }
}

/// Checks the live control parameters against the table (grid of `mesh` nodes).
pub(crate) fn check_params(p: &LiveParams, mesh: usize) -> Result<(), ConfigError> {
    check("kp".into(), "kp", p.kp, mesh)?;
    check("bandwidth".into(), "bandwidth", p.bandwidth, mesh)?;
    if let Some(s) = p.speed_limit {
        check("speed_limit".into(), "speed_limit", s, mesh)?;
    }
    Ok(())
}

/// Checks a desired density against the table (2-D); fields are named as in the request
/// (`modes[1].trajectory[0].angular_speed`).
pub(crate) fn check_desired(spec: &DesiredSpec) -> Result<(), ConfigError> {
    let m = 200; // no grid-dependent row is used here
    if spec.modes.is_empty() {
        return Err(ConfigError::invalid("modes", "needs at least one mode"));
    }
    if spec.modes.len() > MAX_MODES {
        return Err(ConfigError::invalid(
            "modes",
            format!("at most {MAX_MODES} modes"),
        ));
    }
    for (i, mode) in spec.modes.iter().enumerate() {
        let f = |s: &str| format!("modes[{i}].{s}");
        let coords = |v: &[f64], field: String, name: &str| -> Result<(), ConfigError> {
            if v.len() != 2 {
                return Err(ConfigError::invalid(
                    field,
                    format!("needs 2 coordinates, got {}", v.len()),
                ));
            }
            v.iter().try_for_each(|x| check(field.clone(), name, *x, m))
        };
        coords(&mode.mean, f("mean"), "modes[].mean")?;
        coords(&mode.kappa, f("kappa"), "modes[].kappa")?;
        check(f("weight"), "modes[].weight", mode.weight, m)?;
        if mode.trajectory.len() > MAX_SEGMENTS {
            return Err(ConfigError::invalid(
                f("trajectory"),
                format!("at most {MAX_SEGMENTS} segments"),
            ));
        }
        let mut here = [mode.mean[0], mode.mean[1]];
        for (j, seg) in mode.trajectory.iter().enumerate() {
            let g = |s: &str| format!("modes[{i}].trajectory[{j}].{s}");
            let t = "modes[].trajectory[].";
            match seg {
                Segment::Hold { duration } => {
                    check(g("duration"), &format!("{t}duration"), *duration, m)?
                }
                Segment::Line { to, duration } => {
                    coords(to, g("to"), &format!("{t}to"))?;
                    check(g("duration"), &format!("{t}duration"), *duration, m)?;
                    let speed = (to[0] - here[0]).hypot(to[1] - here[1]) / duration;
                    check(g("to"), "modes[].speed", speed, m)?;
                    here = [to[0], to[1]];
                }
                Segment::Orbit {
                    center,
                    angular_speed,
                    radius,
                    phase,
                    duration,
                } => {
                    coords(center, g("center"), &format!("{t}center"))?;
                    check(
                        g("angular_speed"),
                        &format!("{t}angular_speed"),
                        *angular_speed,
                        m,
                    )?;
                    let r = match radius {
                        Some(r) => {
                            check(g("radius"), &format!("{t}radius"), *r, m)?;
                            *r
                        }
                        None => (here[0] - center[0]).hypot(here[1] - center[1]),
                    };
                    if let Some(p) = phase {
                        check(g("phase"), &format!("{t}phase"), *p, m)?;
                    }
                    if let Some(d) = duration {
                        check(g("duration"), &format!("{t}duration"), *d, m)?;
                    }
                    check(
                        g("angular_speed"),
                        "modes[].speed",
                        r * angular_speed.abs(),
                        m,
                    )?;
                    let ph = phase.unwrap_or((here[1] - center[1]).atan2(here[0] - center[0]));
                    let end = ph + angular_speed * duration.unwrap_or(0.0);
                    here = [center[0] + r * end.cos(), center[1] + r * end.sin()];
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(json: serde_json::Value) -> DesiredSpec {
        serde_json::from_value(json).unwrap()
    }

    fn field(e: ConfigError) -> String {
        match e {
            ConfigError::Invalid { key, .. } => key,
            other => panic!("{other}"),
        }
    }

    #[test]
    fn params_outside_the_table_are_named() {
        let ok = LiveParams {
            kp: 20.0,
            law: Law::Tracking,
            bandwidth: 0.4,
            speed_limit: None,
        };
        check_params(&ok, 200).unwrap();
        check_params(
            &LiveParams {
                speed_limit: Some(2.0),
                ..ok
            },
            200,
        )
        .unwrap();
        for (bad, name) in [
            (LiveParams { kp: 1e308, ..ok }, "kp"),
            (LiveParams { kp: 0.0, ..ok }, "kp"),
            (LiveParams { kp: f64::NAN, ..ok }, "kp"),
            (
                LiveParams {
                    bandwidth: 0.001,
                    ..ok
                },
                "bandwidth",
            ),
            (
                LiveParams {
                    bandwidth: 4.0,
                    ..ok
                },
                "bandwidth",
            ),
            (
                LiveParams {
                    speed_limit: Some(f64::INFINITY),
                    ..ok
                },
                "speed_limit",
            ),
        ] {
            assert_eq!(field(check_params(&bad, 200).unwrap_err()), name);
        }
        // the bandwidth's lower end follows the grid
        assert!(check_params(
            &LiveParams {
                bandwidth: 0.1,
                ..ok
            },
            200
        )
        .is_ok());
        assert_eq!(
            field(
                check_params(
                    &LiveParams {
                        bandwidth: 0.1,
                        ..ok
                    },
                    64
                )
                .unwrap_err()
            ),
            "bandwidth"
        );
    }

    #[test]
    fn desired_outside_the_table_is_named() {
        let presets = [
            serde_json::json!({"modes": [{"mean": [2.0943951023931953, 0.0], "kappa": [2.2, 2.2],
                "trajectory": [{"kind": "hold", "duration": 1.0},
                               {"kind": "orbit", "center": [0.0, 0.0], "angular_speed": 0.785}]}]}),
            serde_json::json!({"modes": [{"mean": [0.0, 0.0], "kappa": [500.0, 0.0],
                "trajectory": [{"kind": "line", "to": [1.0, 1.0], "duration": 2.0}]}]}),
        ];
        for p in presets {
            check_desired(&spec(p)).unwrap();
        }
        for (bad, name) in [
            (
                serde_json::json!({"modes": [{"mean": [100.0, 0.0], "kappa": [2.0, 2.0]}]}),
                "modes[0].mean",
            ),
            (
                serde_json::json!({"modes": [{"mean": [0.0, 0.0], "kappa": [700.0, 2.0]}]}),
                "modes[0].kappa",
            ),
            (
                serde_json::json!({"modes": [{"mean": [0.0, 0.0], "kappa": [1e308, 1e308]}]}),
                "modes[0].kappa",
            ),
            (
                serde_json::json!({"modes": [{"mean": [0.0, 0.0], "kappa": [1.0, 1.0]},
                {"mean": [1.0, 0.0], "kappa": [1.0, 1.0],
                 "trajectory": [{"kind": "orbit", "center": [0.0, 0.0], "angular_speed": 1e308}]}]}),
                "modes[1].trajectory[0].angular_speed",
            ),
            (
                serde_json::json!({"modes": [{"mean": [0.0, 0.0], "kappa": [1.0, 1.0],
                 "trajectory": [{"kind": "line", "to": [3.0, 0.0], "duration": 1e-9}]}]}),
                "modes[0].trajectory[0].to",
            ),
            (serde_json::json!({"modes": []}), "modes"),
        ] {
            assert_eq!(field(check_desired(&spec(bad)).unwrap_err()), name);
        }
    }

    #[test]
    fn the_table_names_every_live_field() {
        let t = table(200);
        for name in [
            "kp",
            "law",
            "bandwidth",
            "speed_limit",
            "modes[].kappa",
            "modes[].mean",
        ] {
            assert!(t.iter().any(|r| r.name == name), "{name}");
        }
        assert!(range_of("kp", 200).contains(KP_MAX));
        assert!(!range_of("kp", 200).contains(0.0));
        // the widest bandwidth range holds every grid's
        let wide = widest_range("bandwidth").unwrap();
        assert!(wide.contains(grid_spacing(finest_mesh())) && wide.contains(PI));
        assert!(check_widest("bandwidth", "bandwidth", grid_spacing(64)).is_ok());
        assert!(check_widest("kp", "kp", -1.0).is_err());
    }
}
