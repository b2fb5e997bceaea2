//! Per-robot figures of one trial, from each driven tick's measured position, tracking error
//! and whether the safety layer changed the command: since when the robot has stayed at one
//! spot, and over the trial's last two time units the median tracking error and the share of
//! clamped commands (the robot table of the status, the dashboard and summary.json).

use std::collections::VecDeque;

pub use crate::model::RobotFigures;

/// A robot that stays within this distance (m) of where a stretch began has settled there.
pub const SETTLED_M: f64 = 0.05;

/// Time units the recent figures cover.
pub const RECENT_TIME_UNITS: f64 = 2.0;

/// The running tally behind [`RobotFigures`]; allocated once per trial.
#[derive(Debug, Clone)]
pub struct FigureTally {
    /// (tracking error, clamped) of the driven ticks in the recent window, oldest first.
    recent: VecDeque<(f64, bool)>,
    window: usize,
    driven: u64,
    clamped: u64,
    /// Where and when the current stretch within `SETTLED_M` of one spot began.
    spot: Option<(f64, [f64; 2])>,
}

impl FigureTally {
    /// A tally whose recent window holds the driven ticks of the last two time units at a
    /// step of `dt` time units.
    pub fn new(dt: f64) -> Self {
        let window = ((RECENT_TIME_UNITS / dt).round() as usize).clamp(1, 1 << 20);
        Self {
            recent: VecDeque::with_capacity(window),
            window,
            driven: 0,
            clamped: 0,
            spot: None,
        }
    }

    /// A driven tick at trial time `t` with the robot measured at `position` (m).
    pub fn record(&mut self, t: f64, position: [f64; 2], tracking_error_m: f64, clamped: bool) {
        if self.recent.len() == self.window {
            self.recent.pop_front();
        }
        self.recent.push_back((tracking_error_m, clamped));
        self.driven += 1;
        self.clamped += u64::from(clamped);
        let away = |a: [f64; 2]| (a[0] - position[0]).hypot(a[1] - position[1]) > SETTLED_M;
        if self.spot.is_none_or(|(_, a)| away(a)) {
            self.spot = Some((t, position));
        }
    }

    /// The figures so far.
    pub fn figures(&self) -> RobotFigures {
        if self.driven == 0 {
            return RobotFigures::default();
        }
        let mut errors: Vec<f64> = self.recent.iter().map(|r| r.0).collect();
        errors.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        let recent_clamped = self.recent.iter().filter(|r| r.1).count();
        let pct = |a: f64, b: f64| 100.0 * a / b;
        RobotFigures {
            settled_t: self.spot.map(|(t, _)| t),
            recent_tracking_error_m: Some(median),
            recent_clamped_pct: Some(pct(recent_clamped as f64, self.recent.len() as f64)),
            clamped_pct: Some(pct(self.clamped as f64, self.driven as f64)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_robot_never_driven_has_no_figures() {
        assert_eq!(FigureTally::new(0.01).figures(), RobotFigures::default());
    }

    #[test]
    fn figures_cover_the_last_two_time_units_and_settling_restarts_on_a_departure() {
        // a window of 4 ticks; driving, then within 5 cm of (0.30, 0) from t = 1, a step
        // away at t = 2.5, at rest
        let mut f = FigureTally::new(0.5);
        let ticks = [
            (0.0, 0.0, 0.3, true),
            (0.5, 0.2, 0.1, true),
            (1.0, 0.30, 0.04, false),
            (1.5, 0.33, 0.03, false),
            (2.0, 0.26, 0.06, true),
            (2.5, 0.40, 0.02, false),
            (3.0, 0.41, 0.01, false),
        ];
        for (t, x, e, c) in ticks {
            f.record(t, [x, 0.0], e, c);
        }
        let r = f.figures();
        assert_eq!(r.settled_t, Some(2.5));
        // the last four: 0.03, 0.06, 0.02, 0.01 -> sorted 0.01 0.02 0.03 0.06, median index 2
        assert_eq!(r.recent_tracking_error_m, Some(0.03));
        assert_eq!(r.recent_clamped_pct, Some(25.0));
        assert!((r.clamped_pct.unwrap() - 300.0 / 7.0).abs() < 1e-12);
        f.record(3.5, [0.40, 0.06], 0.2, false);
        assert_eq!(f.figures().settled_t, Some(3.5));
    }
}
