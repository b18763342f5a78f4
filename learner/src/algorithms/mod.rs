//! The training algorithms behind two interfaces over one checkpointed state (the named
//! networks, optimizers and scalars): what the replay learner asks of an off-policy algorithm
//! (an update from sampled batches, the policy the actors run, the critic the probe and the
//! compatibility scores read, and work over the whole replay buffer before updates), what the
//! segment learner asks of an on-policy one (an update over a rollout, the actor-value pair),
//! and the machinery they share.
//!
//! - `ddpg`: DDPG and the paper's variants (compatible critic, Q_max clipping), with passes
//!   written out for speed;
//! - `td3`: twin critics, target policy smoothing, delayed actor and target updates;
//! - `sac`: squashed Gaussian actor, twin critics, automatic entropy temperature;
//! - `d4pg`: categorical critic, N-step returns (assembled by the actors);
//! - `ppo`, `a2c`: the on-policy methods, a Gaussian actor and a value network (`actor_value`)
//!   trained on the current policy's segments (`rollout`: GAE), `gaussian` their densities.
//!
//! Each algorithm's settings are its own (`<algo>/config.rs`), read from the run config's section
//! by `settings`. Several runs of the DDPG family can be updated as one pack (`ddpg::pack`).

pub mod a2c;
pub mod actor_value;
pub mod d4pg;
pub mod ddpg;
pub mod gaussian;
pub mod ppo;
pub mod rollout;
pub mod sac;
pub mod settings;
pub mod td3;
pub mod twin_critics;

use crate::adam::Adam;
use crate::figures::UpdateFigures;
use crate::networks::{ActorNet, CriticNet, Mlp};
use crate::q_max::QMax;
use crate::replay::{Batch, ReplayBuffer};
use anyhow::Result;
use cocrit_protocol::{ActorLayout, RunConfig};
use settings::AlgorithmSettings;
use rand_distr::{Distribution, StandardNormal};
use tch::{Device, Kind, Tensor};

/// The state of an algorithm that a checkpoint keeps, by name: its networks, optimizers and
/// scalars.
pub trait Checkpointed {
    /// Every network by name (checkpoints, the run's final networks); names are file stems.
    fn networks(&self) -> Vec<(&'static str, &Mlp)>;
    fn networks_mut(&mut self) -> Vec<(&'static str, &mut Mlp)>;

    /// Every optimizer by name (checkpoints).
    fn optimizers(&self) -> Vec<(&'static str, &Adam)>;
    fn optimizers_mut(&mut self) -> Vec<(&'static str, &mut Adam)>;

    /// The rest of the algorithm's state by name (checkpoints, train.csv): the compatible
    /// critic's baseline, SAC's log alpha, TD3's count of critic steps.
    fn scalars(&self) -> Vec<(&'static str, f64)>;
    /// Sets one of [`Self::scalars`] (restoring a checkpoint); an unknown name is an error.
    fn set_scalar(&mut self, name: &str, value: f64) -> Result<()>;

    /// One of [`Self::scalars`], None where the algorithm has no such thing.
    fn scalar(&self, name: &str) -> Option<f64> {
        self.scalars().into_iter().find(|(n, _)| *n == name).map(|(_, v)| v)
    }
}

/// What the learner loop needs of an off-policy training algorithm.
pub trait Algorithm: Checkpointed {
    /// One update: a critic step per batch of `critic_batches` (all of one size) and whatever
    /// the algorithm does after them (actor step, temperature, target updates). Random draws
    /// (TD3's smoothing noise, SAC's samples) come from `rng`, the learner's checkpointed
    /// generator, so a resumed run draws what it would have drawn. The figures stay on tensors.
    fn update(&mut self, critic_batches: &[Batch], q_max: &QMax, rng: &mut dyn rand::RngCore) -> UpdateFigures;

    /// Work over the whole replay buffer, run before an update whenever the learner's refresh
    /// schedule (`[ddpg]` `baseline_every`) is due: the compatible critic's baseline. None where
    /// the algorithm has none (the default); else whether to look again at the next update
    /// (nothing could be computed yet) rather than a full interval later.
    fn refresh(&mut self, _replay: &ReplayBuffer) -> Option<bool> {
        None
    }

    /// The actor the actors run; its flat buffer is the weights broadcast.
    fn policy(&self) -> &ActorNet;
    fn policy_mut(&mut self) -> &mut ActorNet;

    /// The critic that the overestimation probe and the compatibility scores read (of twin
    /// critics, the first: TD3's and SAC's papers report Q1).
    fn critic(&self) -> &CriticNet;

    fn device(&self) -> Device {
        self.policy().device()
    }

    /// The algorithm as its own type: what a pack of runs updated together (`crate::pack`)
    /// takes its runs as.
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any;
}

/// What the on-policy learner loop needs of A2C and PPO: an update over one iteration's
/// rollout, and the actor-value pair (the actors' policy, the probe's value network, and what
/// a checkpoint keeps).
pub trait OnPolicy {
    /// One iteration's update on `rollout`; minibatch shuffles draw from `rng`.
    fn update(&mut self, rollout: &rollout::Rollout, rng: &mut dyn rand::RngCore) -> actor_value::OnPolicyFigures;
    fn nets(&self) -> &actor_value::ActorValue;
    fn nets_mut(&mut self) -> &mut actor_value::ActorValue;
}

/// The on-policy algorithm `config.run.algo` names (A2C or PPO), freshly initialized.
pub fn build_on_policy(device: Device, layout: ActorLayout, config: &RunConfig) -> Result<Box<dyn OnPolicy>> {
    let algo = config.run.algo;
    anyhow::ensure!(layout.head == algo.policy_head(), "{algo} runs a {:?} policy, not {:?}", algo.policy_head(), layout.head);
    Ok(match AlgorithmSettings::of(config)? {
        AlgorithmSettings::A2c(settings) => Box::new(a2c::A2c::new(device, layout, &config.learner, &settings)),
        AlgorithmSettings::Ppo(settings) => Box::new(ppo::Ppo::new(device, layout, &config.learner, &settings)),
        _ => anyhow::bail!("{algo} is an off-policy algorithm: the replay learner runs it"),
    })
}

/// The off-policy algorithm `config.run.algo` names, its networks freshly initialized (from
/// tch's generator: seed it first) for the actor `layout`.
pub fn build(device: Device, layout: ActorLayout, config: &RunConfig) -> Result<Box<dyn Algorithm>> {
    let algo = config.run.algo;
    anyhow::ensure!(layout.head == algo.policy_head(), "{algo} runs a {:?} policy, not {:?}", algo.policy_head(), layout.head);
    Ok(match AlgorithmSettings::of(config)? {
        AlgorithmSettings::Ddpg(settings) => Box::new(ddpg::Ddpg::new(device, layout, &config.learner, &settings, algo)?),
        AlgorithmSettings::Td3(settings) => Box::new(td3::Td3::new(device, layout, &config.learner, &settings)),
        AlgorithmSettings::Sac(settings) => Box::new(sac::Sac::new(device, layout, &config.learner, &settings)),
        AlgorithmSettings::D4pg(settings) => Box::new(d4pg::D4pg::new(device, layout, &config.learner, &settings)),
        AlgorithmSettings::A2c(_) | AlgorithmSettings::Ppo(_) => anyhow::bail!("{algo} is an on-policy algorithm: the segment learner runs it"),
    })
}

/// A [rows, cols] tensor of standard normal draws from `rng` (on the host, then to `device`).
pub fn standard_normal(rng: &mut dyn rand::RngCore, rows: i64, cols: i64, device: Device) -> Tensor {
    let draws: Vec<f32> = (0..rows * cols).map(|_| StandardNormal.sample(&mut *rng)).collect();
    Tensor::from_slice(&draws).view([rows, cols]).to_device(device)
}

/// mean (prediction - target)^2.
pub fn mse(prediction: &Tensor, target: &Tensor) -> Tensor {
    (prediction - target).square().mean(Kind::Float)
}

/// One Adam step on `net` along the gradients of `loss` (autograd).
pub fn descend(net: &mut Mlp, opt: &mut Adam, loss: &Tensor) {
    net.flat.compute_gradients(loss);
    opt.step(&mut net.flat);
}

#[cfg(test)]
pub(crate) mod testing {
    //! Hand-made replay buffers for the algorithms' tests, and the checks of their packs'.
    use super::Checkpointed;
    use crate::figures::UpdateFigures;
    use crate::replay::ReplayBuffer;
    use cocrit_protocol::messages::TransitionRow;
    use tch::{Device, Kind, Tensor};

    /// Gives `copy` the values of every network of `original` (tch's generator is shared with
    /// the tests running beside, so seeding it twice need not give the same draws).
    pub fn copy_networks(copy: &mut impl Checkpointed, original: &impl Checkpointed) {
        for (mine, theirs) in copy.networks_mut().into_iter().zip(original.networks()) {
            tch::no_grad(|| mine.1.flat.copy_from(&theirs.1.flat));
        }
    }

    /// A packed run's losses and mean Q against the run's own update's, to 1e-5 of their scale.
    pub fn assert_figures_close(case: &str, packed: &UpdateFigures, alone: &UpdateFigures) {
        for (what, a, b) in [("critic loss", &packed.critic_loss, &alone.critic_loss), ("actor loss", &packed.actor_loss, &alone.actor_loss), ("mean Q", &packed.mean_q, &alone.mean_q)] {
            let (a, b) = (a.double_value(&[]), b.double_value(&[]));
            assert!((a - b).abs() <= 1e-5 * b.abs().max(1e-3), "{case}: {what} {a} against {b}");
        }
    }

    /// Every network of a packed run against the run alone's, to 1e-5 of its largest value.
    pub fn assert_networks_close(case: &str, packed: &impl Checkpointed, alone: &impl Checkpointed) {
        for ((name, a), (_, b)) in packed.networks().into_iter().zip(alone.networks()) {
            let scale = b.flat.values().abs().max().double_value(&[]);
            let diff = (a.flat.values() - b.flat.values()).abs().max().double_value(&[]);
            assert!(diff <= 1e-5 * scale, "{case}: {name} differs by {diff} against a scale of {scale}");
        }
    }

    /// `n` rows of uniform observations, actions in [-1, 1], rewards in [0, 10], every seventh
    /// terminated, every third from the warm-up.
    pub fn random_buffer(n: usize, obs_dim: usize, act_dim: usize, seed: i64) -> ReplayBuffer {
        tch::manual_seed(seed);
        let width = 2 * obs_dim + act_dim + 1;
        let data = Vec::<f32>::try_from(Tensor::rand([n as i64, width as i64], (Kind::Float, Device::Cpu)).flatten(0, -1)).unwrap();
        let mut buf = ReplayBuffer::new(n, obs_dim, act_dim);
        let mut row = Vec::new();
        for (i, x) in data.chunks_exact(width).enumerate() {
            row.clear();
            let action: Vec<f32> = x[obs_dim..obs_dim + act_dim].iter().map(|v| 2.0 * v - 1.0).collect();
            TransitionRow { obs: &x[..obs_dim], action: &action, reward: 10.0 * x[obs_dim + act_dim], next_obs: &x[obs_dim + act_dim + 1..], terminated: i % 7 == 0, from_warmup: i % 3 == 0, steps: 1 }
                .append_to(&mut row);
            buf.push_row(&row);
        }
        buf
    }
}
