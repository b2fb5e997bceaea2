//! The sweep specification: `--vary` axes (lists and `start:stop:step` ranges), seeds, the
//! Cartesian product as numbered trials with their folders, and each trial's configuration.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::SweepError;
use crate::config::{Config, ConfigError};

/// Most trials one sweep may hold (a typo in a range should not plan a billion trials).
pub const MAX_TRIALS: usize = 100_000;

/// The scenario's copy inside the sweep directory, so the directory is self-contained.
pub const SCENARIO_FILE: &str = "scenario.toml";

/// One varied key and its values, each a TOML value as `--set` reads it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Axis {
    pub key: String,
    pub values: Vec<String>,
}

/// One trial of the sweep: a combination of axis values and a seed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrialPlan {
    pub index: usize,
    /// The trial's folder, relative to the sweep directory.
    pub dir: String,
    /// The value of each axis, in the order of [`SweepSpec::vary`].
    pub values: Vec<String>,
    pub seed: u64,
}

/// The resolved specification, written as `sweep.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSpec {
    /// The scenario file the sweep was started from (for the record; trials read
    /// [`SCENARIO_FILE`] in the sweep directory).
    pub scenario: String,
    pub vary: Vec<Axis>,
    pub seeds: Vec<u64>,
    /// `--set` overrides common to every trial.
    pub set: Vec<String>,
    /// Run each trial through the station in lockstep with this many simulated robots.
    pub robots: Option<usize>,
    pub trials: Vec<TrialPlan>,
}

/// What the command line asks for, before it is resolved.
#[derive(Debug, Clone, Default)]
pub struct SweepRequest {
    pub scenario: std::path::PathBuf,
    /// `KEY=V1,V2,...` or `KEY=START:STOP:STEP`.
    pub vary: Vec<String>,
    pub seeds: usize,
    pub set: Vec<String>,
    pub robots: Option<usize>,
}

/// Splits `V1,V2,...` at top-level commas (not inside `[]`, `{}` or quotes).
pub fn split_values(s: &str) -> Vec<String> {
    let (mut out, mut cur, mut depth, mut quote) = (Vec::new(), String::new(), 0i32, None);
    for c in s.chars() {
        match (quote, c) {
            (Some(q), _) if c == q => quote = None,
            (Some(_), _) => {}
            (None, '"' | '\'') => quote = Some(c),
            (None, '[' | '{') => depth += 1,
            (None, ']' | '}') => depth -= 1,
            (None, ',') if depth == 0 => {
                out.push(std::mem::take(&mut cur).trim().to_string());
                continue;
            }
            _ => {}
        }
        cur.push(c);
    }
    out.push(cur.trim().to_string());
    out
}

/// Formats a range value so it reads back as the same TOML number.
fn format_number(v: f64, integer: bool) -> String {
    if integer {
        return format!("{}", v.round() as i64);
    }
    let s = format!("{v:.12}");
    let s = s.trim_end_matches('0');
    if s.ends_with('.') {
        format!("{s}0")
    } else {
        s.to_string()
    }
}

/// `START:STOP:STEP` (STOP included when the steps land on it), or `None` if `s` is no range.
fn expand_range(key: &str, s: &str) -> Option<Result<Vec<String>, SweepError>> {
    let parts: Vec<&str> = s.split(':').map(str::trim).collect();
    if parts.len() != 3 || s.contains(['[', '{', '"', '\'']) {
        return None;
    }
    let bad = |reason: &str| {
        Some(Err(SweepError::Vary {
            key: key.to_string(),
            reason: format!("range {s}: {reason}"),
        }))
    };
    let nums: Vec<f64> = match parts.iter().map(|p| p.parse::<f64>()).collect() {
        Ok(n) => n,
        Err(_) => return bad("START, STOP and STEP must be numbers"),
    };
    let (start, stop, step) = (nums[0], nums[1], nums[2]);
    if !(start.is_finite() && stop.is_finite() && step.is_finite()) {
        return bad("not finite");
    }
    if step == 0.0 || (stop - start) * step < 0.0 {
        return bad("STEP must be non-zero and lead from START to STOP");
    }
    let count = ((stop - start) / step + 1e-9).floor() + 1.0;
    if count > MAX_TRIALS as f64 {
        return bad(&format!("more than {MAX_TRIALS} values"));
    }
    let integer = parts.iter().all(|p| p.parse::<i64>().is_ok());
    let values = (0..count as usize)
        .map(|i| format_number(start + i as f64 * step, integer))
        .collect();
    Some(Ok(values))
}

/// Parses one `--vary KEY=...` argument.
pub fn parse_axis(arg: &str) -> Result<Axis, SweepError> {
    let (key, raw) = arg.split_once('=').ok_or_else(|| SweepError::Vary {
        key: arg.to_string(),
        reason: "expected KEY=V1,V2,... or KEY=START:STOP:STEP".into(),
    })?;
    let key = key.trim().to_string();
    let bad = |reason: &str| SweepError::Vary {
        key: key.clone(),
        reason: reason.to_string(),
    };
    if key.is_empty() || key.split('.').any(|p| p.is_empty()) {
        return Err(bad("the key must be a dotted path like control.kp"));
    }
    if key == "seed" {
        return Err(bad("vary the seed with --seeds K"));
    }
    let values = match expand_range(&key, raw.trim()) {
        Some(r) => r?,
        None => split_values(raw),
    };
    if values.iter().any(String::is_empty) {
        return Err(bad("an empty value"));
    }
    for (i, v) in values.iter().enumerate() {
        if values[..i].contains(v) {
            return Err(bad(&format!("the value {v} is listed twice")));
        }
    }
    Ok(Axis { key, values })
}

/// A value made safe for a folder name.
fn slug(s: &str) -> String {
    let t: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '+' | '=') {
                c
            } else {
                '_'
            }
        })
        .take(40)
        .collect();
    t
}

/// The Cartesian product of the axes (the first axis varies slowest), seeds innermost.
pub fn plan_trials(vary: &[Axis], seeds: &[u64]) -> Vec<TrialPlan> {
    let combos = vary.iter().map(|a| a.values.len()).product::<usize>();
    let mut out = Vec::with_capacity(combos * seeds.len());
    for c in 0..combos {
        let mut rest = c;
        let mut values = vec![String::new(); vary.len()];
        for (k, a) in vary.iter().enumerate().rev() {
            values[k] = a.values[rest % a.values.len()].clone();
            rest /= a.values.len();
        }
        for &seed in seeds {
            let index = out.len();
            let mut dir = format!("{index:04}");
            for (a, v) in vary.iter().zip(&values) {
                dir.push_str(&format!("-{}={}", a.key, slug(v)));
            }
            dir.push_str(&format!("-seed={seed}"));
            out.push(TrialPlan {
                index,
                dir,
                values: values.clone(),
                seed,
            });
        }
    }
    out
}

impl SweepSpec {
    /// Resolves a request and checks every trial's configuration before anything runs.
    pub fn resolve(req: &SweepRequest) -> Result<Self, SweepError> {
        if req.seeds == 0 {
            return Err(SweepError::at_least_one("--seeds"));
        }
        if req.robots == Some(0) {
            return Err(SweepError::at_least_one("--robots"));
        }
        let vary = req
            .vary
            .iter()
            .map(|a| parse_axis(a))
            .collect::<Result<Vec<_>, _>>()?;
        for (i, a) in vary.iter().enumerate() {
            if vary[..i].iter().any(|b| b.key == a.key) {
                return Err(SweepError::Vary {
                    key: a.key.clone(),
                    reason: "varied twice".into(),
                });
            }
        }
        let combos = vary
            .iter()
            .try_fold(1usize, |n, a| n.checked_mul(a.values.len()));
        match combos.and_then(|c| c.checked_mul(req.seeds)) {
            Some(n) if n <= MAX_TRIALS => {}
            _ => {
                return Err(SweepError::Arg {
                    arg: "--vary".into(),
                    reason: format!("more than {MAX_TRIALS} trials"),
                })
            }
        }
        let base = load(&req.scenario, &req.set).map_err(|source| SweepError::Config {
            trial: "base (scenario and --set)".into(),
            source,
        })?;
        let seeds: Vec<u64> = (0..req.seeds as u64).map(|i| base.seed + i).collect();
        let spec = Self {
            scenario: std::fs::canonicalize(&req.scenario)
                .unwrap_or_else(|_| req.scenario.clone())
                .display()
                .to_string(),
            trials: plan_trials(&vary, &seeds),
            vary,
            seeds,
            set: req.set.clone(),
            robots: req.robots,
        };
        for t in &spec.trials {
            spec.config(&req.scenario, t.index)?;
        }
        Ok(spec)
    }

    /// The `--set` overrides of trial `index`, in the order they apply.
    pub fn overrides(&self, index: usize) -> Vec<String> {
        let t = &self.trials[index];
        let mut sets = self.set.clone();
        if let Some(k) = self.robots {
            sets.extend(robot_overrides(k));
        }
        for (a, v) in self.vary.iter().zip(&t.values) {
            sets.push(format!("{}={v}", a.key));
        }
        sets.push(format!("seed={}", t.seed));
        sets
    }

    /// The configuration of trial `index`, from `scenario` and the trial's overrides.
    pub fn config(&self, scenario: &Path, index: usize) -> Result<Config, SweepError> {
        let t = &self.trials[index];
        let context = || {
            self.vary
                .iter()
                .zip(&t.values)
                .map(|(a, v)| format!("{}={v}", a.key))
                .chain(std::iter::once(format!("seed={}", t.seed)))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let cfg = load(scenario, &self.overrides(index)).map_err(|source| SweepError::Config {
            trial: context(),
            source,
        })?;
        if self.robots.is_some() {
            cfg.validate_for_station()
                .map_err(|source| SweepError::Config {
                    trial: context(),
                    source,
                })?;
        }
        Ok(cfg)
    }

    /// Reads `DIR/sweep.json`.
    pub fn read(dir: &Path) -> Result<Self, SweepError> {
        let path = dir.join("sweep.json");
        let text = std::fs::read_to_string(&path).map_err(|e| SweepError::NotASweep {
            dir: dir.to_path_buf(),
            reason: format!("{}: {e}", path.display()),
        })?;
        serde_json::from_str(&text).map_err(|e| SweepError::NotASweep {
            dir: dir.to_path_buf(),
            reason: format!("{}: {e}", path.display()),
        })
    }
}

/// What `trial run --robots K` sets: the station in lockstep with K simulated robots.
pub fn robot_overrides(k: usize) -> Vec<String> {
    vec![
        "station.mode=\"lockstep\"".into(),
        "station.listen=\"127.0.0.1:0\"".into(),
        format!(
            "robots.ids=[{}]",
            (1..=k).map(|i| i.to_string()).collect::<Vec<_>>().join(",")
        ),
        "robots.initial=[]".into(),
    ]
}

fn load(scenario: &Path, sets: &[String]) -> Result<Config, ConfigError> {
    Config::load(Some(scenario), sets)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_split_at_top_level_commas_only() {
        assert_eq!(split_values("1, 2,3"), ["1", "2", "3"]);
        assert_eq!(split_values("[1,2],[3,4]"), ["[1,2]", "[3,4]"]);
        assert_eq!(split_values("\"a,b\",c"), ["\"a,b\"", "c"]);
        assert_eq!(split_values("paper"), ["paper"]);
    }

    #[test]
    fn ranges_expand_inclusively_and_keep_their_type() {
        let a = parse_axis("control.kp=5:40:5").unwrap();
        assert_eq!(a.values, ["5", "10", "15", "20", "25", "30", "35", "40"]);
        let b = parse_axis("density.bandwidth=0.1:0.3:0.1").unwrap();
        assert_eq!(b.values, ["0.1", "0.2", "0.3"]);
        let c = parse_axis("x.y=3:1:-1").unwrap();
        assert_eq!(c.values, ["3", "2", "1"]);
        for bad in [
            "k.p=1:5:0",
            "k.p=5:1:1",
            "k.p=a:b:c",
            "k.p=1,1",
            "seed=1,2",
            "=1",
            "k.p",
        ] {
            assert!(parse_axis(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn product_is_row_major_with_seeds_innermost() {
        let vary = [
            Axis {
                key: "a.x".into(),
                values: vec!["1".into(), "2".into()],
            },
            Axis {
                key: "b.y".into(),
                values: vec!["[0, 1]".into(), "z".into(), "w".into()],
            },
        ];
        let t = plan_trials(&vary, &[7, 8]);
        assert_eq!(t.len(), 12);
        assert_eq!(t[0].values, ["1", "[0, 1]"]);
        assert_eq!(
            (t[1].values.clone(), t[1].seed),
            (vec!["1".into(), "[0, 1]".into()], 8)
        );
        assert_eq!(t[2].values, ["1", "z"]);
        assert_eq!(t[6].values, ["2", "[0, 1]"]);
        assert_eq!(t[0].dir, "0000-a.x=1-b.y=_0__1_-seed=7");
        assert!(t.iter().enumerate().all(|(i, p)| p.index == i));
    }
}
