//! The environment commands behind `deploy/env.sh` (binary `cocrit-env`): list the registry,
//! roll out episodes as JSON lines, render an episode to a GIF, measure steps per second, and
//! replay a recorded PyBullet episode open-loop against ours.
//! They live in the library, not the binary, so that the tests call them directly. Nothing
//! here trains or talks to other processes.

pub mod action_source;
pub mod listing;
pub mod render;
pub mod rollout;
pub mod speed;
pub mod trained_policy;
pub mod trajectory;

pub use action_source::{ActionSource, PolicyChoice};
