//! How failures reach Python: an [`EnvError`] becomes a Python exception carrying the Rust
//! message, `ValueError` for bad input (an unknown name, a wrong action, a bad joint position)
//! and `RuntimeError` for a call the env's state does not allow (a step after the episode ended).

use cocrit_envs::EnvError;
use pyo3::PyErr;
use pyo3::exceptions::{PyRuntimeError, PyValueError};

/// The Python exception for `error`, its message prefixed with `context` when there is one
/// (e.g. which sub-env of a vector env failed).
pub fn env_error(error: EnvError, context: Option<String>) -> PyErr {
    let message = match context {
        Some(context) => format!("{context}: {error}"),
        None => error.to_string(),
    };
    match error {
        EnvError::EpisodeOver { .. } => PyRuntimeError::new_err(message),
        EnvError::UnknownEnv { .. }
        | EnvError::ActionSize { .. }
        | EnvError::NonFiniteAction { .. }
        | EnvError::ObsSize { .. }
        | EnvError::JointCount { .. }
        | EnvError::NonFiniteJointPosition { .. } => PyValueError::new_err(message),
    }
}

/// A `ValueError` saying what was wrong with an argument and what is allowed.
pub fn bad_argument(message: String) -> PyErr {
    PyValueError::new_err(message)
}

/// The error of a call that finds the env's lock poisoned: an earlier call panicked half way
/// through a step, so the env's state can no longer be trusted.
pub fn poisoned(env_name: &str) -> PyErr {
    PyRuntimeError::new_err(format!(
        "{env_name}: an earlier call failed in the middle of a step (a bug: please report it); \
         this env's state is lost, make a new one"
    ))
}
