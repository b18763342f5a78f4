//! `[td3]`: TD3's own settings (Fujimoto et al. 2018, Section 5 and Appendix; the paper's Table I
//! runs it with the shared settings of `[learner]`: network, batch, gamma, tau, learning rates).

use cocrit_protocol::config::check;
use cocrit_protocol::ConfigError;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Td3Config {
    /// Standard deviation of the target policy smoothing noise, in action units. Default 0.2.
    pub policy_noise: f64,
    /// The smoothing noise is clipped to +-this. Default 0.5.
    pub noise_clip: f64,
    /// Critic updates per actor and target update. Default 2.
    pub policy_delay: u64,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self { policy_noise: 0.2, noise_clip: 0.5, policy_delay: 2 }
    }
}

impl Td3Config {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check("td3.policy_noise", self.policy_noise, self.policy_noise >= 0.0 && self.policy_noise.is_finite(), "a finite number >= 0")?;
        check("td3.noise_clip", self.noise_clip, self.noise_clip >= 0.0 && self.noise_clip.is_finite(), "a finite number >= 0")?;
        check("td3.policy_delay", self.policy_delay as f64, (1..=1000).contains(&self.policy_delay), "an integer in 1..=1000")
    }
}
