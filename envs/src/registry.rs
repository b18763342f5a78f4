//! The registry: every environment by name, its spec, and a constructor.

use crate::{Env, EnvError, EnvSpec, InvertedPendulumSwingup};

/// Every registered environment name, in a stable order.
pub fn names() -> &'static [&'static str] {
    &[InvertedPendulumSwingup::SPEC.name]
}

/// The spec of the environment called `name`.
pub fn spec(name: &str) -> Result<EnvSpec, EnvError> {
    match name {
        n if n == InvertedPendulumSwingup::SPEC.name => Ok(InvertedPendulumSwingup::SPEC),
        _ => Err(unknown(name)),
    }
}

/// A fresh instance of the environment called `name`.
pub fn make(name: &str) -> Result<Box<dyn Env>, EnvError> {
    match name {
        n if n == InvertedPendulumSwingup::SPEC.name => Ok(Box::new(InvertedPendulumSwingup::new())),
        _ => Err(unknown(name)),
    }
}

fn unknown(name: &str) -> EnvError {
    EnvError::UnknownEnv { name: name.to_string(), valid: names().join(", ") }
}
