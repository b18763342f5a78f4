//! `[a2c]`: A2C's own settings (Mnih et al. 2016, synchronous; the paper's entropy beta 1e-3,
//! SB3's defaults where it is silent; gamma and the network sizes come from `[learner]`). The
//! segment length and allowed lag reach the actors through `[acting]`.

use cocrit_protocol::config::check;
use cocrit_protocol::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct A2cConfig {
    /// Env steps each actor collects per update. Default 5.
    pub segment_steps: usize,
    /// GAE's lambda. Default 0.95 (SB3's A2C uses 1.0, the plain n-step return).
    pub gae_lambda: f64,
    /// Advantages normalized per update (mean 0, std 1). Default false (SB3's).
    pub normalize_advantages: bool,
    /// Weight of the entropy bonus. Default 1e-3 (the paper's beta).
    pub entropy_coef: f64,
    /// Weight of the value loss. Default 0.5.
    pub value_coef: f64,
    /// The gradient's global norm is clipped to this. Default 0.5.
    pub max_grad_norm: f64,
    /// Adam's learning rate. Default 7e-4 (SB3's, with its RMSprop).
    pub learning_rate: f64,
    /// The Gaussian's log std before the first update. Default 0.0.
    pub initial_log_std: f64,
    /// Policy versions a segment may lag behind and still be trained on. Default 0
    /// (synchronous, as the original).
    pub max_policy_lag: u64,
}

impl Default for A2cConfig {
    fn default() -> Self {
        Self { segment_steps: 5, gae_lambda: 0.95, normalize_advantages: false, entropy_coef: 1e-3, value_coef: 0.5, max_grad_norm: 0.5, learning_rate: 7e-4, initial_log_std: 0.0, max_policy_lag: 0 }
    }
}

impl A2cConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check("a2c.segment_steps", self.segment_steps as f64, (1..=1_000_000).contains(&self.segment_steps), "an integer in 1..=1000000")?;
        check("a2c.gae_lambda", self.gae_lambda, (0.0..=1.0).contains(&self.gae_lambda), "a number in [0, 1]")?;
        check("a2c.entropy_coef", self.entropy_coef, self.entropy_coef >= 0.0 && self.entropy_coef.is_finite(), "a finite number >= 0")?;
        check("a2c.value_coef", self.value_coef, self.value_coef >= 0.0 && self.value_coef.is_finite(), "a finite number >= 0")?;
        check("a2c.max_grad_norm", self.max_grad_norm, self.max_grad_norm > 0.0, "a number > 0 (inf: no clipping)")?;
        check("a2c.learning_rate", self.learning_rate, self.learning_rate > 0.0 && self.learning_rate.is_finite(), "a finite number > 0")?;
        check("a2c.initial_log_std", self.initial_log_std, self.initial_log_std.abs() <= 10.0, "a number in [-10, 10]")
    }
}
