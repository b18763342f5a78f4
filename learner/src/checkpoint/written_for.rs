//! What a checkpoint was written for: the settings that fix the shapes of its networks, the
//! policy's layout the actors rebuild and the replay rows. A resume under a config that
//! differs in any of them is refused before anything starts, with both values named.

use cocrit_protocol::{EnvShape, RunConfig};
use serde::{Deserialize, Serialize};

/// The run a checkpoint belongs to, as far as its tensors' shapes go.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct WrittenFor {
    /// `run.algo`.
    pub algo: String,
    /// `run.env` (a registered env's name or a Gymnasium id).
    pub env: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `learner.hidden`.
    pub hidden: usize,
    /// The actor layout's parameter count and hash (sizes, activations, head, order).
    pub policy_params: usize,
    pub policy_layout: u64,
}

impl WrittenFor {
    /// The record of a run of `config` on `env`.
    pub fn of(config: &RunConfig, env: &EnvShape) -> Self {
        let layout = config.actor_layout(env.obs_dim, env.act_dim);
        Self {
            algo: config.run.algo.name().to_string(),
            env: env.name.clone(),
            obs_dim: env.obs_dim,
            act_dim: env.act_dim,
            hidden: config.learner.hidden,
            policy_params: layout.param_count(),
            policy_layout: layout.layout_hash(),
        }
    }

    /// Where a run of `config` (`ours`) differs from the checkpoint's (`self`): one line per
    /// setting, naming the checkpoint's value and the config's.
    pub fn differences(&self, ours: &WrittenFor) -> Vec<String> {
        let mut lines = Vec::new();
        let mut compare = |what: &str, theirs: String, mine: String| {
            if theirs != mine {
                lines.push(format!("{what}: {theirs} in the checkpoint, {mine} in config.toml"));
            }
        };
        compare("run.algo", self.algo.clone(), ours.algo.clone());
        compare("run.env", self.env.clone(), ours.env.clone());
        compare("the env's observation size", self.obs_dim.to_string(), ours.obs_dim.to_string());
        compare("the env's action size", self.act_dim.to_string(), ours.act_dim.to_string());
        compare("learner.hidden", self.hidden.to_string(), ours.hidden.to_string());
        // The layout follows from the fields above; it is named only where they agree.
        if lines.is_empty() && (self.policy_params, self.policy_layout) != (ours.policy_params, ours.policy_layout) {
            lines.push(format!(
                "the policy's layout: {} parameters (hash {:016x}) in the checkpoint, {} (hash {:016x}) under config.toml",
                self.policy_params, self.policy_layout, ours.policy_params, ours.policy_layout
            ));
        }
        lines
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::Algo;

    fn env(name: &str, obs_dim: usize, act_dim: usize) -> EnvShape {
        EnvShape { name: name.into(), obs_dim, act_dim, max_episode_steps: 1000 }
    }

    #[test]
    fn each_differing_setting_is_named_with_both_values() {
        let config = RunConfig::default();
        let theirs = WrittenFor::of(&config, &env("hopper", 15, 3));
        assert!(theirs.differences(&theirs.clone()).is_empty());
        assert_eq!(theirs.policy_params, 15 * 256 + 256 + 256 * 256 + 256 + 256 * 3 + 3, "the paper's actor on hopper");
        let mut wider = config.clone();
        wider.learner.hidden = 64;
        let lines = theirs.differences(&WrittenFor::of(&wider, &env("walker2d", 22, 6)));
        assert_eq!(
            lines,
            [
                "run.env: hopper in the checkpoint, walker2d in config.toml",
                "the env's observation size: 15 in the checkpoint, 22 in config.toml",
                "the env's action size: 3 in the checkpoint, 6 in config.toml",
                "learner.hidden: 256 in the checkpoint, 64 in config.toml",
            ]
        );
        let mut sac = config;
        sac.run.algo = Algo::Sac;
        let lines = theirs.differences(&WrittenFor::of(&sac, &env("hopper", 15, 3)));
        assert_eq!(lines, ["run.algo: ddpg-cos in the checkpoint, sac in config.toml"]);
    }
}
