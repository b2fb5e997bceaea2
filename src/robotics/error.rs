//! Typed errors of the robotics layer: invalid configuration and mismatched per-tick inputs.

use thiserror::Error;

/// A configuration value that cannot be used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RobotConfigError {
    /// A parameter that must be finite and strictly positive is not.
    #[error("`{name}` must be finite and > 0, got {value}")]
    NotPositive {
        /// Parameter name.
        name: &'static str,
        /// Offending value.
        value: f64,
    },
    /// A parameter that must be finite and non-negative is not.
    #[error("`{name}` must be finite and >= 0, got {value}")]
    Negative {
        /// Parameter name.
        name: &'static str,
        /// Offending value.
        value: f64,
    },
    /// The arena, shrunk by its margin, has no interior.
    #[error("arena [{x_min}, {x_max}] x [{y_min}, {y_max}] is empty after a margin of {margin} m")]
    EmptyArena {
        /// Lower x bound (m).
        x_min: f64,
        /// Upper x bound (m).
        x_max: f64,
        /// Lower y bound (m).
        y_min: f64,
        /// Upper y bound (m).
        y_max: f64,
        /// Margin applied on every side (m).
        margin: f64,
    },
    /// `gamma * dt` must not exceed 1, otherwise the sampled barrier condition can overshoot.
    #[error("gamma * dt = {product} must be <= 1 for the sampled CBF condition")]
    BarrierTooAggressive {
        /// The product gamma * dt.
        product: f64,
    },
}

/// Validates that `value` is finite and strictly positive.
pub(crate) fn positive(name: &'static str, value: f64) -> Result<(), RobotConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(RobotConfigError::NotPositive { name, value })
    }
}

/// Validates that `value` is finite and non-negative.
pub(crate) fn non_negative(name: &'static str, value: f64) -> Result<(), RobotConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(RobotConfigError::Negative { name, value })
    }
}

/// A failure of a per-tick call that is the caller's fault (never a solver outcome).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TickError {
    /// Slices passed to one tick do not have the robot count the controller was built for.
    #[error("expected {expected} {what}, got {got}")]
    CountMismatch {
        /// Which input was wrong.
        what: &'static str,
        /// Robot count the controller/filter was built for.
        expected: usize,
        /// Length received.
        got: usize,
    },
    /// A state value is NaN or infinite.
    #[error("non-finite {what} for robot {robot}")]
    NonFinite {
        /// Which input was wrong.
        what: &'static str,
        /// Robot index.
        robot: usize,
    },
}

/// Failure to build the QP solver structure.
#[derive(Debug, Error)]
pub enum SetupError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] RobotConfigError),
    /// Clarabel refused the problem structure.
    #[error("QP solver setup failed: {0}")]
    Solver(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positive_rejects_zero_nan_and_inf() {
        assert!(positive("a", 1.0).is_ok());
        assert!(positive("a", 0.0).is_err());
        assert!(positive("a", f64::NAN).is_err());
        assert!(positive("a", f64::INFINITY).is_err());
        assert!(non_negative("a", 0.0).is_ok());
        assert!(non_negative("a", -1e-12).is_err());
    }

    #[test]
    fn messages_name_the_parameter() {
        let e = positive("wheel_radius", -1.0).unwrap_err();
        assert!(e.to_string().contains("wheel_radius"));
    }
}
