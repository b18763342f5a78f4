//! The run configuration: one serde struct per process role, every field documented with its
//! default (the paper's value where the paper gives one, see `../shared/PAPER.md`).
//!
//! A config file is TOML with the sections `[run]`, `[learner]` and `[actor]`, and the chosen
//! algorithm's own section (`[ddpg]`, `[td3]`, ...), which this crate carries without knowing its
//! fields: the algorithm declares and checks them in the learner
//! (`learner/src/algorithms/<algo>/config.rs`). The launcher adds `[acting]` (what the actors need
//! of the algorithm) and, for a Gymnasium env, `[gym]`. Unknown sections and fields, wrong types
//! and out-of-range values are refused with the field named.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Why a configuration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("config field `{field}` = {value} is not allowed; allowed: {allowed}")]
    Invalid { field: &'static str, value: String, allowed: &'static str },
    #[error("config file {path}: {message}")]
    Parse { path: String, message: String },
    #[error("config field `{field}`: {message}")]
    Unknown { field: &'static str, message: String },
}

/// The training algorithm: DDPG, the paper's three variants of it, and the off-policy
/// baselines of Table I.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Deep deterministic policy gradient (Lillicrap et al.), the paper's baseline.
    Ddpg,
    /// DDPG with the compatible critic loss (eq. 22-24).
    DdpgC,
    /// DDPG with the Q_max target clip (eq. 25-27).
    DdpgOs,
    /// DDPG with both: the paper's DDPG-COS.
    DdpgCos,
    /// Twin delayed DDPG (Fujimoto et al. 2018).
    Td3,
    /// Soft actor-critic with automatic entropy temperature (Haarnoja et al. 2018).
    Sac,
    /// Distributed distributional DDPG (Barth-Maron et al. 2018): a categorical critic and
    /// N-step returns.
    D4pg,
    /// Advantage actor-critic (Mnih et al. 2016), synchronous: a Gaussian policy and a value
    /// network trained on the actors' newest segments.
    A2c,
    /// Proximal policy optimization (Schulman et al. 2017), clipped objective.
    Ppo,
}

impl Algo {
    pub const ALLOWED: &'static str = "ddpg, ddpg-c, ddpg-os, ddpg-cos, td3, sac, d4pg, a2c, ppo";
    pub const ALL: [Algo; 9] = [Algo::Ddpg, Algo::DdpgC, Algo::DdpgOs, Algo::DdpgCos, Algo::Td3, Algo::Sac, Algo::D4pg, Algo::A2c, Algo::Ppo];
    pub const OFF_POLICY_NAMES: &'static str = "ddpg, ddpg-c, ddpg-os, ddpg-cos, td3, sac, d4pg";
    /// The algorithms that learn from a replay buffer of transitions.
    pub const OFF_POLICY: [Algo; 7] = [Algo::Ddpg, Algo::DdpgC, Algo::DdpgOs, Algo::DdpgCos, Algo::Td3, Algo::Sac, Algo::D4pg];
    /// DDPG and the paper's variants of it (one implementation in the learner).
    pub const DDPG_FAMILY: [Algo; 4] = [Algo::Ddpg, Algo::DdpgC, Algo::DdpgOs, Algo::DdpgCos];

    pub fn parse(name: &str) -> Result<Self, ConfigError> {
        Self::ALL
            .into_iter()
            .find(|a| a.name() == name)
            .ok_or_else(|| ConfigError::Invalid { field: "run.algo", value: format!("'{name}'"), allowed: Self::ALLOWED })
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Ddpg => "ddpg",
            Self::DdpgC => "ddpg-c",
            Self::DdpgOs => "ddpg-os",
            Self::DdpgCos => "ddpg-cos",
            Self::Td3 => "td3",
            Self::Sac => "sac",
            Self::D4pg => "d4pg",
            Self::A2c => "a2c",
            Self::Ppo => "ppo",
        }
    }

    /// The name of the algorithm's own config section: `ddpg` for DDPG and its three variants
    /// (one implementation), else the algorithm's name.
    pub fn section(self) -> &'static str {
        match self {
            Self::Ddpg | Self::DdpgC | Self::DdpgOs | Self::DdpgCos => "ddpg",
            other => other.name(),
        }
    }

    /// Whether the algorithm learns from the current policy's segments (A2C, PPO) rather than
    /// from a replay buffer.
    pub fn on_policy(self) -> bool {
        matches!(self, Self::A2c | Self::Ppo)
    }

    /// What the actors' network outputs: SAC's actor is a squashed Gaussian that the actors
    /// sample from; A2C's and PPO's a Gaussian with a state-independent log std, and their
    /// value network; every other algorithm's is deterministic and explores by added noise.
    pub fn policy_head(self) -> crate::layout::PolicyHead {
        match self {
            Self::Sac => crate::layout::PolicyHead::SquashedGaussian,
            Self::A2c | Self::Ppo => crate::layout::PolicyHead::Gaussian,
            _ => crate::layout::PolicyHead::Deterministic,
        }
    }

    /// Whether the critic loss is weighted by the compatible-critic rates.
    pub fn compatible_critic(self) -> bool {
        matches!(self, Self::DdpgC | Self::DdpgCos)
    }

    /// Whether TD targets are clipped to Q_max.
    pub fn clips_to_q_max(self) -> bool {
        matches!(self, Self::DdpgOs | Self::DdpgCos)
    }
}

/// How every linear layer of actor and critic is initialized.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NetworkInit {
    /// PyTorch's `nn.Linear` default, the paper's framework (and SB3's and CleanRL's): weights
    /// and biases uniform in +-1/sqrt(fan_in).
    Pytorch,
    /// tch's `nn::linear` default: weights Kaiming-uniform with the ReLU gain,
    /// +-sqrt(6/fan_in) (2.45x PyTorch's), biases uniform in +-1/sqrt(fan_in).
    Kaiming,
}

/// Where the learner's networks, optimizer state and minibatches live.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LearnerDevice {
    /// The first CUDA device when there is one, else the CPU (saying so in one log line).
    Auto,
    /// The CPU.
    Cpu,
    /// The first CUDA device; an error where there is none.
    Cuda,
}

impl LearnerDevice {
    pub const ALLOWED: &'static str = "auto, cpu, cuda";

    pub fn parse(name: &str) -> Result<Self, ConfigError> {
        match name {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            _ => Err(ConfigError::Invalid { field: "learner.device", value: format!("'{name}'"), allowed: Self::ALLOWED }),
        }
    }
}

/// How the one learner of a pack (`--seeds`, `--sweep`) updates its runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PackUpdate {
    /// One update of every run still training, in batched kernels, whenever each owes one.
    Batched,
    /// Each run's own update, one after another, with the kernels of a run alone: a lockstep
    /// pack's runs then write the files of the same seeds alone, byte for byte (at the same
    /// `learner.threads`).
    Each,
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Exploration noise added to the actor's action during training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoiseKind {
    /// Independent N(0, sigma) per action dimension.
    Gaussian,
    /// Ornstein-Uhlenbeck process (theta, sigma), reset at every episode start.
    Ou,
}

/// How many actor processes to start: a number, or `auto` (cores - 1, at least 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActorCount {
    Auto,
    Fixed(usize),
}

impl ActorCount {
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        if text == "auto" {
            return Ok(Self::Auto);
        }
        text.parse::<usize>().map(Self::Fixed).map_err(|_| ConfigError::Invalid {
            field: "run.actors",
            value: format!("'{text}'"),
            allowed: ACTORS_ALLOWED,
        })
    }

    /// The number of actors on a machine with `cores` cores.
    pub fn resolve(self, cores: usize) -> usize {
        match self {
            Self::Auto => cores.saturating_sub(1).clamp(1, crate::MAX_ACTORS),
            Self::Fixed(n) => n,
        }
    }
}

const ACTORS_ALLOWED: &str = "'auto' or an integer in 1..=32";

impl fmt::Display for ActorCount {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        match self {
            Self::Auto => f.write_str("auto"),
            Self::Fixed(n) => write!(f, "{n}"),
        }
    }
}

impl Serialize for ActorCount {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Auto => s.serialize_str("auto"),
            Self::Fixed(n) => s.serialize_u64(*n as u64),
        }
    }
}

impl<'de> Deserialize<'de> for ActorCount {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = ActorCount;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str(ACTORS_ALLOWED)
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<ActorCount, E> {
                usize::try_from(v).map(ActorCount::Fixed).map_err(|_| E::custom(format!("actors = {v}: expected {ACTORS_ALLOWED}")))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<ActorCount, E> {
                Ok(ActorCount::Fixed(v as usize))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<ActorCount, E> {
                ActorCount::parse(v).map_err(E::custom)
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// What to run: environment, algorithm, budget and evaluation cadence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunSection {
    /// Environment name (see `deploy/env.sh list`). Default `inverted_pendulum_swingup`.
    pub env: String,
    /// Algorithm: `ddpg`, `ddpg-c`, `ddpg-os`, `ddpg-cos` (the paper's), `td3`, `sac`, `d4pg`
    /// (Table I's off-policy baselines), `a2c` or `ppo` (its on-policy ones); each has its own
    /// section (`[ddpg]` for the first four). Default `ddpg-cos`.
    pub algo: Algo,
    /// Seed of the whole run; actor i uses a stream derived from it. Default 0.
    pub seed: u64,
    /// Total env steps of the run (the paper: 2e6).
    pub steps: u64,
    /// Actor processes: a number or `auto` (cores - 1, at least 1). Default `auto`.
    pub actors: ActorCount,
    /// Env steps of uniform random actions before the first update. Default 1e4.
    pub warmup: u64,
    /// Env steps between evaluations (the paper: 1e4).
    pub eval_every: u64,
    /// Deterministic test episodes per evaluation (the paper: 10).
    pub eval_episodes: u32,
    /// Reproducible mode (one actor only): after each batch the actor waits until the learner
    /// has stored it and done the updates it owes, so which weights choose which action no
    /// longer depends on process timing and a seed gives identical evals.csv. Slower: the
    /// actor and the learner take turns. Default false.
    pub lockstep: bool,
    /// TensorBoard event files, written live into the run dir's `tb/` (every figure of
    /// train.csv, evals.csv and compat.csv as a scalar at its env steps). Default true.
    pub tensorboard: bool,
}

impl Default for RunSection {
    fn default() -> Self {
        Self {
            env: "inverted_pendulum_swingup".into(),
            algo: Algo::DdpgCos,
            seed: 0,
            steps: 2_000_000,
            actors: ActorCount::Auto,
            warmup: 10_000,
            eval_every: 10_000,
            eval_episodes: 10,
            lockstep: false,
            tensorboard: true,
        }
    }
}

/// The learner: networks, optimisation, replay, and how often it talks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerSection {
    /// Units of both hidden layers of actor and critic (the paper: 256).
    pub hidden: usize,
    /// Initialization of every linear layer: `pytorch` (default, the paper's framework:
    /// weights and biases U(+-1/sqrt(fan_in))) or `kaiming` (tch's default, weights
    /// U(+-sqrt(6/fan_in))).
    pub init: NetworkInit,
    /// Minibatch size (the paper: 128).
    pub batch_size: usize,
    /// Discount factor (the paper: 0.95).
    pub gamma: f64,
    /// Soft target update rate (the paper: 0.005).
    pub tau: f64,
    /// Adam learning rate of the actor (the paper: 3e-4).
    pub actor_lr: f64,
    /// Adam learning rate of the critic (the paper: 3e-4).
    pub critic_lr: f64,
    /// Replay buffer capacity in transitions, uniform sampling (the paper: 5e4).
    pub replay_capacity: usize,
    /// Learner updates per env step, enforced by backpressure (Algorithm 1: 1).
    pub updates_per_step: f64,
    /// Broadcast the actor's weights every this many updates. Default 1.
    pub broadcast_every: u64,
    /// Env steps between rows of train.csv. Default 1000.
    pub log_every: u64,
    /// libtorch intra-op threads. Default 1. Rule: more only where idle cores are left beyond
    /// the actors (threads + actors <= cores): measured on 2 cores with an actor running, a
    /// second thread made updates 14-18x slower (`deploy/reports/learner_throughput.md`). In a
    /// pack (`--seeds`, `--sweep`): the threads its runs are split over, a share of the runs each
    /// with one libtorch thread (the launcher sets as many as cores or runs on a CPU, one on a
    /// GPU, unless the config sets it).
    pub threads: usize,
    /// Where the networks, optimizer state and minibatches live: `cpu` (default), `cuda` (an
    /// error without a GPU) or `auto` (CUDA when there is a GPU, else the CPU).
    pub device: LearnerDevice,
    /// Critic steps per update, each on its own minibatch, before the one actor step
    /// (Fig. 4 of the paper varies it). Default 1.
    pub critic_steps_per_update: usize,
    /// Compute the CKA and NBS compatibility scores of actor and critic at every evaluation
    /// (compat.csv). Default true.
    pub compat_scores: bool,
    /// Count-sketch buckets M of the compatibility kernels (the paper: 256).
    pub compat_buckets: usize,
    /// Replay samples the scores use; 0 = the whole buffer (default).
    pub compat_samples: usize,
    /// Env steps between checkpoints (one is also written at the end). Default 1e5.
    pub checkpoint_every: u64,
    /// How a pack's one learner (`--seeds`, `--sweep`) updates its runs: `batched` (default) or
    /// `each` (byte-identical to the runs alone, no batching). A run alone ignores it.
    pub pack_update: PackUpdate,
}

impl Default for LearnerSection {
    fn default() -> Self {
        Self {
            hidden: 256,
            init: NetworkInit::Pytorch,
            batch_size: 128,
            gamma: 0.95,
            tau: 0.005,
            actor_lr: 3e-4,
            critic_lr: 3e-4,
            replay_capacity: 50_000,
            updates_per_step: 1.0,
            broadcast_every: 1,
            log_every: 1_000,
            threads: 1,
            device: LearnerDevice::Cpu,
            critic_steps_per_update: 1,
            compat_scores: true,
            compat_buckets: 256,
            compat_samples: 0,
            checkpoint_every: 100_000,
            pack_update: PackUpdate::Batched,
        }
    }
}

/// The actors: exploration and batching.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorSection {
    /// Exploration noise: `gaussian` (default) or `ou`.
    pub noise: NoiseKind,
    /// Standard deviation of the Gaussian noise. Default 0.1.
    pub noise_sigma: f64,
    /// Ornstein-Uhlenbeck mean reversion. Default 0.15 (DDPG's, Lillicrap et al.).
    pub ou_theta: f64,
    /// Ornstein-Uhlenbeck volatility, per unit time step (one env step). Default 0.2 (DDPG's).
    pub ou_sigma: f64,
    /// Transitions per published batch. Default 16.
    pub batch_rows: usize,
    /// Act uniformly at random for the whole run while the actor network still trains (the
    /// paper's "incompatible critic" experiment, Fig. 3). Default false.
    pub random_actions: bool,
}

impl Default for ActorSection {
    fn default() -> Self {
        Self { noise: NoiseKind::Gaussian, noise_sigma: 0.1, ou_theta: 0.15, ou_sigma: 0.2, batch_rows: 16, random_actions: false }
    }
}

/// A Gymnasium environment stepped by Python actors (`actors/python/`) instead of an env of
/// the registry: its id, the module imported first to register it, and the sizes its spaces
/// had when the launcher looked (`deploy/launch.sh --gym-env`). `run.env` holds the same id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GymSection {
    /// The Gymnasium id, e.g. `Pendulum-v1`.
    pub id: String,
    /// A module to import before `gymnasium.make` (e.g. `pybullet_envs_gymnasium`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub module: Option<String>,
    /// Length of the flattened Box observation.
    pub obs_dim: usize,
    /// Length of the Box action (the actors scale [-1, 1] to its bounds).
    pub act_dim: usize,
    /// The env's time limit (`env.spec.max_episode_steps`).
    pub max_episode_steps: usize,
}

/// The name and sizes of a run's environment, wherever it runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EnvShape {
    pub name: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub max_episode_steps: usize,
}

/// What the actors need of the run's algorithm: computed from the algorithm's own section by
/// the learner's algorithm and written by the launcher as `[acting]` (not a setting: a file
/// that sets it is refused; change the algorithm's section instead). It names no algorithm, so
/// that the actors, the gateway and the Python actors follow an algorithm they do not know.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActingSection {
    /// Env steps each transition row spans (an N-step adder in the actors); 1 for single steps.
    pub n_step: u32,
    /// Steps of the on-policy segments the actors send instead of transitions, per policy
    /// iteration; 0 for an algorithm that learns from transitions.
    pub segment_steps: usize,
    /// Policy versions a segment may lag behind the learner's and still be trained on.
    pub max_policy_lag: u64,
    /// Clamp of a squashed Gaussian policy's log standard deviation (unused by other heads).
    pub log_std_min: f64,
    pub log_std_max: f64,
}

impl ActingSection {
    /// An algorithm that learns from single-step transitions with a policy of any head and the
    /// usual log std clamp [-20, 2].
    pub const SINGLE_STEPS: Self = Self { n_step: 1, segment_steps: 0, max_policy_lag: 0, log_std_min: -20.0, log_std_max: 2.0 };

    /// The segments' length and allowed lag, for an on-policy algorithm.
    pub fn on_policy_segments(&self) -> Option<(usize, u64)> {
        (self.segment_steps > 0).then_some((self.segment_steps, self.max_policy_lag))
    }
}

/// The whole run configuration, as written to `config.toml` in the run dir: the sections this
/// crate declares (`[run]`, `[learner]`, `[actor]`, `[acting]`, `[gym]`) and the chosen
/// algorithm's own section (`[ddpg]` for DDPG and its variants, `[td3]`, `[sac]`, `[d4pg]`,
/// `[a2c]`, `[ppo]`: [`Algo::section`]), carried as TOML: its fields are declared, defaulted and
/// checked by the algorithm in the learner (`learner/src/algorithms/<algo>/config.rs`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunConfig {
    pub run: RunSection,
    pub learner: LearnerSection,
    pub actor: ActorSection,
    /// The fields of the algorithm's section, as written (missing ones take the algorithm's
    /// defaults).
    pub algorithm: toml::Table,
    /// What the actors need of the algorithm; present in a run dir's config.toml.
    pub acting: Option<ActingSection>,
    /// Present when the run's env is a Gymnasium env stepped by Python actors.
    pub gym: Option<GymSection>,
}

/// `config.toml` as serde sees it: the declared sections, and any other table (which must be
/// the chosen algorithm's section).
#[derive(Serialize, Deserialize)]
#[serde(default)]
struct ConfigFile {
    run: RunSection,
    learner: LearnerSection,
    actor: ActorSection,
    #[serde(skip_serializing_if = "Option::is_none")]
    acting: Option<ActingSection>,
    #[serde(skip_serializing_if = "Option::is_none")]
    gym: Option<GymSection>,
    #[serde(flatten)]
    sections: std::collections::BTreeMap<String, toml::Value>,
}

impl Default for ConfigFile {
    fn default() -> Self {
        let c = RunConfig::default();
        Self { run: c.run, learner: c.learner, actor: c.actor, acting: None, gym: None, sections: Default::default() }
    }
}

impl TryFrom<ConfigFile> for RunConfig {
    type Error = String;

    /// Takes the chosen algorithm's section out of the other tables; any other is refused.
    fn try_from(file: ConfigFile) -> Result<Self, String> {
        let own = file.run.algo.section();
        let others = file.sections.keys().filter(|name| *name != own && Algo::ALL.iter().any(|a| a.section() == name.as_str())).count();
        if others > 1 {
            return Err(format!("this config holds the sections of several algorithms, as the config.toml of a run dir made by an older cocrit does: `deploy/launch.sh --resume RUN_DIR` rewrites it in this version's format, or keep [run], [learner], [actor] and [{own}] only"));
        }
        let mut algorithm = toml::Table::new();
        for (name, value) in file.sections {
            if name != own {
                return Err(if Algo::ALL.iter().any(|a| a.section() == name) {
                    format!("[{name}] is another algorithm's section; this run's algo is {} (its section: [{own}]): remove [{name}] or change run.algo", file.run.algo)
                } else {
                    format!("unknown section [{name}]; allowed: [run], [learner], [actor], [gym] and the algorithm's own ([{own}] for algo = {})", file.run.algo)
                });
            }
            match value {
                toml::Value::Table(t) => algorithm = t,
                other => return Err(format!("`{name}` must be a section ([{name}]), not a {}", other.type_str())),
            }
        }
        Ok(Self { run: file.run, learner: file.learner, actor: file.actor, algorithm, acting: file.acting, gym: file.gym })
    }
}

impl<'de> Deserialize<'de> for RunConfig {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        RunConfig::try_from(ConfigFile::deserialize(d)?).map_err(serde::de::Error::custom)
    }
}

impl Serialize for RunConfig {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut sections = std::collections::BTreeMap::new();
        if !self.algorithm.is_empty() {
            sections.insert(self.run.algo.section().to_string(), toml::Value::Table(self.algorithm.clone()));
        }
        ConfigFile { run: self.run.clone(), learner: self.learner.clone(), actor: self.actor.clone(), acting: self.acting.clone(), gym: self.gym.clone(), sections }.serialize(s)
    }
}

impl RunConfig {
    /// Parses TOML text; `origin` names the file in error messages. Besides the declared
    /// sections only the chosen algorithm's own is allowed.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse { path: origin.to_string(), message: e.to_string() })
    }

    /// Reads and parses a TOML file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError::Parse { path: origin.clone(), message: e.to_string() })?;
        Self::from_toml(&text, &origin)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a RunConfig always serializes")
    }

    /// The run's env: from `[gym]` for a Gymnasium env, else from `registered`, the registry's
    /// lookup of `run.env` (this crate does not depend on the environments).
    pub fn env_shape<E: fmt::Display>(&self, registered: impl FnOnce(&str) -> Result<EnvShape, E>) -> Result<EnvShape, ConfigError> {
        match &self.gym {
            Some(g) => Ok(EnvShape { name: g.id.clone(), obs_dim: g.obs_dim, act_dim: g.act_dim, max_episode_steps: g.max_episode_steps }),
            None => registered(&self.run.env).map_err(|e| ConfigError::Unknown { field: "run.env", message: e.to_string() }),
        }
    }

    /// The actors' network of this run on an env of `obs_dim` observations and `act_dim`
    /// actions: the learner's hidden width and the algorithm's head.
    pub fn actor_layout(&self, obs_dim: usize, act_dim: usize) -> crate::ActorLayout {
        crate::ActorLayout::new(obs_dim, self.learner.hidden, act_dim).with_head(self.run.algo.policy_head())
    }

    /// What the actors need of the algorithm (`[acting]`), which the launcher writes into the
    /// run dir's config.toml.
    pub fn acting(&self) -> Result<&ActingSection, ConfigError> {
        self.acting.as_ref().ok_or_else(|| ConfigError::Unknown {
            field: "acting",
            message: "this config has no [acting] section, which the launcher computes from the algorithm's settings: start runs with deploy/launch.sh (cocrit-launch), which writes it into the run dir's config.toml".into(),
        })
    }

    /// Checks every value's range. Environment names are checked by whoever knows the
    /// registry (the launcher), since this crate does not depend on the environments.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.run;
        let l = &self.learner;
        let a = &self.actor;
        if let ActorCount::Fixed(n) = r.actors {
            check("run.actors", n as f64, (1..=crate::MAX_ACTORS).contains(&n), ACTORS_ALLOWED)?;
        }
        if r.lockstep && r.actors != ActorCount::Fixed(1) {
            return Err(ConfigError::Invalid { field: "run.lockstep", value: format!("true with actors = {}", r.actors), allowed: "true only with actors = 1" });
        }
        if self.gym.is_some() && r.algo.on_policy() {
            return Err(ConfigError::Invalid { field: "run.algo", value: format!("{} with a [gym] env", r.algo), allowed: "an off-policy algorithm with [gym] (the Python actor sends transitions only; a2c and ppo run on the registered envs)" });
        }
        if r.lockstep && r.algo.on_policy() {
            return Err(ConfigError::Invalid { field: "run.lockstep", value: format!("true with algo = {}", r.algo), allowed: "false for a2c and ppo (they are synchronous already: an actor waits for the weights after each segment)" });
        }
        check("run.steps", r.steps as f64, r.steps > 0, "an integer > 0")?;
        // A2C and PPO act with their policy from the first step: no warm-up.
        if r.warmup >= r.steps && !r.algo.on_policy() {
            return Err(ConfigError::Invalid { field: "run.warmup", value: format!("{} with run.steps = {}", r.warmup, r.steps), allowed: "an integer below run.steps (a run whose warm-up is its whole budget never updates)" });
        }
        check("run.eval_every", r.eval_every as f64, r.eval_every > 0, "an integer > 0")?;
        check("run.eval_episodes", r.eval_episodes as f64, r.eval_episodes > 0, "an integer > 0")?;
        check("learner.hidden", l.hidden as f64, (1..=4096).contains(&l.hidden), "an integer in 1..=4096")?;
        check("learner.batch_size", l.batch_size as f64, l.batch_size > 0 && l.batch_size <= l.replay_capacity, "an integer in 1..=learner.replay_capacity")?;
        check("learner.gamma", l.gamma, (0.0..=1.0).contains(&l.gamma), "a number in [0, 1]")?;
        check("learner.tau", l.tau, l.tau > 0.0 && l.tau <= 1.0, "a number in (0, 1]")?;
        check("learner.actor_lr", l.actor_lr, l.actor_lr > 0.0 && l.actor_lr.is_finite(), "a finite number > 0")?;
        check("learner.critic_lr", l.critic_lr, l.critic_lr > 0.0 && l.critic_lr.is_finite(), "a finite number > 0")?;
        check("learner.replay_capacity", l.replay_capacity as f64, l.replay_capacity > 0, "an integer > 0")?;
        check("learner.updates_per_step", l.updates_per_step, l.updates_per_step > 0.0 && l.updates_per_step <= 100.0, "a number in (0, 100]")?;
        check("learner.broadcast_every", l.broadcast_every as f64, l.broadcast_every > 0, "an integer > 0")?;
        check("learner.log_every", l.log_every as f64, l.log_every > 0, "an integer > 0")?;
        check("learner.threads", l.threads as f64, (1..=256).contains(&l.threads), "an integer in 1..=256")?;
        check("learner.critic_steps_per_update", l.critic_steps_per_update as f64, (1..=100).contains(&l.critic_steps_per_update), "an integer in 1..=100")?;
        check("learner.checkpoint_every", l.checkpoint_every as f64, l.checkpoint_every > 0, "an integer > 0")?;
        check("learner.compat_buckets", l.compat_buckets as f64, (2..=4096).contains(&l.compat_buckets), "an integer in 2..=4096")?;
        check("actor.noise_sigma", a.noise_sigma, a.noise_sigma >= 0.0 && a.noise_sigma.is_finite(), "a finite number >= 0")?;
        check("actor.ou_theta", a.ou_theta, a.ou_theta >= 0.0 && a.ou_theta <= 1.0, "a number in [0, 1]")?;
        check("actor.ou_sigma", a.ou_sigma, a.ou_sigma >= 0.0 && a.ou_sigma.is_finite(), "a finite number >= 0")?;
        check("actor.batch_rows", a.batch_rows as f64, (1..=4096).contains(&a.batch_rows), "an integer in 1..=4096")?;
        if let Some(c) = &self.acting {
            check("acting.n_step", c.n_step as f64, (1..=crate::messages::TransitionRow::MAX_STEPS).contains(&c.n_step), "an integer in 1..=100")?;
            check("acting.segment_steps", c.segment_steps as f64, c.segment_steps <= 1_000_000, "an integer in 0..=1000000")?;
            check("acting.log_std_min", c.log_std_min, c.log_std_min.is_finite() && c.log_std_min < c.log_std_max, "a finite number below acting.log_std_max")?;
            check("acting.log_std_max", c.log_std_max, c.log_std_max.is_finite(), "a finite number")?;
            if (c.segment_steps > 0) != r.algo.on_policy() {
                return Err(ConfigError::Invalid { field: "acting.segment_steps", value: format!("{} with algo = {}", c.segment_steps, r.algo), allowed: "> 0 exactly for the on-policy algorithms (a2c, ppo)" });
            }
        }
        if let Some(g) = &self.gym {
            if g.id != r.env {
                return Err(ConfigError::Invalid { field: "gym.id", value: format!("'{}' with run.env = '{}'", g.id, r.env), allowed: "the same id as run.env" });
            }
            check("gym.obs_dim", g.obs_dim as f64, (1..=65_536).contains(&g.obs_dim), "an integer in 1..=65536")?;
            check("gym.act_dim", g.act_dim as f64, (1..=4096).contains(&g.act_dim), "an integer in 1..=4096")?;
            check("gym.max_episode_steps", g.max_episode_steps as f64, (1..=1_000_000).contains(&g.max_episode_steps), "an integer in 1..=1000000")?;
        }
        Ok(())
    }
}

/// `Ok` when `ok`, else the refusal of `field = value` with what is allowed.
pub fn check(field: &'static str, value: f64, ok: bool, allowed: &'static str) -> Result<(), ConfigError> {
    if ok { Ok(()) } else { Err(ConfigError::Invalid { field, value: value.to_string(), allowed }) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_and_valid() {
        let c = RunConfig::default();
        c.validate().unwrap();
        assert_eq!(c.learner.batch_size, 128);
        assert_eq!(c.learner.gamma, 0.95);
        assert_eq!(c.learner.tau, 0.005);
        assert_eq!(c.learner.replay_capacity, 50_000);
        assert_eq!(c.run.eval_every, 10_000);
        assert_eq!(c.run.eval_episodes, 10);
        assert_eq!(c.learner.init, NetworkInit::Pytorch);
        assert_eq!((c.actor.noise, c.actor.noise_sigma, c.actor.ou_theta, c.actor.ou_sigma), (NoiseKind::Gaussian, 0.1, 0.15, 0.2));
    }

    #[test]
    fn algorithms_parse_by_name_and_carry_their_switches() {
        for algo in Algo::ALL {
            assert_eq!(Algo::parse(algo.name()), Ok(algo));
        }
        assert!(!Algo::Ddpg.compatible_critic() && !Algo::Ddpg.clips_to_q_max());
        assert!(Algo::DdpgC.compatible_critic() && !Algo::DdpgC.clips_to_q_max());
        assert!(!Algo::DdpgOs.compatible_critic() && Algo::DdpgOs.clips_to_q_max());
        assert!(Algo::DdpgCos.compatible_critic() && Algo::DdpgCos.clips_to_q_max());
        assert_eq!(RunConfig::default().run.algo, Algo::DdpgCos);
        assert!(Algo::parse("td4").unwrap_err().to_string().contains("ddpg, ddpg-c, ddpg-os, ddpg-cos, td3, sac, d4pg, a2c, ppo"));
        assert_eq!(Algo::ALLOWED, Algo::ALL.map(Algo::name).join(", "), "the refusal lists exactly the algorithms there are");
        assert_eq!(Algo::ALL.iter().filter(|a| a.policy_head() == crate::layout::PolicyHead::SquashedGaussian).collect::<Vec<_>>(), [&Algo::Sac]);
        let gaussian: Vec<_> = Algo::ALL.into_iter().filter(|a| a.policy_head() == crate::layout::PolicyHead::Gaussian).collect();
        assert_eq!(gaussian, [Algo::A2c, Algo::Ppo]);
        assert_eq!(Algo::ALL.into_iter().filter(|a| a.on_policy()).collect::<Vec<_>>(), gaussian);
        assert!(Algo::OFF_POLICY.iter().all(|a| !a.on_policy()) && Algo::OFF_POLICY.len() + 2 == Algo::ALL.len());
    }

    #[test]
    fn only_the_chosen_algorithms_section_is_carried_and_another_is_refused_with_the_fix_named() {
        let c = RunConfig::from_toml("[run]\nalgo = \"td3\"\n[td3]\npolicy_delay = 3\n", "x").unwrap();
        assert_eq!(c.algorithm.get("policy_delay").and_then(toml::Value::as_integer), Some(3));
        assert_eq!(RunConfig::from_toml(&c.to_toml(), "x").unwrap(), c, "the section survives config.toml");
        assert!(c.to_toml().contains("[td3]"), "{}", c.to_toml());
        let family = RunConfig::from_toml("[run]\nalgo = \"ddpg-os\"\n[ddpg]\ncompat_lambda = 0.4\n", "x").unwrap();
        assert_eq!(family.algorithm.get("compat_lambda").and_then(toml::Value::as_float), Some(0.4), "the DDPG family shares [ddpg]");
        assert_eq!(Algo::ALL.map(Algo::section), ["ddpg", "ddpg", "ddpg", "ddpg", "td3", "sac", "d4pg", "a2c", "ppo"]);
        let e = RunConfig::from_toml("[run]\nalgo = \"td3\"\n[sac]\ninitial_alpha = 0.5\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("cfg.toml") && e.contains("[sac] is another algorithm's section") && e.contains("[td3]") && e.contains("remove [sac]"), "{e}");
        let e = RunConfig::from_toml("[run]\nalgo = \"td3\"\n[sac]\n[d4pg]\n[td3]\n", "config.toml").unwrap_err().to_string();
        assert!(e.contains("older cocrit") && e.contains("--resume"), "a former run dir's config names the fix: {e}");
        let e = RunConfig::from_toml("[lerner]\nhidden = 64\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("unknown section [lerner]") && e.contains("[ddpg] for algo = ddpg-cos"), "{e}");
        let e = RunConfig::from_toml("ddpg = 3\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("`ddpg` must be a section"), "{e}");
        assert!(RunConfig::default().algorithm.is_empty() && !RunConfig::default().to_toml().contains("[ddpg]"), "an empty section is not written");
    }

    #[test]
    fn the_acting_section_is_required_where_actors_read_it_and_checked() {
        let mut c = RunConfig::default();
        let e = c.acting().unwrap_err().to_string();
        assert!(e.contains("[acting]") && e.contains("deploy/launch.sh"), "{e}");
        c.acting = Some(ActingSection { n_step: 5, ..ActingSection::SINGLE_STEPS });
        c.validate().unwrap();
        assert_eq!(RunConfig::from_toml(&c.to_toml(), "x").unwrap(), c, "[acting] survives config.toml");
        assert_eq!(c.acting().unwrap().on_policy_segments(), None);
        c.acting.as_mut().unwrap().n_step = 0;
        assert!(c.validate().unwrap_err().to_string().contains("acting.n_step"));
        c.acting = Some(ActingSection { log_std_min: 3.0, ..ActingSection::SINGLE_STEPS });
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("acting.log_std_min") && e.contains("below acting.log_std_max"), "{e}");
        c.acting = Some(ActingSection { segment_steps: 2048, ..ActingSection::SINGLE_STEPS });
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("acting.segment_steps") && e.contains("algo = ddpg-cos"), "{e}");
        c.run.algo = Algo::Ppo;
        c.validate().unwrap();
        assert_eq!(c.acting().unwrap().on_policy_segments(), Some((2048, 0)));
        c.acting = Some(ActingSection::SINGLE_STEPS);
        assert!(c.validate().unwrap_err().to_string().contains("acting.segment_steps"), "an on-policy run needs segments");
        let e = RunConfig::from_toml("[acting]\nn_step = 1\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("segment_steps"), "every field of [acting] is required: {e}");
    }

    #[test]
    fn a_gym_section_sets_the_env_shape_and_is_checked() {
        let mut c = RunConfig::default();
        let registered = |name: &str| -> Result<EnvShape, String> { Ok(EnvShape { name: name.into(), obs_dim: 5, act_dim: 1, max_episode_steps: 1000 }) };
        assert_eq!(c.env_shape(registered).unwrap().obs_dim, 5, "no [gym]: the registry's");
        c.run.env = "Pendulum-v1".into();
        c.gym = Some(GymSection { id: "Pendulum-v1".into(), module: None, obs_dim: 3, act_dim: 1, max_episode_steps: 200 });
        c.validate().unwrap();
        assert_eq!(c.env_shape(registered).unwrap(), EnvShape { name: "Pendulum-v1".into(), obs_dim: 3, act_dim: 1, max_episode_steps: 200 });
        let back = RunConfig::from_toml(&c.to_toml(), "test").unwrap();
        assert_eq!(back, c, "the section survives config.toml");
        c.run.env = "Hopper-v5".into();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("gym.id") && e.contains("run.env = 'Hopper-v5'"), "{e}");
        c.run.env = "Pendulum-v1".into();
        c.run.algo = Algo::Ppo;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("run.algo") && e.contains("ppo with a [gym] env") && e.contains("off-policy"), "{e}");
        c.run.algo = Algo::DdpgCos;
        c.gym.as_mut().unwrap().obs_dim = 0;
        assert!(c.validate().unwrap_err().to_string().contains("gym.obs_dim"));
        let unknown = RunConfig::default().env_shape(|_| Err::<EnvShape, _>("unknown environment 'x'")).unwrap_err().to_string();
        assert!(unknown.contains("run.env") && unknown.contains("unknown environment"), "{unknown}");
    }

    #[test]
    fn a_warm_up_as_long_as_the_run_is_refused_with_both_fields_named() {
        let mut c = RunConfig::default();
        c.run.steps = 3000;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("run.warmup") && e.contains("10000 with run.steps = 3000") && e.contains("below run.steps"), "{e}");
        c.run.warmup = 2999;
        c.validate().unwrap();
        (c.run.warmup, c.run.algo) = (10_000, Algo::A2c);
        c.validate().expect("the on-policy methods have no warm-up");
    }

    #[test]
    fn toml_round_trip() {
        let mut c = RunConfig::default();
        c.run.actors = ActorCount::Fixed(3);
        c.run.seed = 7;
        c.actor.noise = NoiseKind::Ou;
        let back = RunConfig::from_toml(&c.to_toml(), "x").unwrap();
        assert_eq!(back, c);
        let auto = RunConfig::from_toml("[run]\nactors = \"auto\"\n", "x").unwrap();
        assert_eq!(auto.run.actors, ActorCount::Auto);
    }

    #[test]
    fn out_of_range_values_name_the_field() {
        let mut c = RunConfig::default();
        c.learner.actor_lr = -1e-3;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("learner.actor_lr") && e.contains("> 0"), "{e}");
        let mut c = RunConfig::default();
        c.run.actors = ActorCount::Fixed(0);
        assert!(c.validate().unwrap_err().to_string().contains("run.actors"));
        let mut c = RunConfig::default();
        c.learner.gamma = 1.5;
        assert!(c.validate().unwrap_err().to_string().contains("learner.gamma"));
        let mut c = RunConfig::default();
        c.learner.batch_size = 60_000;
        assert!(c.validate().unwrap_err().to_string().contains("learner.batch_size"));
        let mut c = RunConfig::default();
        c.run.lockstep = true;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("run.lockstep") && e.contains("actors = auto") && e.contains("actors = 1"), "{e}");
        c.run.actors = ActorCount::Fixed(1);
        c.validate().unwrap();
        c.run.algo = Algo::Ppo;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("run.lockstep") && e.contains("algo = ppo") && e.contains("synchronous"), "{e}");
    }

    #[test]
    fn unknown_fields_and_wrong_types_are_refused_with_the_field_named() {
        let e = RunConfig::from_toml("[learner]\nlearning_rate = 0.1\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("learning_rate") && e.contains("cfg.toml"), "{e}");
        let e = RunConfig::from_toml("[learner]\ngamma = \"high\"\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("gamma"), "{e}");
        let e = RunConfig::from_toml("[run]\nalgo = \"ppo9\"\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("ddpg-cos"), "{e}");
        let e = RunConfig::from_toml("[run]\nactors = \"many\"\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("auto"), "{e}");
        let e = RunConfig::from_toml("[learner]\ninit = \"xavier\"\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("init") && e.contains("pytorch") && e.contains("kaiming"), "{e}");
        let e = RunConfig::from_toml("[learner]\ncompat_lambda = 0.5\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("compat_lambda"), "the compatible critic's settings are [ddpg]'s: {e}");
    }

    #[test]
    fn actor_count_resolves_to_cores_minus_one() {
        assert_eq!(ActorCount::Auto.resolve(2), 1);
        assert_eq!(ActorCount::Auto.resolve(1), 1);
        assert_eq!(ActorCount::Auto.resolve(8), 7);
        assert_eq!(ActorCount::Fixed(3).resolve(2), 3);
        assert!(ActorCount::parse("x").is_err());
    }
}
