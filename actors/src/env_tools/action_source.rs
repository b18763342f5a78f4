//! Where the actions of a command's episodes come from: uniform random, all zeros, or a trained
//! actor from a run dir, acting deterministically (no exploration noise).

use std::path::PathBuf;
use std::str::FromStr;

use cocrit_envs::EnvSpec;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::policy::Policy;

/// The `--policy` flag: `random`, `zero`, or the path of a run dir.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PolicyChoice {
    Random,
    Zero,
    RunDir(PathBuf),
}

impl FromStr for PolicyChoice {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> anyhow::Result<Self> {
        match text {
            "random" => Ok(Self::Random),
            "zero" => Ok(Self::Zero),
            path if std::path::Path::new(path).is_dir() => Ok(Self::RunDir(PathBuf::from(path))),
            other => anyhow::bail!("--policy must be random, zero or a run dir; '{other}' is no directory"),
        }
    }
}

/// A policy ready to act in one env.
#[derive(Debug)]
pub enum ActionSource {
    /// Every component U(−1, 1) from a ChaCha8 stream reseeded by each episode's seed.
    Random(Box<ChaCha8Rng>),
    Zero,
    Trained(Policy),
}

impl ActionSource {
    /// The source `choice` names, for env `env` (a run dir must have trained on that env).
    pub fn new(choice: &PolicyChoice, env: &EnvSpec) -> anyhow::Result<Self> {
        Ok(match choice {
            PolicyChoice::Random => Self::Random(Box::new(ChaCha8Rng::seed_from_u64(0))),
            PolicyChoice::Zero => Self::Zero,
            PolicyChoice::RunDir(run_dir) => Self::Trained(super::trained_policy::load(run_dir, env)?),
        })
    }

    /// Restarts the random stream, so that an episode's actions depend on its seed alone.
    pub fn start_episode(&mut self, seed: u64) {
        if let Self::Random(rng) = self {
            **rng = ChaCha8Rng::seed_from_u64(seed);
        }
    }

    /// Writes the action for `obs` into `action`.
    pub fn act(&mut self, obs: &[f32], action: &mut [f32]) {
        match self {
            Self::Random(rng) => action.iter_mut().for_each(|a| *a = rng.random_range(-1.0..1.0)),
            Self::Zero => action.fill(0.0),
            Self::Trained(policy) => policy.act(obs, action),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_two_names_and_existing_directories_only() {
        assert_eq!("random".parse::<PolicyChoice>().expect("random"), PolicyChoice::Random);
        assert_eq!("zero".parse::<PolicyChoice>().expect("zero"), PolicyChoice::Zero);
        let dir = std::env::temp_dir();
        assert_eq!(dir.to_str().expect("utf-8").parse::<PolicyChoice>().expect("dir"), PolicyChoice::RunDir(dir));
        let error = "/no/such/run".parse::<PolicyChoice>().expect_err("missing dir");
        assert!(error.to_string().contains("random, zero or a run dir"), "{error}");
    }

    #[test]
    fn random_actions_repeat_with_the_episode_seed() {
        let spec = cocrit_envs::spec("ant").expect("registered");
        let mut source = ActionSource::new(&PolicyChoice::Random, &spec).expect("random");
        let mut draw = |seed| {
            source.start_episode(seed);
            let mut action = vec![0.0; spec.act_dim];
            source.act(&[], &mut action);
            action
        };
        let first = draw(7);
        assert_eq!(first, draw(7));
        assert_ne!(first, draw(8));
        assert!(first.iter().all(|a| (-1.0..1.0).contains(a)));
    }
}
