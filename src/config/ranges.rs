//! Range checks of values that types alone cannot bound, each error naming its key: the
//! configuration's sections use them, and so do the other inputs that carry the same values
//! (a controller snapshot, `bench` arguments, live parameter patches).

use super::{ConfigError, MAX_AGENTS, MAX_NODES};
use crate::continuum::grid::MESH_RANGE;
use crate::continuum::{ControlParams, KernelParams};

/// Checks that `x` is finite and > 0, naming `key` otherwise.
pub fn positive(key: &str, x: f64) -> Result<(), ConfigError> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!("must be a finite number > 0, got {x}"),
        ))
    }
}

pub(super) fn in_range(key: &str, x: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if x.is_finite() && x > lo && x <= hi {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!("must be in ({lo}, {hi}], got {x}"),
        ))
    }
}

/// Checks the grid: d in 1..=3, M in 8..=1024 and M^d at most [`MAX_NODES`].
pub(crate) fn validate_grid(key: &str, dim: usize, mesh: usize) -> Result<(), ConfigError> {
    if !(1..=3).contains(&dim) {
        return Err(ConfigError::invalid(
            format!("{key}.dim"),
            format!("must be 1, 2 or 3, got {dim}"),
        ));
    }
    let max_mesh = (MESH_RANGE.0..=MESH_RANGE.1)
        .take_while(|m| m.pow(dim as u32) <= MAX_NODES)
        .last()
        .unwrap_or(MESH_RANGE.0);
    if mesh < MESH_RANGE.0 || mesh > max_mesh {
        return Err(ConfigError::invalid(
            format!("{key}.mesh"),
            format!(
                "must be in {}..={max_mesh} for dim {dim}, got {mesh}",
                MESH_RANGE.0
            ),
        ));
    }
    Ok(())
}

/// Checks the kernel parameters.
pub(crate) fn validate_kernel(key: &str, k: &KernelParams) -> Result<(), ConfigError> {
    positive(&format!("{key}.length"), k.length)?;
    if !k.strength.is_finite() {
        return Err(ConfigError::invalid(
            format!("{key}.strength"),
            "must be finite",
        ));
    }
    if k.reference_agents == 0 || k.reference_agents > MAX_AGENTS {
        return Err(ConfigError::invalid(
            format!("{key}.reference_agents"),
            format!("must be in 1..={MAX_AGENTS}, got {}", k.reference_agents),
        ));
    }
    if k.images > 8 {
        return Err(ConfigError::invalid(
            format!("{key}.images"),
            format!("must be in 0..=8, got {}", k.images),
        ));
    }
    for (name, v) in [("repulsion", k.repulsion), ("attraction", k.attraction)] {
        if !v.is_finite() || v < 0.0 {
            return Err(ConfigError::invalid(
                format!("{key}.{name}"),
                format!("must be finite and >= 0, got {v}"),
            ));
        }
    }
    positive(&format!("{key}.repulsion_length"), k.repulsion_length)?;
    positive(&format!("{key}.attraction_length"), k.attraction_length)
}

/// Checks live control parameters (also used for live changes from the API).
pub(crate) fn validate_control(key: &str, c: &ControlParams) -> Result<(), ConfigError> {
    positive(&format!("{key}.kp"), c.kp)?;
    in_range(&format!("{key}.rho_floor"), c.rho_floor, 0.0, 1.0)?;
    if let Some(s) = c.speed_limit {
        positive(&format!("{key}.speed_limit"), s)?;
    }
    Ok(())
}

/// Checks the KDE bandwidth.
pub(crate) fn validate_bandwidth(key: &str, sigma: f64) -> Result<(), ConfigError> {
    in_range(key, sigma, 0.0, std::f64::consts::PI)
}
