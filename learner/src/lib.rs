//! The learner side of cocrit: replay buffer, tch networks, DDPG and the paper's variants
//! (compatible critic, Q_max clipping), the overestimation probe, evaluation bookkeeping,
//! metrics and the learner loop that ties them to the actors.

pub mod adam;
pub mod backprop;
pub mod checkpoint;
pub mod compat;
pub mod compatible;
pub mod ddpg;
pub mod denormals;
pub mod device;
pub mod evaluation;
pub mod figures;
pub mod flat;
pub mod host_memory;
pub mod learner;
pub mod metrics;
pub mod networks;
pub mod overestimation;
pub mod q_max;
pub mod replay;
pub mod schedule;
