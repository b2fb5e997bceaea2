//! The stability watch of a running trial: the largest displacement of an agent in each tick's
//! Euler step against the controller's resolution, and the course of the error E.
//!
//! A stable trial moves many of its agents further than the resolution only in the first
//! ticks of a uniform start, while the error decays at the rate Kp, and later only a few
//! stragglers in sparse regions, where U = w / max(rho, floor) is large (at most 0.47 % of
//! 10^4 agents, measured); a forward-Euler step that has become unstable moves a good part of
//! the swarm that far on every tick (at least 5.5 % of 10^4 agents, 11 % on average), and its
//! E stays high without any tick failing. The watch tells the two apart by the share of agents
//! and by how long the long steps last, so that such a trial ends as `unstable` rather than
//! with a high E.

use serde::Serialize;

/// Fewest consecutive ticks of long steps (or of a diverged E) that make a trial unstable.
pub const MIN_SUSTAIN_TICKS: u64 = 20;

/// A tick's steps are long when more than this share of the agents moved further than the
/// limit.
pub const LONG_STEP_SHARE: f64 = 0.01;

/// E below this (percent) counts as converged for the divergence test.
pub const CONVERGED_EBAR_PCT: f64 = 25.0;

/// E above this (percent) after convergence counts as diverged.
pub const DIVERGED_EBAR_PCT: f64 = 50.0;

/// The longest step per tick the controller resolves: its KDE bandwidth sigma or, on a grid
/// coarser than that, the grid spacing h = 2 pi / M.
pub fn resolution(bandwidth: f64, spacing: f64) -> f64 {
    bandwidth.max(spacing)
}

/// How many consecutive ticks of long steps make a trial unstable: five e-folding times of the
/// control's error (1 / Kp each, the time the start transient of a uniform start takes to
/// decay), at least [`MIN_SUSTAIN_TICKS`].
pub fn sustain_ticks(kp: f64, dt: f64) -> u64 {
    let transient = (5.0 / (kp * dt)).ceil();
    if transient.is_finite() && transient > MIN_SUSTAIN_TICKS as f64 {
        transient.min(u32::MAX as f64) as u64
    } else {
        MIN_SUSTAIN_TICKS
    }
}

/// Why a trial is unstable.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "cause", rename_all = "snake_case")]
pub enum Instability {
    /// From `from_tick` on, every tick moved more than [`LONG_STEP_SHARE`] of the agents
    /// further than `limit`, for `ticks` ticks (the longest step among them `max_step`, the
    /// largest share `share`).
    Step {
        from_tick: u64,
        ticks: u64,
        max_step: f64,
        share: f64,
        limit: f64,
    },
    /// E fell to `min_ebar_pct` and then stayed above [`DIVERGED_EBAR_PCT`] from `from_tick`
    /// on (`ebar_pct` when the watch stopped it).
    Diverged {
        from_tick: u64,
        min_ebar_pct: f64,
        ebar_pct: f64,
    },
    /// The positions or the error stopped being finite at `tick`.
    NotFinite { tick: u64 },
}

impl std::fmt::Display for Instability {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Instability::Step {
                from_tick,
                ticks,
                max_step,
                share,
                limit,
            } => write!(
                f,
                "from tick {from_tick}, {ticks} ticks in a row moved up to {:.1} % of the agents further than the controller resolves ({limit:.4}), up to {max_step:.4}",
                share * 100.0
            ),
            Instability::Diverged { from_tick, min_ebar_pct, ebar_pct } => write!(
                f,
                "E fell to {min_ebar_pct:.2} % and rose again above {DIVERGED_EBAR_PCT} % from tick {from_tick} on ({ebar_pct:.2} %)"
            ),
            Instability::NotFinite { tick } => write!(f, "positions or error not finite at tick {tick}"),
        }
    }
}

/// One tick's steps as the watch takes them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickSteps {
    /// The longest step of an agent.
    pub max: f64,
    /// The share of the agents that stepped further than the watch's limit.
    pub share: f64,
}

/// Watches one trial tick by tick; allocation-free.
#[derive(Debug, Clone)]
pub struct StabilityWatch {
    limit: f64,
    sustain: u64,
    /// First tick of the current run of long steps, its longest step and largest share.
    long_since: Option<(u64, f64, f64)>,
    /// First tick of the current run of E above [`DIVERGED_EBAR_PCT`] after convergence.
    high_since: Option<u64>,
    min_ebar: f64,
    max_step: f64,
    verdict: Option<Instability>,
}

impl StabilityWatch {
    /// A watch with step limit `limit` (domain units, see [`resolution`]) and `sustain` ticks
    /// (see [`sustain_ticks`]).
    pub fn new(limit: f64, sustain: u64) -> Self {
        Self {
            limit,
            sustain: sustain.max(1),
            long_since: None,
            high_since: None,
            min_ebar: f64::INFINITY,
            max_step: 0.0,
            verdict: None,
        }
    }

    /// Takes one tick: its longest step, the share of agents that stepped further than the
    /// limit, and E. Returns the verdict once the trial is unstable (and from then on).
    pub fn observe(&mut self, tick: u64, step: TickSteps, ebar_pct: f64) -> Option<&Instability> {
        if self.verdict.is_none() {
            self.verdict = self.judge(tick, step, ebar_pct);
        }
        self.verdict.as_ref()
    }

    fn judge(&mut self, tick: u64, step: TickSteps, ebar: f64) -> Option<Instability> {
        let TickSteps { max, share } = step;
        if !(max.is_finite() && ebar.is_finite()) {
            return Some(Instability::NotFinite { tick });
        }
        self.max_step = self.max_step.max(max);
        self.long_since = match self.long_since {
            _ if share <= LONG_STEP_SHARE => None,
            Some((from, longest, most)) => Some((from, longest.max(max), most.max(share))),
            None => Some((tick, max, share)),
        };
        if let Some((from, longest, most)) = self.long_since {
            if tick + 1 - from >= self.sustain {
                return Some(Instability::Step {
                    from_tick: from,
                    ticks: tick + 1 - from,
                    max_step: longest,
                    share: most,
                    limit: self.limit,
                });
            }
        }
        let converged = self.min_ebar < CONVERGED_EBAR_PCT;
        self.min_ebar = self.min_ebar.min(ebar);
        self.high_since = match self.high_since {
            _ if !(converged && ebar > DIVERGED_EBAR_PCT) => None,
            Some(from) => Some(from),
            None => Some(tick),
        };
        match self.high_since {
            Some(from) if tick + 1 - from >= self.sustain => Some(Instability::Diverged {
                from_tick: from,
                min_ebar_pct: self.min_ebar,
                ebar_pct: ebar,
            }),
            _ => None,
        }
    }

    /// The verdict so far (None: stable).
    pub fn verdict(&self) -> Option<&Instability> {
        self.verdict.as_ref()
    }

    /// The longest step of the ticks observed.
    pub fn max_step(&self) -> f64 {
        self.max_step
    }

    /// The step limit.
    pub fn limit(&self) -> f64 {
        self.limit
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steps(max: f64, share: f64) -> TickSteps {
        TickSteps { max, share }
    }

    #[test]
    fn a_start_transient_is_stable_and_a_sustained_long_step_is_not() {
        // the default monomodal regulation: a first step of 0.44 at sigma = 0.4 (3 % of the
        // agents beyond it), decaying at the rate Kp = 20 (measured: 0.44, 0.33, 0.28, ... then
        // about 0.01)
        let mut w = StabilityWatch::new(0.4, sustain_ticks(20.0, 0.01));
        assert_eq!(w.sustain, 25);
        for t in 0..1000u64 {
            let decay = (-(t as f64) * 0.2).exp();
            let s = steps(0.01 + 0.43 * decay, if t < 2 { 0.03 } else { 0.0 });
            assert!(w.observe(t, s, 100.0 * decay + 2.7).is_none());
        }
        assert!((w.max_step() - 0.44).abs() < 1e-12);
        // a few stragglers in sparse regions step far on every tick: stable (measured at
        // 10^4 agents, multimodal tracking: up to 47 agents, steps up to 1.6)
        let mut w = StabilityWatch::new(0.4, 25);
        assert!((0..500).all(|t| w.observe(t, steps(1.6, 0.0047), 3.1).is_none()));
        // an unstable step: 1.4 to 3.4 and more than 5 % of the agents on every tick from 10 on
        let mut w = StabilityWatch::new(0.4, 25);
        let mut verdict = None;
        for t in 0..100u64 {
            let s = if t < 10 {
                steps(0.1, 0.0)
            } else {
                steps(1.4 + (t % 5) as f64 * 0.5, 0.055 + (t % 3) as f64 * 0.01)
            };
            if let Some(v) = w.observe(t, s, 80.0) {
                verdict.get_or_insert(v.clone());
            }
        }
        match verdict {
            Some(Instability::Step {
                from_tick: 10,
                ticks: 25,
                max_step,
                share,
                limit,
            }) => assert!(max_step == 3.4 && (share - 0.075).abs() < 1e-12 && limit == 0.4),
            v => panic!("{v:?}"),
        }
        // one short tick breaks the run
        let mut w = StabilityWatch::new(0.4, 3);
        for (t, share) in [0.1, 0.1, 0.0, 0.1, 0.1].into_iter().enumerate() {
            assert!(w.observe(t as u64, steps(1.0, share), 10.0).is_none());
        }
        assert!(w.observe(5, steps(1.0, 0.1), 10.0).is_some());
    }

    #[test]
    fn an_error_that_falls_and_rises_again_is_unstable() {
        // measured with sim.interaction = "none" and the controller modelling the repulsion:
        // E fell to 9.1 % at t = 0.06 and rose to 94 to 98 % while the agents collapsed
        let mut w = StabilityWatch::new(0.4, 20);
        let e = |t: u64| {
            if t < 6 {
                100.0 - 15.0 * t as f64
            } else if t < 10 {
                9.1
            } else {
                97.0
            }
        };
        let hit = (0..100).find_map(|t| w.observe(t, steps(0.1, 0.0), e(t)).cloned());
        assert_eq!(
            hit,
            Some(Instability::Diverged {
                from_tick: 10,
                min_ebar_pct: 9.1,
                ebar_pct: 97.0
            })
        );
        // a slow start that has not converged yet is not divergence
        let mut w = StabilityWatch::new(0.4, 20);
        assert!((0..200).all(|t| w.observe(t, steps(0.1, 0.0), 80.0).is_none()));
        let mut w = StabilityWatch::new(0.4, 20);
        assert_eq!(
            w.observe(3, steps(f64::NAN, 0.0), 5.0),
            Some(&Instability::NotFinite { tick: 3 })
        );
    }

    #[test]
    fn the_resolution_and_the_sustained_stretch() {
        assert_eq!(resolution(0.4, 2.0 * std::f64::consts::PI / 200.0), 0.4);
        assert_eq!(resolution(0.1, 0.4), 0.4);
        assert_eq!(sustain_ticks(150.0, 0.01), MIN_SUSTAIN_TICKS);
        assert_eq!(sustain_ticks(1.0, 0.01), 500);
        assert_eq!(sustain_ticks(0.0, 0.01), MIN_SUSTAIN_TICKS);
    }
}
