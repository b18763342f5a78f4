//! The environments: one [`Env`] trait with Gymnasium semantics and a registry by name.
//!
//! Every environment is a rapier3d rebuild of a PyBullet environment (see `../shared/ENVS.md`),
//! on one layer that steps as Bullet does (`bullet`); [`render`] draws any of them. This crate
//! knows nothing of torch or IPC: actors and the Python package step it, the learner only reads
//! its specs.

mod bullet;
mod cart_pole;
mod env;
mod inverted_double_pendulum;
mod inverted_pendulum_swingup;
mod kuka;
pub mod locomotion;
mod registry;
pub mod render;
mod rollout;
mod world_copy;

pub use env::{Env, EnvError, EnvSpec, StepOutcome};
pub use registry::{make, names, spec};
pub use render::{Shape, shapes_of};
pub use rollout::{Policy, RolloutStats, rollout_stats};
pub use inverted_double_pendulum::InvertedDoublePendulum;
pub use inverted_pendulum_swingup::InvertedPendulumSwingup;
pub use kuka::Kuka;
pub use locomotion::{LocomotionEnv, WalkerReadings};
