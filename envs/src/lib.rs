//! The environments: one [`Env`] trait with Gymnasium semantics and a registry by name.
//!
//! Every environment is a rapier3d rebuild of a PyBullet environment (see `../shared/ENVS.md`).
//! This crate knows nothing of torch or IPC: actors step it, the learner only reads its specs.

mod env;
mod registry;
mod inverted_pendulum_swingup;

pub use env::{Env, EnvError, EnvSpec, StepOutcome};
pub use registry::{make, names, spec};
pub use inverted_pendulum_swingup::InvertedPendulumSwingup;
