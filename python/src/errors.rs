//! The exceptions the binding raises: bad input (a configuration, snapshot or argument, naming
//! the key), a trial or sweep that failed, a recording that cannot be read.

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

pyo3::create_exception!(
    swarmlab,
    ConfigError,
    PyValueError,
    "A configuration, snapshot or argument that is not valid; the message names the key."
);
pyo3::create_exception!(
    swarmlab,
    TrialError,
    PyRuntimeError,
    "A trial or sweep that could not run to its end."
);
pyo3::create_exception!(
    swarmlab,
    RecordingError,
    PyValueError,
    "A recording file that cannot be read; the message names the file, line and column."
);

/// A library error about bad input as [`ConfigError`].
pub fn config_error(e: impl std::fmt::Display) -> PyErr {
    ConfigError::new_err(e.to_string())
}

/// A failed trial or sweep as [`TrialError`].
pub fn trial_error(e: impl std::fmt::Display) -> PyErr {
    TrialError::new_err(e.to_string())
}

/// An unreadable recording as [`RecordingError`].
pub fn recording_error(e: impl std::fmt::Display) -> PyErr {
    RecordingError::new_err(e.to_string())
}

/// Registers the exceptions in the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("ConfigError", py.get_type::<ConfigError>())?;
    m.add("TrialError", py.get_type::<TrialError>())?;
    m.add("RecordingError", py.get_type::<RecordingError>())?;
    Ok(())
}
