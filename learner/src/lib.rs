//! The learner side of cocrit: replay buffer, tch networks, the training algorithms (DDPG and
//! the paper's variants with the compatible critic and Q_max clipping, TD3, SAC, D4PG; A2C and
//! PPO), the overestimation probe, evaluation bookkeeping, metrics, and the learner loop that
//! ties them to the actors: `shell`, over a data path (`data_path`: a replay buffer, or the
//! current policy's segments).

pub mod adam;
pub mod algorithms;
pub mod backprop;
pub mod checkpoint;
pub mod compat;
pub mod compatible;
pub mod config_file;
pub mod data_path;
pub mod denormals;
pub mod device;
pub mod evaluation;
pub mod figures;
pub mod flat;
pub mod host_memory;
pub mod metrics;
pub mod networks;
pub mod overestimation;
pub mod q_max;
pub mod replay;
pub mod schedule;
pub mod shell;
pub mod stacked;
pub mod tanh;
pub mod tensorboard;
#[cfg(test)]
pub(crate) mod test_generator;

/// The run's env: the `[gym]` section's for a Gymnasium run, else the registry's.
pub fn env_shape(config: &cocrit_protocol::RunConfig) -> Result<cocrit_protocol::EnvShape, cocrit_protocol::ConfigError> {
    config.env_shape(|name| {
        cocrit_envs::spec(name).map(|s| cocrit_protocol::EnvShape { name: s.name.into(), obs_dim: s.obs_dim, act_dim: s.act_dim, max_episode_steps: s.max_episode_steps })
    })
}
