//! PyBullet's locomotion suite (Hopper, Walker2D, HalfCheetah, Ant) on one shared core: each
//! robot is data ([`robot`], [`robots`]), built and stepped by [`articulation`] (a client of
//! `crate::bullet`) and turned into PyBullet's observation and reward by [`core`].

pub(crate) mod articulation;
mod core;
pub mod robot;
pub mod robots;

pub use self::core::{LocomotionEnv, WalkerReadings};
