//! `deploy/env.sh rollout`: whole episodes under a policy, one JSON line each with the return,
//! length, how it ended, the per-term reward sums, the observation range and (walkers) the
//! initial hinge angles. Episode k of a command with `--seed S` resets with seed S + k, and so
//! does its random action stream; with `--initial-states FILE` a walker's episodes start instead
//! from recorded hinge angles (a PyBullet episode's reset state, for the cross-play benchmark).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use anyhow::Context;

use cocrit_envs::{Env, LocomotionEnv};
use serde::{Deserialize, Serialize};

use super::{ActionSource, PolicyChoice};

/// One episode, as printed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub env: String,
    pub seed: u64,
    #[serde(rename = "return")]
    pub episode_return: f64,
    pub length: usize,
    pub terminated: bool,
    pub truncated: bool,
    pub blew_up: bool,
    /// Each named reward term summed over the episode (empty for single-term envs that name
    /// none); they add up to the return.
    pub reward_components: BTreeMap<String, f64>,
    /// Per observation entry, over the observations after every step.
    pub obs_min: Vec<f32>,
    pub obs_max: Vec<f32>,
    /// Torso centre-of-mass height after the last step, for the walkers (null for the others).
    pub final_torso_z: Option<f32>,
    /// The hinge angles the episode started from, in action order, for the walkers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_joint_positions: Option<Vec<f32>>,
}

/// Where one episode starts: a seed (the env draws its reset noise from it, and a random
/// policy its actions), and for a walker optionally the hinge angles to start from instead.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EpisodeStart {
    pub seed: u64,
    #[serde(default)]
    pub initial_joint_positions: Option<Vec<f32>>,
}

impl EpisodeStart {
    /// The env's own reset from `seed`.
    pub fn seeded(seed: u64) -> Self {
        Self { seed, initial_joint_positions: None }
    }
}

/// A file of recorded episode starts: a JSON object whose `episodes` each carry `seed` and
/// `initial_joint_positions` (a reference policy's `pybullet.json`), or JSON lines with those
/// fields (what this command prints).
pub fn read_episode_starts(path: &Path) -> anyhow::Result<Vec<EpisodeStart>> {
    #[derive(Deserialize)]
    struct Recorded {
        episodes: Vec<EpisodeStart>,
    }
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let starts = match serde_json::from_str::<Recorded>(&text) {
        Ok(recorded) => recorded.episodes,
        Err(_) => text
            .lines()
            .filter(|line| line.starts_with('{'))
            .enumerate()
            .map(|(index, line)| {
                serde_json::from_str(line).with_context(|| format!("{} line {}: no seed", path.display(), index + 1))
            })
            .collect::<anyhow::Result<_>>()?,
    };
    if starts.is_empty() {
        anyhow::bail!("{}: no episodes (expected {{\"episodes\": [{{\"seed\", \"initial_joint_positions\"}}]}} or such JSON lines)", path.display());
    }
    if let Some(index) = starts.iter().position(|start| start.initial_joint_positions.is_none()) {
        anyhow::bail!("{}: episode {} has no initial_joint_positions", path.display(), index + 1);
    }
    Ok(starts)
}

/// An env from the registry, keeping the walkers' concrete type for their torso height.
pub enum EnvInstance {
    Walker(Box<LocomotionEnv>),
    Other(Box<dyn Env>),
}

impl EnvInstance {
    /// The env called `name`; an unknown name is an error listing the valid ones.
    pub fn make(name: &str) -> anyhow::Result<Self> {
        Ok(match cocrit_envs::locomotion::robots::by_name(name) {
            Some(robot) => Self::Walker(Box::new(LocomotionEnv::new(robot))),
            None => Self::Other(cocrit_envs::make(name)?),
        })
    }

    pub fn env(&self) -> &dyn Env {
        match self {
            Self::Walker(walker) => walker.as_ref(),
            Self::Other(env) => env.as_ref(),
        }
    }

    pub fn env_mut(&mut self) -> &mut dyn Env {
        match self {
            Self::Walker(walker) => walker.as_mut(),
            Self::Other(env) => env.as_mut(),
        }
    }

    fn torso_height(&self) -> Option<f32> {
        match self {
            Self::Walker(walker) => Some(walker.torso_height()),
            Self::Other(_) => None,
        }
    }

    /// Resets as `start` says; the hinge angles of a walker's start are refused for other envs.
    fn reset(&mut self, start: &EpisodeStart, obs: &mut [f32]) -> anyhow::Result<()> {
        match (self, &start.initial_joint_positions) {
            (Self::Walker(walker), Some(q)) => walker.reset_to(q, obs)?,
            (Self::Other(env), Some(_)) => {
                anyhow::bail!("{}: only the walkers start from given joint positions", env.spec().name)
            }
            (instance, None) => instance.env_mut().reset(start.seed, obs)?,
        }
        Ok(())
    }

    fn joint_positions(&self) -> Option<Vec<f32>> {
        match self {
            Self::Walker(walker) => Some(walker.joint_positions().to_vec()),
            Self::Other(_) => None,
        }
    }
}

/// Runs one episode from `start` until the env ends it or `step_limit` steps have passed,
/// calling `watch` with the env after the reset and after every step.
pub fn run_episode(
    instance: &mut EnvInstance,
    source: &mut ActionSource,
    start: &EpisodeStart,
    step_limit: usize,
    mut watch: impl FnMut(&dyn Env),
) -> anyhow::Result<EpisodeRecord> {
    let spec = instance.env().spec();
    let mut obs = vec![0.0; spec.obs_dim];
    let mut action = vec![0.0; spec.act_dim];
    instance.reset(start, &mut obs)?;
    source.start_episode(start.seed);
    watch(instance.env());
    let initial_joint_positions = instance.joint_positions();
    let mut record = EpisodeRecord {
        env: spec.name.to_string(),
        seed: start.seed,
        episode_return: 0.0,
        length: 0,
        terminated: false,
        truncated: false,
        blew_up: false,
        reward_components: BTreeMap::new(),
        obs_min: vec![f32::INFINITY; spec.obs_dim],
        obs_max: vec![f32::NEG_INFINITY; spec.obs_dim],
        final_torso_z: None,
        initial_joint_positions,
    };
    while record.length < step_limit && !(record.terminated || record.truncated) {
        source.act(&obs, &mut action);
        let outcome = instance.env_mut().step(&action, &mut obs)?;
        record.length += 1;
        record.episode_return += f64::from(outcome.reward);
        record.terminated = outcome.terminated;
        record.truncated = outcome.truncated;
        for (index, &value) in obs.iter().enumerate() {
            record.obs_min[index] = record.obs_min[index].min(value);
            record.obs_max[index] = record.obs_max[index].max(value);
        }
        for &(name, value) in instance.env().reward_components() {
            *record.reward_components.entry(name.to_string()).or_default() += f64::from(value);
        }
        watch(instance.env());
    }
    record.blew_up = instance.env().blew_up();
    record.final_torso_z = instance.torso_height();
    Ok(record)
}

/// Prints `episodes` episodes of env `env_name` under `policy` as JSON lines into `out`.
pub fn rollout(
    env_name: &str,
    episodes: usize,
    seed: u64,
    policy: &PolicyChoice,
    out: &mut impl Write,
) -> anyhow::Result<()> {
    let starts: Vec<EpisodeStart> = (0..episodes as u64).map(|k| EpisodeStart::seeded(seed + k)).collect();
    rollout_from(env_name, &starts, policy, out)
}

/// Prints one episode per start of env `env_name` under `policy` as JSON lines into `out`.
pub fn rollout_from(
    env_name: &str,
    starts: &[EpisodeStart],
    policy: &PolicyChoice,
    out: &mut impl Write,
) -> anyhow::Result<()> {
    let mut instance = EnvInstance::make(env_name)?;
    let spec = instance.env().spec();
    let mut source = ActionSource::new(policy, &spec)?;
    for start in starts {
        let record = run_episode(&mut instance, &mut source, start, spec.max_episode_steps, |_| {})?;
        writeln!(out, "{}", serde_json::to_string(&record)?)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn records(env: &str, episodes: usize, seed: u64, policy: &PolicyChoice) -> Vec<EpisodeRecord> {
        let mut out = Vec::new();
        rollout(env, episodes, seed, policy, &mut out).expect("rollout");
        let text = String::from_utf8(out).expect("utf-8");
        text.lines().map(|line| serde_json::from_str(line).expect("a JSON record")).collect()
    }

    #[test]
    fn json_lines_have_every_field_and_components_sum_to_the_return() {
        // Hopper episodes under random actions end within a few dozen steps.
        let lines = {
            let mut out = Vec::new();
            rollout("hopper", 3, 5, &PolicyChoice::Random, &mut out).expect("rollout");
            String::from_utf8(out).expect("utf-8")
        };
        let fields = ["env", "seed", "return", "length", "terminated", "truncated", "blew_up",
            "reward_components", "obs_min", "obs_max", "final_torso_z"];
        for line in lines.lines() {
            let value: serde_json::Value = serde_json::from_str(line).expect("JSON");
            for field in fields {
                assert!(value.get(field).is_some(), "{field} missing in {line}");
            }
        }
        let parsed = records("hopper", 3, 5, &PolicyChoice::Random);
        assert_eq!(parsed.iter().map(|r| r.seed).collect::<Vec<_>>(), [5, 6, 7]);
        for record in &parsed {
            assert_eq!(record.env, "hopper");
            assert!(record.terminated != record.truncated, "an episode ends one way: {record:?}");
            assert_eq!(record.obs_min.len(), 15);
            assert!(record.obs_min.iter().zip(&record.obs_max).all(|(lo, hi)| lo <= hi));
            let sum: f64 = record.reward_components.values().sum();
            let tolerance = 1e-3 * record.episode_return.abs().max(1.0);
            assert!((sum - record.episode_return).abs() <= tolerance, "{sum} vs {}", record.episode_return);
            assert!(record.final_torso_z.is_some());
        }
    }

    #[test]
    fn seeds_fix_the_episodes_and_pendulums_have_no_torso() {
        let first = records("inverted_double_pendulum", 2, 3, &PolicyChoice::Random);
        assert_eq!(first, records("inverted_double_pendulum", 2, 3, &PolicyChoice::Random));
        assert_eq!(first[1], records("inverted_double_pendulum", 1, 4, &PolicyChoice::Random)[0]);
        assert!(first.iter().all(|record| record.final_torso_z.is_none()));
        let zero = records("inverted_double_pendulum", 1, 3, &PolicyChoice::Zero);
        assert_ne!(zero[0], first[0]);
    }

    #[test]
    fn recorded_initial_states_start_the_episodes_and_are_echoed() {
        let seeded = records("half_cheetah", 2, 8, &PolicyChoice::Zero);
        let q = seeded[1].initial_joint_positions.clone().expect("a walker reports its start");
        assert_eq!(q.len(), 6);
        assert!(q.iter().all(|angle| angle.abs() <= 0.1), "{q:?}");
        // A pybullet.json-style file: the second episode starts where seed 9 started.
        let dir = tempfile::tempdir().expect("a temporary dir");
        let file = dir.path().join("starts.json");
        let starts = serde_json::json!({"episodes": [
            {"seed": 9, "initial_joint_positions": q, "return": 1.0},
            {"seed": 1, "initial_joint_positions": [0.05, 0.0, -0.05, 0.0, 0.0, 0.0]},
        ]});
        std::fs::write(&file, starts.to_string()).expect("write");
        let read = read_episode_starts(&file).expect("read");
        let mut out = Vec::new();
        rollout_from("half_cheetah", &read, &PolicyChoice::Zero, &mut out).expect("rollout");
        let replayed: Vec<EpisodeRecord> =
            String::from_utf8(out).expect("utf-8").lines().map(|l| serde_json::from_str(l).expect("json")).collect();
        assert_eq!(replayed[0], seeded[1]);
        assert_eq!(replayed[1].initial_joint_positions, Some(vec![0.05, 0.0, -0.05, 0.0, 0.0, 0.0]));

        // Our own JSON lines read back as starts too.
        let lines = dir.path().join("starts.jsonl");
        let text: Vec<String> = seeded.iter().map(|r| serde_json::to_string(r).expect("json")).collect();
        std::fs::write(&lines, text.join("\n")).expect("write");
        assert_eq!(read_episode_starts(&lines).expect("lines")[1].initial_joint_positions.as_ref(), Some(&q));
    }

    #[test]
    fn initial_states_are_refused_where_they_cannot_apply() {
        let dir = tempfile::tempdir().expect("a temporary dir");
        let file = dir.path().join("starts.json");
        std::fs::write(&file, r#"{"episodes": [{"seed": 0}]}"#).expect("write");
        let error = read_episode_starts(&file).expect_err("no angles");
        assert!(error.to_string().contains("episode 1 has no initial_joint_positions"), "{error}");
        std::fs::write(&file, r#"{"episodes": []}"#).expect("write");
        assert!(read_episode_starts(&file).expect_err("empty").to_string().contains("no episodes"));
        let start = EpisodeStart { seed: 0, initial_joint_positions: Some(vec![0.0]) };
        let error = rollout_from("inverted_double_pendulum", &[start], &PolicyChoice::Zero, &mut Vec::new())
            .expect_err("no walker");
        assert!(error.to_string().contains("only the walkers"), "{error}");
        let start = EpisodeStart { seed: 0, initial_joint_positions: Some(vec![0.0; 2]) };
        let error = rollout_from("hopper", &[start], &PolicyChoice::Zero, &mut Vec::new()).expect_err("count");
        assert!(error.to_string().contains("2 joint positions given, the robot has 3"), "{error}");
    }

    #[test]
    fn an_unknown_env_is_refused_with_the_valid_names() {
        let error = rollout("humanoid", 1, 0, &PolicyChoice::Random, &mut Vec::new()).expect_err("unknown");
        let message = error.to_string();
        assert!(message.contains("unknown environment 'humanoid'"), "{message}");
        for &name in cocrit_envs::names() {
            assert!(message.contains(name), "{name} missing in: {message}");
        }
    }
}
