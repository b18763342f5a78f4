//! The contract between cocrit processes.
//!
//! Service names under a run namespace, the message layouts that cross shared memory, the run
//! configuration, the restart rule every supervisor of cocrit processes follows, and the
//! protocol version both sides check when they open a service. Every process opens its
//! services through [`services`], so their settings always match. No torch, no physics here.

pub mod config;
pub mod layout;
pub mod logging;
pub mod messages;
pub mod namespace;
pub mod restart;
pub mod services;
pub mod shm_budget;
pub mod shm_fault;

pub use config::{ActingSection, Algo, ConfigError, EnvShape, GymSection, LearnerDevice, NetworkInit, NoiseKind, PackUpdate, RunConfig};
pub use messages::{
    EpisodeSummary, EvalRequestHeader, EvalResultHeader, SegmentHeader, SegmentStep, TransitionHeader,
    TransitionRow, WeightsHeader,
};
pub use layout::{ActorLayout, PolicyHead};
pub use namespace::RunNamespace;

/// Bumped whenever a message layout or a service setting changes. Every service carries it as
/// an attribute; a process built with another version cannot open the services of this one.
pub const PROTOCOL_VERSION: u32 = 8;

/// Most actor processes one run may have (service capacities are sized for it).
pub const MAX_ACTORS: usize = 32;
