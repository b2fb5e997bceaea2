//! A live change of Kp, law, bandwidth, speed limit or desired density, on one path:
//!
//! 1. [`check`]: the change is merged into a copy of the running configuration by
//!    [`LiveChange::apply_to`], checked against the range table (`config::params`: the merged
//!    parameters, or the desired density), then tried on a scratch controller built from that
//!    copy at the trial's current positions and time and one tick later. A change that makes
//!    the desired density, the estimated density, the flux or the commands non-finite is
//!    refused, naming the field; the running controller is never touched by the check.
//! 2. The supervisor queues it and applies it at the next tick boundary with the same
//!    [`LiveChange::apply_to`] (`trial::api`), writes it as a `set_params` / `set_desired`
//!    event, and answers with that tick.
//! 3. The parameter history is read back from those events by the recording reader
//!    (`api::params`).

use crate::config::params::{check_desired, check_params, LiveParams};
use crate::config::{Config, ConfigError};
use crate::continuum::{Controller, Desired, DesiredSpec, Grid, Kernel};
use crate::model::{ParamsPatch, StationError};
use crate::station::arena::{core_bandwidth, core_kernel, ArenaDesired};

/// What a live change is tried against: the running configuration, the positions the
/// density is estimated from and sampled at (core units, stride 2), and the time.
#[derive(Debug, Clone)]
pub struct Scratch {
    pub cfg: Box<Config>,
    pub positions: Vec<f64>,
    pub t: f64,
}

/// A live change: a parameter patch or a new desired density.
#[derive(Debug, Clone, PartialEq)]
pub enum LiveChange {
    Params(ParamsPatch),
    Desired(DesiredSpec),
}

fn invalid(e: ConfigError) -> StationError {
    match e {
        ConfigError::Invalid { key, reason } => StationError::invalid(key, reason),
        other => StationError::invalid("body", other.to_string()),
    }
}

impl LiveChange {
    /// The one merge of a change into a configuration: the patch's fields that are present
    /// (`speed_limit: null` clears the limit), or the desired density.
    pub(crate) fn apply_to(&self, cfg: &mut Config) {
        match self {
            LiveChange::Params(p) => {
                if let Some(kp) = p.kp {
                    cfg.control.kp = kp;
                }
                if let Some(law) = p.law {
                    cfg.control.law = law;
                }
                if let Some(s) = p.speed_limit {
                    cfg.control.speed_limit = s;
                }
                if let Some(b) = p.bandwidth {
                    cfg.density.bandwidth = b;
                }
            }
            LiveChange::Desired(spec) => cfg.desired = spec.clone(),
        }
    }

    /// The range table's verdict on this change applied to `cfg` (the running configuration;
    /// with no trial running, the station's base configuration, so a bad body is a 422 whether
    /// or not a trial runs).
    pub(crate) fn check_ranges_on(&self, cfg: &Config) -> Result<(), StationError> {
        let mut merged = cfg.clone();
        self.apply_to(&mut merged);
        self.check_ranges(&merged)
    }

    /// The range table's verdict on `merged` (a configuration with this change applied).
    fn check_ranges(&self, merged: &Config) -> Result<(), StationError> {
        match self {
            LiveChange::Params(p) if *p == ParamsPatch::default() => {
                Err(StationError::invalid("params", "nothing to change"))
            }
            LiveChange::Params(_) => {
                check_params(&LiveParams::of(merged), merged.grid.mesh).map_err(invalid)
            }
            LiveChange::Desired(spec) => {
                check_desired(spec).map_err(invalid)?;
                // what the supervisor builds from it must build
                Desired::new(spec, 2, merged.agents.count as f64).map_err(|e| {
                    let f = e.field.strip_prefix("desired.").unwrap_or(&e.field);
                    StationError::invalid(f, e.message.clone())
                })?;
                Ok(())
            }
        }
    }

    /// The field a non-finite result is blamed on: the one changed field of a patch, or the
    /// first of several.
    fn blame(&self) -> &'static str {
        match self {
            LiveChange::Desired(_) => "modes",
            LiveChange::Params(p) => {
                if p.kp.is_some() {
                    "kp"
                } else if p.bandwidth.is_some() {
                    "bandwidth"
                } else if p.speed_limit.is_some() {
                    "speed_limit"
                } else {
                    "law"
                }
            }
        }
    }
}

/// Checks `change` against the ranges, then on a scratch controller; `Ok` means it may be
/// applied. Costs one controller plan and two ticks of compute; run it off the tick thread.
pub fn check(s: &Scratch, change: &LiveChange) -> Result<(), StationError> {
    let mut cfg = (*s.cfg).clone();
    change.apply_to(&mut cfg);
    change.check_ranges(&cfg)?;
    let field = change.blame();
    let bad = |what: &str| {
        StationError::invalid(
            field,
            format!("refused: with this value the {what} would not be finite (tried on a scratch copy; the trial runs on unchanged)"),
        )
    };
    let grid = Grid::new(2, cfg.grid.mesh);
    let total = cfg.agents.count as f64;
    let kernel = Kernel::new(core_kernel(&cfg), 2);
    let mut ctl = Controller::new(grid, &kernel, core_bandwidth(&cfg), cfg.control, total);
    let mut desired = ArenaDesired::new(&cfg.desired, grid, total, &cfg.arena)
        .map_err(|e| StationError::invalid(field, e))?;
    let mut u = vec![0.0; s.positions.len()];
    for t in [s.t, s.t + cfg.sim.dt] {
        {
            let (rd, rdt) = ctl.desired_buffers();
            desired.evaluate(t, rd, rdt);
            if !rd.iter().chain(rdt.iter()).all(|x| x.is_finite()) {
                return Err(bad("desired density"));
            }
        }
        ctl.estimate(&s.positions);
        if !ctl.rho().iter().all(|x| x.is_finite()) {
            return Err(bad("estimated density"));
        }
        ctl.compute();
        if !ctl.flux().iter().flatten().all(|x| x.is_finite()) {
            return Err(bad("control field"));
        }
        ctl.sample(&s.positions, &mut u);
        if !u.iter().all(|x| x.is_finite()) {
            return Err(bad("commands"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch() -> Scratch {
        let cfg = Config::load(None, &["grid.mesh=64".into(), "agents.count=40".into()]).unwrap();
        let n = cfg.agents.count;
        let positions = crate::station::initial_virtual(&cfg, n);
        Scratch {
            cfg: Box::new(cfg),
            positions,
            t: 0.5,
        }
    }

    fn field(r: Result<(), StationError>) -> String {
        match r {
            Err(StationError::Invalid { field, .. }) => field,
            other => panic!("{other:?}"),
        }
    }

    fn desired(json: serde_json::Value) -> LiveChange {
        LiveChange::Desired(serde_json::from_value(json).unwrap())
    }

    #[test]
    fn safe_changes_pass_and_unsafe_ones_name_the_field() {
        let s = scratch();
        let p = |kp: Option<f64>, bandwidth: Option<f64>| {
            LiveChange::Params(ParamsPatch {
                kp,
                bandwidth,
                ..ParamsPatch::default()
            })
        };
        check(&s, &p(Some(30.0), None)).unwrap();
        check(&s, &p(None, Some(0.5))).unwrap();
        check(
            &s,
            &desired(
                serde_json::json!({"modes": [{"mean": [1.0, 0.0], "kappa": [3.0, 3.0],
            "trajectory": [{"kind": "orbit", "center": [0.0, 0.0], "angular_speed": 0.5}]}]}),
            ),
        )
        .unwrap();
        assert_eq!(field(check(&s, &p(Some(1e308), None))), "kp");
        assert_eq!(field(check(&s, &p(None, Some(0.001)))), "bandwidth");
        assert_eq!(
            field(check(
                &s,
                &desired(
                    serde_json::json!({"modes": [{"mean": [100.0, 0.0], "kappa": [2.0, 2.0]}]})
                )
            )),
            "modes[0].mean"
        );
        assert_eq!(
            field(check(
                &s,
                &desired(
                    serde_json::json!({"modes": [{"mean": [0.0, 0.0], "kappa": [700.0, 700.0]}]})
                )
            )),
            "modes[0].kappa"
        );
    }

    #[test]
    fn apply_to_merges_present_fields_only_and_null_clears_the_speed_limit() {
        let mut cfg = (*scratch().cfg).clone();
        cfg.control.speed_limit = Some(2.0);
        let before = cfg.clone();
        let kp = LiveChange::Params(ParamsPatch {
            kp: Some(12.5),
            ..ParamsPatch::default()
        });
        kp.apply_to(&mut cfg);
        assert_eq!(cfg.control.kp, 12.5);
        assert_eq!(cfg.control.law, before.control.law);
        assert_eq!(cfg.control.speed_limit, Some(2.0));
        assert_eq!(cfg.density.bandwidth, before.density.bandwidth);
        let clear = LiveChange::Params(ParamsPatch {
            speed_limit: Some(None),
            bandwidth: Some(0.3),
            ..ParamsPatch::default()
        });
        clear.apply_to(&mut cfg);
        assert_eq!(cfg.control.speed_limit, None);
        assert_eq!(cfg.density.bandwidth, 0.3);
        assert_eq!(cfg.control.kp, 12.5);
        // an empty patch is refused by the range check, naming `params`
        let empty = LiveChange::Params(ParamsPatch::default());
        assert_eq!(field(check(&scratch(), &empty)), "params");
    }

    #[test]
    fn the_ends_of_the_ranges_are_safe_and_a_broken_state_is_refused() {
        // every value in range, but Kp at its maximum with a tiny floor on a crowded grid
        // stays finite: the scratch run agrees with the ranges for the documented ends
        let s = scratch();
        let c = LiveChange::Params(ParamsPatch {
            kp: Some(crate::config::params::KP_MAX),
            speed_limit: Some(Some(crate::config::params::SPEED_LIMIT_MAX)),
            ..ParamsPatch::default()
        });
        check(&s, &c).unwrap();
        // a scratch copy with a non-finite position (never from a live trial) is refused
        let mut broken = s.clone();
        broken.positions[0] = f64::NAN;
        assert!(check(&broken, &c).is_err());
    }
}
