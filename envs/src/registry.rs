//! The registry: every environment by name, its spec, and a constructor.

use crate::locomotion::robots;
use crate::{Env, EnvError, EnvSpec, InvertedDoublePendulum, InvertedPendulumSwingup, Kuka, LocomotionEnv};

/// Every registered environment name, in a stable order.
pub fn names() -> &'static [&'static str] {
    &[
        InvertedPendulumSwingup::SPEC.name,
        InvertedDoublePendulum::SPEC.name,
        "hopper",
        "walker2d",
        "half_cheetah",
        "ant",
        Kuka::SPEC.name,
    ]
}

/// The spec of the environment called `name`.
pub fn spec(name: &str) -> Result<EnvSpec, EnvError> {
    match name {
        n if n == InvertedPendulumSwingup::SPEC.name => Ok(InvertedPendulumSwingup::SPEC),
        n if n == InvertedDoublePendulum::SPEC.name => Ok(InvertedDoublePendulum::SPEC),
        n if n == Kuka::SPEC.name => Ok(Kuka::SPEC),
        _ => robots::by_name(name).map(|robot| robot.spec).ok_or_else(|| unknown(name)),
    }
}

/// A fresh instance of the environment called `name`.
pub fn make(name: &str) -> Result<Box<dyn Env>, EnvError> {
    match name {
        n if n == InvertedPendulumSwingup::SPEC.name => Ok(Box::new(InvertedPendulumSwingup::new())),
        n if n == InvertedDoublePendulum::SPEC.name => Ok(Box::new(InvertedDoublePendulum::new())),
        n if n == Kuka::SPEC.name => Ok(Box::new(Kuka::new())),
        _ => robots::by_name(name)
            .map(|robot| Box::new(LocomotionEnv::new(robot)) as Box<dyn Env>)
            .ok_or_else(|| unknown(name)),
    }
}

fn unknown(name: &str) -> EnvError {
    EnvError::UnknownEnv { name: name.to_string(), valid: names().join(", ") }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_makes_its_env_and_unknown_names_are_refused() {
        for &name in names() {
            assert_eq!(make(name).expect("registered").spec().name, name);
            assert_eq!(spec(name).expect("registered").name, name);
        }
        assert!(matches!(make("humanoid"), Err(EnvError::UnknownEnv { .. })));
        assert!(matches!(spec("humanoid"), Err(EnvError::UnknownEnv { .. })));
    }
}
