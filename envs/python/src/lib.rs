//! `cocrit_envs._native`, the Rust side of the Python package `cocrit_envs`: the registry of
//! `cocrit-envs` for Python, one env at a time ([`single_env`]) or many stepped in one call
//! ([`vector_env`]). The Gymnasium classes around them, and the Gymnasium ids, live in
//! `python/cocrit_envs/`. Rust errors arrive as Python exceptions with their message
//! ([`errors`]); nothing here panics on what Python passes in.

mod errors;
mod single_env;
mod vector_env;

use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Every registered environment name, in the registry's order.
#[pyfunction]
fn env_names() -> Vec<&'static str> {
    cocrit_envs::names().to_vec()
}

/// The spec of the env called `name`: a dict of its name, obs_dim, act_dim and max_episode_steps.
#[pyfunction]
fn env_spec<'py>(py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyDict>> {
    let spec = cocrit_envs::spec(name).map_err(|error| errors::env_error(error, None))?;
    let fields = PyDict::new(py);
    fields.set_item("name", spec.name)?;
    fields.set_item("obs_dim", spec.obs_dim)?;
    fields.set_item("act_dim", spec.act_dim)?;
    fields.set_item("max_episode_steps", spec.max_episode_steps)?;
    Ok(fields)
}

#[pymodule]
fn _native(module: &Bound<'_, PyModule>) -> PyResult<()> {
    module.add_function(wrap_pyfunction!(env_names, module)?)?;
    module.add_function(wrap_pyfunction!(env_spec, module)?)?;
    module.add_class::<single_env::NativeEnv>()?;
    module.add_class::<vector_env::NativeVectorEnv>()?;
    Ok(())
}
