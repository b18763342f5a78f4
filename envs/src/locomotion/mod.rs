//! PyBullet's locomotion suite (Hopper, Walker2D, HalfCheetah, Ant) on one shared core: each
//! robot is data ([`robot`], [`robots`]), built and stepped by [`articulation`] and turned into
//! PyBullet's observation and reward by [`core`].

mod articulation;
mod constraint_pass;
mod explicit_dynamics;
mod core;
pub mod robot;
pub mod robots;

pub use self::core::{LocomotionEnv, WalkerReadings};
