//! `[ppo]`: PPO's own settings (Schulman et al. 2017; the paper's clip 0.2, GAE lambda 0.95 and
//! trajectory length, SB3's defaults where it is silent; gamma and the network sizes come from
//! `[learner]`). The segment length and allowed lag reach the actors through `[acting]`.

use cocrit_protocol::config::check;
use cocrit_protocol::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Env steps each actor collects per policy iteration. Default 2048 (SB3's; the paper
    /// writes 2049).
    pub segment_steps: usize,
    /// Passes over each iteration's data. Default 10.
    pub epochs: usize,
    /// Steps per gradient step. Default 64.
    pub minibatch_size: usize,
    /// The probability ratio is clipped to [1 - clip_range, 1 + clip_range]. Default 0.2.
    pub clip_range: f64,
    /// GAE's lambda. Default 0.95.
    pub gae_lambda: f64,
    /// Advantages normalized per minibatch (mean 0, std 1). Default true.
    pub normalize_advantages: bool,
    /// Weight of the entropy bonus. Default 0.0.
    pub entropy_coef: f64,
    /// Weight of the value loss. Default 0.5.
    pub value_coef: f64,
    /// The gradient's global norm is clipped to this. Default 0.5.
    pub max_grad_norm: f64,
    /// Adam's learning rate (policy, log std and value network alike). Default 3e-4.
    pub learning_rate: f64,
    /// The Gaussian's log std before the first update. Default 0.0.
    pub initial_log_std: f64,
    /// Policy versions a segment may lag behind the learner's and still be trained on.
    /// Default 0: only segments of the current policy (the actors wait for new weights).
    pub max_policy_lag: u64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self { segment_steps: 2048, epochs: 10, minibatch_size: 64, clip_range: 0.2, gae_lambda: 0.95, normalize_advantages: true, entropy_coef: 0.0, value_coef: 0.5, max_grad_norm: 0.5, learning_rate: 3e-4, initial_log_std: 0.0, max_policy_lag: 0 }
    }
}

impl PpoConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check("ppo.segment_steps", self.segment_steps as f64, (1..=1_000_000).contains(&self.segment_steps), "an integer in 1..=1000000")?;
        check("ppo.epochs", self.epochs as f64, (1..=1000).contains(&self.epochs), "an integer in 1..=1000")?;
        check("ppo.minibatch_size", self.minibatch_size as f64, (1..=1_000_000).contains(&self.minibatch_size), "an integer in 1..=1000000")?;
        check("ppo.clip_range", self.clip_range, self.clip_range > 0.0 && self.clip_range <= 1.0, "a number in (0, 1]")?;
        check("ppo.gae_lambda", self.gae_lambda, (0.0..=1.0).contains(&self.gae_lambda), "a number in [0, 1]")?;
        check("ppo.entropy_coef", self.entropy_coef, self.entropy_coef >= 0.0 && self.entropy_coef.is_finite(), "a finite number >= 0")?;
        check("ppo.value_coef", self.value_coef, self.value_coef >= 0.0 && self.value_coef.is_finite(), "a finite number >= 0")?;
        check("ppo.max_grad_norm", self.max_grad_norm, self.max_grad_norm > 0.0, "a number > 0 (inf: no clipping)")?;
        check("ppo.learning_rate", self.learning_rate, self.learning_rate > 0.0 && self.learning_rate.is_finite(), "a finite number > 0")?;
        check("ppo.initial_log_std", self.initial_log_std, self.initial_log_std.abs() <= 10.0, "a number in [-10, 10]")
    }
}
