//! `[tracking]` and `[safety]`: the robot control chain's sections (feedback linearisation
//! onto the references, the CBF safety QP), and the chain's configuration built from them with
//! `[robots]` and `[arena]`, its errors named by configuration key.

use serde::{Deserialize, Serialize};

use super::ConfigError;
use crate::robotics::{
    Arena, ControllerConfig, DriveGeometry, ReferenceShape, SafetyConfig, TrackingConfig,
    TrackingGains,
};

/// `[tracking]`: feedback linearisation of the robots onto their references.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotTrackingConfig {
    /// Distance of the controlled point ahead of the wheel axle, metres.
    pub(crate) b_m: f64,
    /// Proportional gain on the position error, 1/s.
    pub gain: f64,
    /// A reference further than this from its robot is pulled back towards it, metres.
    pub(crate) leash_m: f64,
    /// Fastest a robot's reference moves, m/s (at most `safety.max_speed_m_s`).
    pub(crate) reference_speed_m_s: f64,
    /// Room between the references beyond the safety filter's distance, and inside its arena
    /// margin, metres.
    pub(crate) reference_margin_m: f64,
}

/// `[safety]`: what the CBF safety QP keeps (see `robotics::safety`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSafetyConfig {
    /// Minimum distance between robot centres, metres.
    pub min_distance_m: f64,
    /// Robot centres stay this far inside the arena, metres.
    pub(crate) arena_margin_m: f64,
    /// Class-K gain of the barrier conditions, 1/s (`gamma / station.tick_hz <= 1`).
    pub(crate) gamma: f64,
    /// Bound on each component of a robot's point-B velocity, m/s.
    pub(crate) max_speed_m_s: f64,
    /// Active-set iteration cap per QP solve (raised to 3 times the constraint count when
    /// lower, so that an exact solve is never cut short).
    pub(crate) max_iterations: u32,
}

/// How the robots' references are shaped after each swarm step (`robotics::references`): kept
/// `safety.min_distance_m + 2 tracking.b_m + tracking.reference_margin_m` apart (the safety
/// filter's point-B distance plus the margin), at most `tracking.reference_speed_m_s` fast,
/// within `tracking.leash_m` of their robots and in the arena shrunk by
/// `safety.arena_margin_m + tracking.b_m + tracking.reference_margin_m`.
pub fn reference_shape(c: &super::Config) -> ReferenceShape {
    let (hw, hh) = (c.arena.width_m / 2.0, c.arena.height_m / 2.0);
    let (b, margin) = (c.tracking.b_m, c.tracking.reference_margin_m);
    let inset = c.safety.arena_margin_m + b + margin;
    ReferenceShape {
        spacing: c.safety.min_distance_m + 2.0 * b + margin,
        max_speed: c.tracking.reference_speed_m_s,
        leash: c.tracking.leash_m,
        arena: Arena {
            x_min: -hw + inset,
            x_max: hw - inset,
            y_min: -hh + inset,
            y_max: hh - inset,
        },
    }
}

/// The robot control chain's configuration (`robotics::ControllerConfig`) from the `[tracking]`,
/// `[safety]`, `[robots]` and `[arena]` sections (metres, arena centred at the origin),
/// validated; errors name the configuration keys.
pub fn controller_config(c: &super::Config) -> Result<ControllerConfig, ConfigError> {
    let (hw, hh) = (c.arena.width_m / 2.0, c.arena.height_m / 2.0);
    let cfg = ControllerConfig {
        tracking: TrackingConfig {
            gains: TrackingGains {
                k1: c.tracking.gain,
                k2: c.tracking.gain,
            },
            b: c.tracking.b_m,
            drive: DriveGeometry {
                wheel_radius: c.robots.wheel_radius_m,
                axle_length: c.robots.axle_length_m,
                max_wheel_speed: c.robots.max_wheel_speed_rad_s,
            },
            leash_distance: c.tracking.leash_m,
        },
        safety: SafetyConfig {
            arena: Arena {
                x_min: -hw,
                x_max: hw,
                y_min: -hh,
                y_max: hh,
            },
            min_center_distance: c.safety.min_distance_m,
            arena_margin: c.safety.arena_margin_m,
            gamma: c.safety.gamma,
            max_speed: c.safety.max_speed_m_s,
            dt: 1.0 / c.station.tick_hz,
            max_iterations: c.safety.max_iterations,
        },
    };
    cfg.validate().map_err(|e| {
        use crate::robotics::RobotConfigError as E;
        let key = match &e {
            E::NotPositive { name, .. } | E::Negative { name, .. } => match *name {
                "gains.k1" | "gains.k2" => "tracking.gain",
                "b" => "tracking.b_m",
                "leash_distance" => "tracking.leash_m",
                "wheel_radius" => "robots.wheel_radius_m",
                "axle_length" => "robots.axle_length_m",
                "max_wheel_speed" => "robots.max_wheel_speed_rad_s",
                "min_center_distance" => "safety.min_distance_m",
                "arena_margin" => "safety.arena_margin_m",
                "gamma" => "safety.gamma",
                "max_speed" => "safety.max_speed_m_s",
                "dt" => "station.tick_hz",
                _ => "safety",
            },
            E::EmptyArena { .. } => "safety.arena_margin_m",
            E::BarrierTooAggressive { .. } => "safety.gamma",
        };
        ConfigError::invalid(key, e.to_string())
    })?;
    if c.safety.max_iterations == 0 {
        return Err(ConfigError::invalid(
            "safety.max_iterations",
            "must be >= 1",
        ));
    }
    Ok(cfg)
}
