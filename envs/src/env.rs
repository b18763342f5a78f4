//! The [`Env`] trait every environment implements, and its error and step types.
//!
//! Semantics follow Gymnasium: `terminated` means the MDP reached a terminal state (no
//! bootstrapping), `truncated` means the episode was cut by the time limit (bootstrap through).

/// Static description of an environment: what a learner needs to size its networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvSpec {
    /// Registry name, e.g. `inverted_pendulum_swingup`.
    pub name: &'static str,
    /// Length of the observation vector.
    pub obs_dim: usize,
    /// Length of the action vector; every action component lies in [-1, 1].
    pub act_dim: usize,
    /// Steps after which an episode is truncated (1000 for every PyBullet env of the paper).
    pub max_episode_steps: usize,
}

impl EnvSpec {
    /// Checks an observation buffer's length.
    pub fn check_obs(&self, obs: &[f32]) -> Result<(), EnvError> {
        if obs.len() == self.obs_dim {
            Ok(())
        } else {
            Err(EnvError::ObsSize { env: self.name, got: obs.len(), expected: self.obs_dim })
        }
    }

    /// The checks every `step` makes before it touches the state: action and observation
    /// sizes, an episode still running, every action component finite. `steps_taken` counts
    /// the episode's steps so far; errors name the step about to be taken (from 1).
    pub fn check_step(&self, action: &[f32], obs: &[f32], episode_over: bool, steps_taken: usize) -> Result<(), EnvError> {
        if action.len() != self.act_dim {
            return Err(EnvError::ActionSize { env: self.name, got: action.len(), expected: self.act_dim });
        }
        self.check_obs(obs)?;
        if episode_over {
            return Err(EnvError::EpisodeOver { env: self.name });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction { env: self.name, index, value, step: steps_taken + 1 });
        }
        Ok(())
    }
}

/// What one step produced besides the next observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    pub reward: f32,
    /// The episode reached a terminal state: do not bootstrap.
    pub terminated: bool,
    /// The time limit cut the episode: bootstrap through it.
    pub truncated: bool,
}

/// Errors an environment reports instead of corrupting its state.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    #[error("unknown environment '{name}'; valid names: {valid}")]
    UnknownEnv { name: String, valid: String },
    #[error("{env}: action has {got} components, expected {expected}")]
    ActionSize { env: &'static str, got: usize, expected: usize },
    #[error("{env}: non-finite action component {index} = {value} at step {step}")]
    NonFiniteAction { env: &'static str, index: usize, value: f32, step: usize },
    #[error("{env}: observation buffer has {got} slots, expected {expected}")]
    ObsSize { env: &'static str, got: usize, expected: usize },
    #[error("{env}: {got} joint positions given, the robot has {expected} actuated joints")]
    JointCount { env: &'static str, got: usize, expected: usize },
    #[error("{env}: non-finite joint position {index} = {value}")]
    NonFiniteJointPosition { env: &'static str, index: usize, value: f32 },
    #[error("{env}: step called after the episode ended; call reset first")]
    EpisodeOver { env: &'static str },
}

/// A Gymnasium-style environment that writes observations into caller-owned buffers, so the
/// actor's step loop allocates nothing.
pub trait Env: Send {
    /// Dimensions and time limit.
    fn spec(&self) -> EnvSpec;

    /// Starts a new episode; the same seed always gives the same initial state.
    /// Writes the first observation into `obs` (length `spec().obs_dim`).
    fn reset(&mut self, seed: u64, obs: &mut [f32]) -> Result<(), EnvError>;

    /// Applies `action` (components clipped to [-1, 1]; NaN or infinite is an error), advances
    /// the simulation one env step and writes the next observation into `obs`.
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError>;

    /// The last step's reward split into its named terms, which sum to its reward (in this
    /// order, in f32). Empty before the first step of an episode. Envs whose reward is a single
    /// term keep the default, which names none.
    fn reward_components(&self) -> &[(&'static str, f32)] {
        &[]
    }

    /// True if the last step ended the episode because the physics blew up (a non-finite state,
    /// or a body far outside the arena) rather than by the task's own termination rule, so an
    /// actor can flag the episode instead of learning from it.
    fn blew_up(&self) -> bool {
        false
    }

    /// The solids of the scene now, in world coordinates, for drawing (`deploy/env.sh render`).
    /// Envs that keep the default draw as nothing.
    fn shapes(&self) -> Vec<crate::Shape> {
        Vec::new()
    }
}
