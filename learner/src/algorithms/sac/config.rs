//! `[sac]`: SAC's own settings (Haarnoja et al. 2018b, "Soft Actor-Critic Algorithms and
//! Applications": automatic temperature; the shared settings come from `[learner]`). The log std
//! clamp reaches the actors through `[acting]`.

use cocrit_protocol::config::check;
use cocrit_protocol::ConfigError;
use serde::{Deserialize, Serialize};

/// How SAC's entropy temperature alpha is set.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EntropyTarget {
    /// -|A|, the action dimension (Haarnoja et al. 2018b; SB3's and CleanRL's default).
    Auto,
    /// A number of nats.
    #[serde(untagged)]
    Nats(f64),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Target entropy of the temperature loss: `"auto"` (default, -|A|) or a number.
    pub target_entropy: EntropyTarget,
    /// The temperature alpha before the first update. Default 1.0 (SB3's).
    pub initial_alpha: f64,
    /// Adam learning rate of log alpha. Default 3e-4 (the actor's and critics' in the paper).
    pub alpha_lr: f64,
    /// Clamp of the policy's log standard deviation. Default [-20, 2].
    pub log_std_min: f64,
    pub log_std_max: f64,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self { target_entropy: EntropyTarget::Auto, initial_alpha: 1.0, alpha_lr: 3e-4, log_std_min: -20.0, log_std_max: 2.0 }
    }
}

impl SacConfig {
    /// The target entropy for actions of `act_dim` dimensions.
    pub fn target_entropy_for(&self, act_dim: usize) -> f64 {
        match self.target_entropy {
            EntropyTarget::Auto => -(act_dim as f64),
            EntropyTarget::Nats(h) => h,
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if let EntropyTarget::Nats(h) = self.target_entropy {
            check("sac.target_entropy", h, h.is_finite(), "\"auto\" or a finite number")?;
        }
        check("sac.initial_alpha", self.initial_alpha, self.initial_alpha > 0.0 && self.initial_alpha.is_finite(), "a finite number > 0")?;
        check("sac.alpha_lr", self.alpha_lr, self.alpha_lr >= 0.0 && self.alpha_lr.is_finite(), "a finite number >= 0 (0 keeps alpha fixed)")?;
        check("sac.log_std_min", self.log_std_min, self.log_std_min.is_finite() && self.log_std_min < self.log_std_max, "a finite number below sac.log_std_max")?;
        check("sac.log_std_max", self.log_std_max, self.log_std_max.is_finite() && self.log_std_max <= 10.0, "a finite number <= 10")
    }
}
