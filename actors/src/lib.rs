//! The actor side of cocrit: everything that acts in an environment.
//!
//! An actor process owns one environment, acts with the newest weights it has (uniform random
//! actions until the first weights arrive: the warm-up), adds exploration noise, and
//! publishes transitions in batches and episode summaries; for A2C and PPO it sends segments
//! of its Gaussian policy's steps instead and waits for new weights after each (`on_policy`). The evaluator mode runs
//! deterministic test episodes on request, on seeds disjoint from training. No libtorch here:
//! the policy's forward pass is plain Rust from the flat weight vector.

pub mod env_tools;
pub mod evaluator;
pub mod noise;
pub mod nstep;
pub mod on_policy;
pub mod policy;
pub mod returns;
pub mod seeds;
pub mod segments;
pub mod training;
