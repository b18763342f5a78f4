//! The run configuration: one serde struct per process role, every field documented with its
//! default (the paper's value where the paper gives one, see `../shared/PAPER.md`).
//!
//! A config file is TOML with the sections `[run]`, `[learner]` and `[actor]` (and `[gym]`,
//! which the launcher writes for a Gymnasium env); unknown
//! fields, wrong types and out-of-range values are refused with the field named.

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
    /// Twin delayed DDPG (Fujimoto et al. 2018), settings in `[td3]`.
    Td3,
    /// Soft actor-critic with automatic entropy temperature (Haarnoja et al. 2018), settings
    /// in `[sac]`.
    Sac,
    /// Distributed distributional DDPG (Barth-Maron et al. 2018): a categorical critic and
    /// N-step returns, settings in `[d4pg]`.
    D4pg,
    /// Advantage actor-critic (Mnih et al. 2016), synchronous: a Gaussian policy and a value
    /// network trained on the actors' newest segments, settings in `[a2c]`.
    A2c,
    /// Proximal policy optimization (Schulman et al. 2017), clipped objective, settings in
    /// `[ppo]`.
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
    /// Algorithm: `ddpg`, `ddpg-c`, `ddpg-os`, `ddpg-cos` (the paper's), `td3`, `sac` or `d4pg`
    /// (Table I's off-policy baselines, settings in `[td3]`, `[sac]`, `[d4pg]`). Default
    /// `ddpg-cos`.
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
    /// second thread made updates 14-18x slower (README, "Learner throughput").
    pub threads: usize,
    /// Where the networks, optimizer state and minibatches live: `cpu` (default), `cuda` (an
    /// error without a GPU) or `auto` (CUDA when there is a GPU, else the CPU).
    pub device: LearnerDevice,
    /// Critic steps per update, each on its own minibatch, before the one actor step
    /// (Fig. 4 of the paper varies it). Default 1.
    pub critic_steps_per_update: usize,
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
    /// Compute the CKA and NBS compatibility scores of actor and critic at every evaluation
    /// (compat.csv). Default true.
    pub compat_scores: bool,
    /// Count-sketch buckets M of the compatibility kernels (the paper: 256).
    pub compat_buckets: usize,
    /// Replay samples the scores use; 0 = the whole buffer (default).
    pub compat_samples: usize,
    /// Env steps between checkpoints (one is also written at the end). Default 1e5.
    pub checkpoint_every: u64,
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
            compat_lambda: 0.7,
            baseline_every: 3_000,
            energy_reduction: EnergyReduction::Elementwise,
            warmup_rows_in_baseline: false,
            compat_scores: true,
            compat_buckets: 256,
            compat_samples: 0,
            checkpoint_every: 100_000,
        }
    }
}

/// TD3's own settings (Fujimoto et al. 2018, Section 5 and Appendix; the paper's Table I
/// runs it with the shared settings of `[learner]`: network, batch, gamma, tau, learning rates).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Td3Section {
    /// Standard deviation of the target policy smoothing noise, in action units. Default 0.2.
    pub policy_noise: f64,
    /// The smoothing noise is clipped to +-this. Default 0.5.
    pub noise_clip: f64,
    /// Critic updates per actor and target update. Default 2.
    pub policy_delay: u64,
}

impl Default for Td3Section {
    fn default() -> Self {
        Self { policy_noise: 0.2, noise_clip: 0.5, policy_delay: 2 }
    }
}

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

/// SAC's own settings (Haarnoja et al. 2018b, "Soft Actor-Critic Algorithms and
/// Applications": automatic temperature; the shared settings come from `[learner]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacSection {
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

impl Default for SacSection {
    fn default() -> Self {
        Self { target_entropy: EntropyTarget::Auto, initial_alpha: 1.0, alpha_lr: 3e-4, log_std_min: -20.0, log_std_max: 2.0 }
    }
}

impl SacSection {
    /// The target entropy for actions of `act_dim` dimensions.
    pub fn target_entropy_for(&self, act_dim: usize) -> f64 {
        match self.target_entropy {
            EntropyTarget::Auto => -(act_dim as f64),
            EntropyTarget::Nats(h) => h,
        }
    }
}

/// D4PG's own settings (Barth-Maron et al. 2018: 51 atoms, N = 5; the exploration is
/// `[actor]`'s Gaussian noise, the rest the shared `[learner]` settings).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct D4pgSection {
    /// Env steps each transition row spans (the actors' N-step adder). Default 5.
    pub n_step: u32,
    /// Atoms of the categorical critic, evenly spaced on [v_min, v_max]. Default 51.
    pub atoms: usize,
    /// The support's bounds: returns beyond them count as at them. Set them per env to cover
    /// its discounted returns (rewards / (1 - gamma) at most: 20 per unit of reward at gamma
    /// 0.95). Default -100 and 100 (our envs' discounted returns at gamma 0.95 stay within
    /// them; the paper's suite used -150 and 150).
    pub v_min: f64,
    pub v_max: f64,
}

impl Default for D4pgSection {
    fn default() -> Self {
        Self { n_step: 5, atoms: 51, v_min: -100.0, v_max: 100.0 }
    }
}

/// PPO's own settings (Schulman et al. 2017; the paper's clip 0.2, GAE lambda 0.95 and
/// trajectory length, SB3's defaults where it is silent; gamma and the network sizes come from
/// `[learner]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoSection {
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

impl Default for PpoSection {
    fn default() -> Self {
        Self { segment_steps: 2048, epochs: 10, minibatch_size: 64, clip_range: 0.2, gae_lambda: 0.95, normalize_advantages: true, entropy_coef: 0.0, value_coef: 0.5, max_grad_norm: 0.5, learning_rate: 3e-4, initial_log_std: 0.0, max_policy_lag: 0 }
    }
}

/// A2C's own settings (Mnih et al. 2016, synchronous; the paper's entropy beta 1e-3, SB3's
/// defaults where it is silent; gamma and the network sizes come from `[learner]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct A2cSection {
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

impl Default for A2cSection {
    fn default() -> Self {
        Self { segment_steps: 5, gae_lambda: 0.95, normalize_advantages: false, entropy_coef: 1e-3, value_coef: 0.5, max_grad_norm: 0.5, learning_rate: 7e-4, initial_log_std: 0.0, max_policy_lag: 0 }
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

/// The whole run configuration, as written to `config.toml` in the run dir.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    pub run: RunSection,
    pub learner: LearnerSection,
    pub actor: ActorSection,
    pub td3: Td3Section,
    pub sac: SacSection,
    pub d4pg: D4pgSection,
    pub ppo: PpoSection,
    pub a2c: A2cSection,
    /// Present when the run's env is a Gymnasium env stepped by Python actors.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gym: Option<GymSection>,
}

impl RunConfig {
    /// Parses TOML text; `origin` names the file in error messages.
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

    /// Env steps each transition row spans: `[d4pg]`'s N for D4PG, else 1.
    pub fn n_step(&self) -> usize {
        if self.run.algo == Algo::D4pg { self.d4pg.n_step as usize } else { 1 }
    }

    /// The on-policy algorithm's segment length and allowed policy lag (`[a2c]`'s or `[ppo]`'s);
    /// None for the off-policy algorithms.
    pub fn on_policy_segments(&self) -> Option<(usize, u64)> {
        match self.run.algo {
            Algo::A2c => Some((self.a2c.segment_steps, self.a2c.max_policy_lag)),
            Algo::Ppo => Some((self.ppo.segment_steps, self.ppo.max_policy_lag)),
            _ => None,
        }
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
        check("learner.compat_lambda", l.compat_lambda, (0.0..=1.0).contains(&l.compat_lambda), "a number in [0, 1]")?;
        check("learner.baseline_every", l.baseline_every as f64, l.baseline_every > 0, "an integer > 0")?;
        check("learner.checkpoint_every", l.checkpoint_every as f64, l.checkpoint_every > 0, "an integer > 0")?;
        check("learner.compat_buckets", l.compat_buckets as f64, (2..=4096).contains(&l.compat_buckets), "an integer in 2..=4096")?;
        check("actor.noise_sigma", a.noise_sigma, a.noise_sigma >= 0.0 && a.noise_sigma.is_finite(), "a finite number >= 0")?;
        check("actor.ou_theta", a.ou_theta, a.ou_theta >= 0.0 && a.ou_theta <= 1.0, "a number in [0, 1]")?;
        check("actor.ou_sigma", a.ou_sigma, a.ou_sigma >= 0.0 && a.ou_sigma.is_finite(), "a finite number >= 0")?;
        check("actor.batch_rows", a.batch_rows as f64, (1..=4096).contains(&a.batch_rows), "an integer in 1..=4096")?;
        let t = &self.td3;
        check("td3.policy_noise", t.policy_noise, t.policy_noise >= 0.0 && t.policy_noise.is_finite(), "a finite number >= 0")?;
        check("td3.noise_clip", t.noise_clip, t.noise_clip >= 0.0 && t.noise_clip.is_finite(), "a finite number >= 0")?;
        check("td3.policy_delay", t.policy_delay as f64, (1..=1000).contains(&t.policy_delay), "an integer in 1..=1000")?;
        let d = &self.d4pg;
        check("d4pg.n_step", d.n_step as f64, (1..=crate::messages::TransitionRow::MAX_STEPS).contains(&d.n_step), "an integer in 1..=100")?;
        check("d4pg.atoms", d.atoms as f64, (2..=1001).contains(&d.atoms), "an integer in 2..=1001")?;
        check("d4pg.v_min", d.v_min, d.v_min.is_finite() && d.v_min < d.v_max, "a finite number below d4pg.v_max")?;
        check("d4pg.v_max", d.v_max, d.v_max.is_finite(), "a finite number")?;
        let p = &self.ppo;
        check("ppo.segment_steps", p.segment_steps as f64, (1..=1_000_000).contains(&p.segment_steps), "an integer in 1..=1000000")?;
        check("ppo.epochs", p.epochs as f64, (1..=1000).contains(&p.epochs), "an integer in 1..=1000")?;
        check("ppo.minibatch_size", p.minibatch_size as f64, (1..=1_000_000).contains(&p.minibatch_size), "an integer in 1..=1000000")?;
        check("ppo.clip_range", p.clip_range, p.clip_range > 0.0 && p.clip_range <= 1.0, "a number in (0, 1]")?;
        check("ppo.gae_lambda", p.gae_lambda, (0.0..=1.0).contains(&p.gae_lambda), "a number in [0, 1]")?;
        check("ppo.entropy_coef", p.entropy_coef, p.entropy_coef >= 0.0 && p.entropy_coef.is_finite(), "a finite number >= 0")?;
        check("ppo.value_coef", p.value_coef, p.value_coef >= 0.0 && p.value_coef.is_finite(), "a finite number >= 0")?;
        check("ppo.max_grad_norm", p.max_grad_norm, p.max_grad_norm > 0.0, "a number > 0 (inf: no clipping)")?;
        check("ppo.learning_rate", p.learning_rate, p.learning_rate > 0.0 && p.learning_rate.is_finite(), "a finite number > 0")?;
        check("ppo.initial_log_std", p.initial_log_std, p.initial_log_std.abs() <= 10.0, "a number in [-10, 10]")?;
        let c = &self.a2c;
        check("a2c.segment_steps", c.segment_steps as f64, (1..=1_000_000).contains(&c.segment_steps), "an integer in 1..=1000000")?;
        check("a2c.gae_lambda", c.gae_lambda, (0.0..=1.0).contains(&c.gae_lambda), "a number in [0, 1]")?;
        check("a2c.entropy_coef", c.entropy_coef, c.entropy_coef >= 0.0 && c.entropy_coef.is_finite(), "a finite number >= 0")?;
        check("a2c.value_coef", c.value_coef, c.value_coef >= 0.0 && c.value_coef.is_finite(), "a finite number >= 0")?;
        check("a2c.max_grad_norm", c.max_grad_norm, c.max_grad_norm > 0.0, "a number > 0 (inf: no clipping)")?;
        check("a2c.learning_rate", c.learning_rate, c.learning_rate > 0.0 && c.learning_rate.is_finite(), "a finite number > 0")?;
        check("a2c.initial_log_std", c.initial_log_std, c.initial_log_std.abs() <= 10.0, "a number in [-10, 10]")?;
        let s = &self.sac;
        if let EntropyTarget::Nats(h) = s.target_entropy {
            check("sac.target_entropy", h, h.is_finite(), "\"auto\" or a finite number")?;
        }
        check("sac.initial_alpha", s.initial_alpha, s.initial_alpha > 0.0 && s.initial_alpha.is_finite(), "a finite number > 0")?;
        check("sac.alpha_lr", s.alpha_lr, s.alpha_lr >= 0.0 && s.alpha_lr.is_finite(), "a finite number >= 0 (0 keeps alpha fixed)")?;
        check("sac.log_std_min", s.log_std_min, s.log_std_min.is_finite() && s.log_std_min < s.log_std_max, "a finite number below sac.log_std_max")?;
        check("sac.log_std_max", s.log_std_max, s.log_std_max.is_finite() && s.log_std_max <= 10.0, "a finite number <= 10")?;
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

fn check(field: &'static str, value: f64, ok: bool, allowed: &'static str) -> Result<(), ConfigError> {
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
        assert_eq!((c.learner.energy_reduction, c.learner.warmup_rows_in_baseline), (EnergyReduction::Elementwise, false));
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
        assert_eq!(Algo::ALL.iter().filter(|a| a.policy_head() == crate::layout::PolicyHead::SquashedGaussian).collect::<Vec<_>>(), [&Algo::Sac]);
        let gaussian: Vec<_> = Algo::ALL.into_iter().filter(|a| a.policy_head() == crate::layout::PolicyHead::Gaussian).collect();
        assert_eq!(gaussian, [Algo::A2c, Algo::Ppo]);
        assert_eq!(Algo::ALL.into_iter().filter(|a| a.on_policy()).collect::<Vec<_>>(), gaussian);
        assert!(Algo::OFF_POLICY.iter().all(|a| !a.on_policy()) && Algo::OFF_POLICY.len() + 2 == Algo::ALL.len());
    }

    #[test]
    fn the_algorithms_sections_parse_with_their_defaults_and_refuse_what_is_not_allowed() {
        let c = RunConfig::default();
        assert_eq!((c.td3.policy_noise, c.td3.noise_clip, c.td3.policy_delay), (0.2, 0.5, 2));
        assert_eq!((c.sac.target_entropy, c.sac.initial_alpha, c.sac.log_std_min, c.sac.log_std_max), (EntropyTarget::Auto, 1.0, -20.0, 2.0));
        assert_eq!(c.sac.target_entropy_for(6), -6.0);
        let c = RunConfig::from_toml("[sac]\ntarget_entropy = -1.5\n[td3]\npolicy_delay = 3\n", "x").unwrap();
        assert_eq!((c.sac.target_entropy_for(6), c.td3.policy_delay), (-1.5, 3));
        assert_eq!(RunConfig::from_toml(&c.to_toml(), "x").unwrap(), c, "the sections survive config.toml");
        assert_eq!(RunConfig::from_toml("[sac]\ntarget_entropy = \"auto\"\n", "x").unwrap().sac.target_entropy, EntropyTarget::Auto);
        let e = RunConfig::from_toml("[td3]\ndelay = 2\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("delay") && e.contains("policy_delay"), "{e}");
        let e = RunConfig::from_toml("[sac]\ntarget_entropy = \"high\"\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("target_entropy"), "{e}");
        assert_eq!((c.d4pg.n_step, c.d4pg.atoms, c.d4pg.v_min, c.d4pg.v_max), (5, 51, -100.0, 100.0));
        let mut c = RunConfig::default();
        assert_eq!(c.n_step(), 1, "only D4PG's rows span several steps");
        c.run.algo = Algo::D4pg;
        assert_eq!(c.n_step(), 5);
        c.d4pg.v_min = 100.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("d4pg.v_min") && e.contains("below d4pg.v_max"), "{e}");
        c.d4pg.v_min = -1.0;
        c.d4pg.n_step = 0;
        assert!(c.validate().unwrap_err().to_string().contains("d4pg.n_step"));
        let mut c = RunConfig::default();
        c.td3.policy_delay = 0;
        assert!(c.validate().unwrap_err().to_string().contains("td3.policy_delay"));
        let mut c = RunConfig::default();
        c.sac.log_std_min = 3.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("sac.log_std_min") && e.contains("below sac.log_std_max"), "{e}");
    }

    #[test]
    fn the_on_policy_sections_parse_with_their_defaults_and_refuse_what_is_not_allowed() {
        let c = RunConfig::default();
        let p = &c.ppo;
        assert_eq!((p.segment_steps, p.epochs, p.minibatch_size, p.clip_range, p.gae_lambda, p.max_policy_lag), (2048, 10, 64, 0.2, 0.95, 0));
        assert_eq!((p.entropy_coef, p.value_coef, p.max_grad_norm, p.learning_rate, p.normalize_advantages), (0.0, 0.5, 0.5, 3e-4, true));
        let a = &c.a2c;
        assert_eq!((a.segment_steps, a.entropy_coef, a.gae_lambda, a.max_grad_norm, a.normalize_advantages), (5, 1e-3, 0.95, 0.5, false));
        let c = RunConfig::from_toml("[ppo]
segment_steps = 512
epochs = 4
[a2c]
entropy_coef = 0.01
", "x").unwrap();
        assert_eq!((c.ppo.segment_steps, c.ppo.epochs, c.a2c.entropy_coef), (512, 4, 0.01));
        assert_eq!(RunConfig::from_toml(&c.to_toml(), "x").unwrap(), c, "the sections survive config.toml");
        let e = RunConfig::from_toml("[ppo]
clip = 0.1
", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("clip") && e.contains("clip_range"), "{e}");
        for (toml, field) in [("[ppo]
clip_range = 0.0
", "ppo.clip_range"), ("[ppo]
minibatch_size = 0
", "ppo.minibatch_size"), ("[a2c]
gae_lambda = 1.5
", "a2c.gae_lambda"), ("[a2c]
segment_steps = 0
", "a2c.segment_steps")] {
            let e = RunConfig::from_toml(toml, "x").unwrap().validate().unwrap_err().to_string();
            assert!(e.contains(field), "{toml}: {e}");
        }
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
        c.learner.compat_lambda = 1.2;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("learner.compat_lambda") && e.contains("[0, 1]"), "{e}");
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
        c.run.lockstep = false;
        assert_eq!(c.on_policy_segments(), Some((2048, 0)));
        c.run.algo = Algo::A2c;
        assert_eq!(c.on_policy_segments(), Some((5, 0)));
        c.run.algo = Algo::Td3;
        assert_eq!(c.on_policy_segments(), None);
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
        let e = RunConfig::from_toml("[learner]\nenergy_reduction = \"max\"\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("energy_reduction") && e.contains("elementwise"), "{e}");
        let e = RunConfig::from_toml("[learner]\ninit = \"xavier\"\n", "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("init") && e.contains("pytorch") && e.contains("kaiming"), "{e}");
        let c = RunConfig::from_toml("[learner]\nenergy_reduction = \"elementwise\"\nwarmup_rows_in_baseline = true\n", "x").unwrap();
        assert_eq!((c.learner.energy_reduction, c.learner.warmup_rows_in_baseline), (EnergyReduction::Elementwise, true));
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
