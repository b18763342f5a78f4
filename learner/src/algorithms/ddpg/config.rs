//! `[ddpg]`: the settings of DDPG and the paper's three variants of it. Only the compatible
//! critic (eq. 22-24: `ddpg-c`, `ddpg-cos`) has settings of its own; the rest of the networks and
//! optimisation is `[learner]`'s. The Q_max clip (`ddpg-os`, `ddpg-cos`) has none.

use cocrit_protocol::config::check;
use cocrit_protocol::ConfigError;
use serde::{Deserialize, Serialize};

/// How the energy's squared distance is reduced over action dimensions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EnergyReduction {
    /// Mean over dimensions: the energy's scale does not depend on the action size.
    Mean,
    /// Sum over dimensions.
    Sum,
    /// Not reduced: eq. 22 read literally in PyTorch, one energy and one clipped rate per
    /// action dimension, the baseline the mean over every element.
    Elementwise,
}

/// DDPG's own settings: the compatible critic's (used by `ddpg-c` and `ddpg-cos`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DdpgConfig {
    /// Compatible critic: rate = clip(e / baseline, 1 - lambda, 1 + lambda) (the paper: 0.7).
    pub compat_lambda: f64,
    /// Compatible critic: env steps between baseline recomputations over the whole replay
    /// buffer, f in the paper (3000); also computed once before the first update.
    pub baseline_every: u64,
    /// Compatible critic: reduction of the energy's squared distance over action dimensions:
    /// `elementwise` (default; eq. 22 literally: a rate per action dimension, the loss weighs
    /// each TD error by the mean of its row's rates), `mean` or `sum`.
    pub energy_reduction: EnergyReduction,
    /// Compatible critic: whether the warm-up's uniformly random rows enter the baseline and
    /// get rates. Default false, as in the paper, whose actor acts from step 1 and has no
    /// warm-up rows: they are left out of the baseline's mean and weigh 1 (with no other rows
    /// in the buffer yet there is no baseline and every row weighs 1).
    pub warmup_rows_in_baseline: bool,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        Self { compat_lambda: 0.7, baseline_every: 3_000, energy_reduction: EnergyReduction::Elementwise, warmup_rows_in_baseline: false }
    }
}

impl DdpgConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        check("ddpg.compat_lambda", self.compat_lambda, (0.0..=1.0).contains(&self.compat_lambda), "a number in [0, 1]")?;
        check("ddpg.baseline_every", self.baseline_every as f64, self.baseline_every > 0, "an integer > 0")
    }
}
