//! Length units and the maps between them. Scenario lengths (kernel length, KDE bandwidth,
//! desired density) refer to the arena: the scenario's Omega = [-pi, pi)^2 *is* the arena,
//! and the extended periodic domain the controller works on is [-2 pi, 2 pi)^2 in scenario
//! units. The core always works on [-pi, pi)^2, so core coordinates are scenario coordinates
//! times [`SCALE`] and the arena occupies [-pi/2, pi/2)^2 of the core grid. Metres map
//! linearly: `core = x_m / (W/2) * pi/2`.
//!
//! Pure geometry below the station and the recording, which both convert positions with it.

use std::f64::consts::FRAC_PI_2;

use crate::config::ArenaConfig;

/// Scenario length to core length.
pub(crate) const SCALE: f64 = 0.5;

/// Metres <-> core coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArenaMap {
    pub width_m: f64,
    pub height_m: f64,
}

impl ArenaMap {
    pub fn new(cfg: &ArenaConfig) -> Self {
        Self {
            width_m: cfg.width_m,
            height_m: cfg.height_m,
        }
    }

    /// Core coordinates of a point in metres (arena centred at the origin).
    pub fn to_core(&self, p: [f64; 2]) -> [f64; 2] {
        [
            p[0] / (self.width_m / 2.0) * FRAC_PI_2,
            p[1] / (self.height_m / 2.0) * FRAC_PI_2,
        ]
    }

    /// Metres of a point in core coordinates.
    pub(crate) fn to_m(self, q: [f64; 2]) -> [f64; 2] {
        [
            q[0] / FRAC_PI_2 * (self.width_m / 2.0),
            q[1] / FRAC_PI_2 * (self.height_m / 2.0),
        ]
    }

    /// True if a point in metres lies inside the arena shrunk by `margin`.
    pub fn contains(&self, p: [f64; 2], margin: f64) -> bool {
        p[0].abs() <= self.width_m / 2.0 - margin && p[1].abs() <= self.height_m / 2.0 - margin
    }

    /// Clamps a point in metres into the arena shrunk by `margin`.
    pub fn clamp(&self, p: [f64; 2], margin: f64) -> [f64; 2] {
        let hx = (self.width_m / 2.0 - margin).max(0.0);
        let hy = (self.height_m / 2.0 - margin).max(0.0);
        [p[0].clamp(-hx, hx), p[1].clamp(-hy, hy)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metres_round_trip_and_arena_is_inner_half() {
        let a = ArenaMap {
            width_m: 2.0,
            height_m: 2.0,
        };
        assert!((a.to_core([1.0, -1.0])[0] - FRAC_PI_2).abs() < 1e-12);
        let p = a.to_m(a.to_core([0.3, -0.7]));
        assert!((p[0] - 0.3).abs() < 1e-12 && (p[1] + 0.7).abs() < 1e-12);
    }
}
