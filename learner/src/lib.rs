//! The learner side of cocrit: replay buffer, tch networks, the algorithms, evaluation
//! bookkeeping, metrics and the learner loop that ties them to the actors.

pub mod ddpg;
pub mod evaluation;
pub mod learner;
pub mod metrics;
pub mod networks;
pub mod replay;
