//! The environment commands behind `deploy/env.sh` (binary `cocrit-env`): list the registry,
//! roll out episodes as JSON lines, render an episode to a GIF, and measure steps per second.
//! They live in the library, not the binary, so that the tests call them directly. Nothing
//! here trains or talks to other processes.

pub mod action_source;
pub mod listing;
pub mod render;
pub mod rollout;
pub mod speed;
pub mod trained_policy;

pub use action_source::{ActionSource, PolicyChoice};
