//! The training actor's loop: step the environment, act, publish transitions and episode
//! summaries, and pick up the newest weights without blocking.
//!
//! Until the first weights arrive the actor takes uniform random actions: that is the
//! warm-up, since the learner sends no weights before its first update. With
//! `actor.random_actions` it acts at random for the whole run (the paper's Fig. 3). A full transition
//! queue at the learner makes `send` wait (the replay ratio's backpressure); the actor keeps
//! its batch until it is delivered, so nothing is dropped while the learner is busy or absent.
//! In a lockstep run (`run.lockstep`) the actor waits after each batch for the learner's
//! acknowledgement, which carries the weights to act with next: the run becomes reproducible.
//!
//! A physics blow-up is no terminal state of the task: the step into it is dropped (not stored,
//! its reward not counted) and the episode ends as truncated, so the last stored transition
//! bootstraps as at a time limit; the summary still flags the blow-up.

use crate::noise::Noise;
use crate::nstep::NStepAdder;
use crate::policy::Policy;
use crate::returns::EpisodeRewards;
use crate::seeds::{actor_rng_seed, training_episode_seed};
use anyhow::{Context, Result};
use cocrit_envs::Env;
use cocrit_protocol::messages::{EpisodeSummary, TransitionHeader, TransitionRow, WeightsHeader};
use cocrit_protocol::services::{self, Ipc, RunServices, SlicePublisher, SliceSubscriber};
use cocrit_protocol::{PolicyHead, RunConfig, RunNamespace};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::SendError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Duration;

/// Identity of one actor process.
#[derive(Debug, Clone, Copy)]
pub struct ActorIdentity {
    pub actor_id: u32,
    /// How many times the launcher has started this actor before (0 at first start).
    pub incarnation: u32,
}

/// What an actor did before it was asked to stop.
#[derive(Debug, Default, Clone, Copy)]
pub struct ActorReport {
    pub env_steps: u64,
    pub episodes: u64,
    pub batches_sent: u64,
    pub weights_loaded: u64,
    pub weights_rejected: u64,
}

/// How long to wait before retrying a send that reached no learner.
const NO_LEARNER_RETRY: Duration = Duration::from_millis(10);

/// Runs the training actor until SIGTERM/SIGINT.
pub fn run(config: &RunConfig, namespace: RunNamespace, id: ActorIdentity) -> Result<ActorReport> {
    let spec = cocrit_envs::spec(&config.run.env)?;
    let (obs_dim, act_dim) = (spec.obs_dim, spec.act_dim);
    let layout = config.actor_layout(obs_dim, act_dim);
    let rows_per_batch = config.actor.batch_rows;
    let width = TransitionRow::width(obs_dim, act_dim);

    let services = RunServices::new(namespace, &format!("actor-{}", id.actor_id))?;
    let transitions = services.transitions()?;
    let tx = services::blocking_slice_publisher(&transitions, rows_per_batch * width)?;
    let episodes = services.episodes()?;
    let episode_tx = services::episode_publisher(&episodes)?;
    let weights_ports = WeightsPorts::open(&services)?;
    let wakeup = services.learner_wakeup()?;
    let notifier = wakeup.notifier_builder().create().map_err(|e| anyhow::anyhow!("learner wake-up notifier: {e:?}"))?;

    let mut env = cocrit_envs::make(&config.run.env)?;
    let mut rng = ChaCha8Rng::seed_from_u64(actor_rng_seed(config.run.seed, id.actor_id, id.incarnation));
    let mut noise = Noise::new(&config.actor, act_dim);
    let acting = config.acting()?;
    let mut policy = Policy::new(layout).with_log_std_range(acting.log_std_min, acting.log_std_max);
    let mut report = ActorReport::default();

    let mut obs = vec![0.0f32; obs_dim];
    let mut next_obs = vec![0.0f32; obs_dim];
    let mut action = vec![0.0f32; act_dim];
    let mut batch: Vec<f32> = Vec::with_capacity(rows_per_batch * width);
    let mut batch_version = u64::MAX;
    let mut batch_epoch = 0u32;
    let mut rewards = EpisodeRewards::default();
    let mut episode_from_warmup = false;

    let mut episode_index = 0u64;
    let mut sequence = 0u32;
    let mut weights_in = WeightsInbox::default();
    env.reset(training_episode_seed(config.run.seed, id.actor_id, id.incarnation, episode_index), &mut obs)?;
    noise.reset();
    let mut adder = NStepAdder::new(acting.n_step as usize, config.learner.gamma);
    tracing::info!(env = spec.name, obs_dim, act_dim, lockstep = config.run.lockstep, n_step = acting.n_step, "actor started");

    'steps: loop {
        weights_in.receive(&weights_ports, &mut policy, &mut report)?;
        let acting = weights_in.have_weights && !config.actor.random_actions;
        if acting {
            match layout.head {
                PolicyHead::Deterministic => {
                    policy.act(&obs, &mut action);
                    noise.perturb(&mut action, &mut rng);
                }
                // SAC explores by its own distribution; `[actor]`'s noise does not apply.
                PolicyHead::SquashedGaussian => policy.sample(&obs, &mut action, &mut rng),
                // Into transition rows the env's input goes: the sample clipped to [-1, 1].
                PolicyHead::Gaussian => {
                    policy.sample_gaussian(&obs, &mut action, &mut rng);
                    action.iter_mut().for_each(|a| *a = a.clamp(-1.0, 1.0));
                }
            }
        } else {
            action.iter_mut().for_each(|a| *a = rng.random_range(-1.0..=1.0));
        }
        let from_warmup = !weights_in.have_weights;
        episode_from_warmup |= from_warmup;
        let recorded = record_step(env.as_mut(), &obs, &action, from_warmup, &mut next_obs, &mut rewards, &mut adder, &mut batch)?;
        report.env_steps += 1;
        let version = if acting { policy.version } else { 0 };
        if recorded.stored && version < batch_version {
            batch_version = version;
            batch_epoch = if weights_in.have_weights { policy.epoch } else { 0 };
        }
        std::mem::swap(&mut obs, &mut next_obs);

        // The summary goes before the batch holding the episode's last step, so a learner
        // has seen every summary of the steps it trains on (lockstep relies on it).
        if let Some(end) = recorded.end {
            let summary = end.summary(&rewards, config.learner.gamma, version, id.actor_id, episode_from_warmup);
            if !send_summary(&episode_tx, summary, &services)? {
                break;
            }
            let _ = notifier.notify();
            report.episodes += 1;
            rewards.clear();
            episode_from_warmup = false;
            episode_index += 1;
            env.reset(training_episode_seed(config.run.seed, id.actor_id, id.incarnation, episode_index), &mut obs)?;
            noise.reset();
        }

        // An episode's end may complete several N-step rows at once: as many batches as are full.
        let batch_len = rows_per_batch * width;
        while batch.len() >= batch_len {
            sequence += 1;
            let header = TransitionHeader {
                policy_version: batch_version,
                learner_epoch: batch_epoch,
                actor_id: id.actor_id,
                rows: rows_per_batch as u32,
                obs_dim: obs_dim as u32,
                act_dim: act_dim as u32,
                sequence,
            };
            if !send_batch(&tx, &header, &batch[..batch_len], &services)? {
                break 'steps;
            }
            let _ = notifier.notify();
            report.batches_sent += 1;
            batch.drain(..batch_len);
            batch_version = u64::MAX;
            if config.run.lockstep && !weights_in.wait_for_ack(sequence, &weights_ports, &mut policy, &mut report, &services)? {
                break 'steps;
            }
        }

        if report.env_steps % 64 == 0 && services.termination_requested() {
            break;
        }
    }
    tracing::info!(?report, "actor stopping");
    Ok(report)
}

/// How a step ended its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeEnd {
    /// A terminal state of the task: its transition is stored as terminal.
    pub terminated: bool,
    /// Cut by the time limit or by a blow-up: the last stored transition bootstraps.
    pub truncated: bool,
    /// The physics blew up (then also `truncated`, never `terminated`).
    pub blew_up: bool,
}

impl EpisodeEnd {
    /// The summary of the episode this ends: its `rewards`, acted by policy `version`.
    pub fn summary(&self, rewards: &EpisodeRewards, gamma: f64, version: u64, actor_id: u32, from_warmup: bool) -> EpisodeSummary {
        EpisodeSummary {
            episode_return: rewards.total(),
            max_discounted_return: rewards.max_return_to_go(gamma),
            policy_version: version,
            actor_id,
            length: rewards.len() as u32,
            terminated: u8::from(self.terminated),
            truncated: u8::from(self.truncated),
            blew_up: u8::from(self.blew_up),
            from_warmup: u8::from(from_warmup),
            _reserved: [0; 4],
        }
    }
}

/// What one env step left behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordedStep {
    /// Whether its transition went into the batch (a step into a blown-up state does not).
    pub stored: bool,
    /// How it ended the episode, if it did.
    pub end: Option<EpisodeEnd>,
}

/// Steps `env` from `obs` with `action` into `next_obs`, and hands the transition (flagged
/// `from_warmup` if the action was the warm-up's) to `adder`, which appends the rows it
/// completes to `batch` (1-step rows at once; N-step ones as they complete), and its reward to
/// `rewards`,
/// unless the physics blew up: the state such a step leads to is
/// neither a terminal state of the task nor one to bootstrap from, so the step is dropped and
/// the episode ends as truncated (the transition before it, already stored, bootstraps).
#[allow(clippy::too_many_arguments)]
pub fn record_step(env: &mut dyn Env, obs: &[f32], action: &[f32], from_warmup: bool, next_obs: &mut [f32], rewards: &mut EpisodeRewards, adder: &mut NStepAdder, batch: &mut Vec<f32>) -> Result<RecordedStep> {
    let step = env.step(action, next_obs)?;
    if env.blew_up() {
        adder.end_truncated(batch);
        return Ok(RecordedStep { stored: false, end: Some(EpisodeEnd { terminated: false, truncated: true, blew_up: true }) });
    }
    rewards.push(step.reward);
    let ended = step.terminated || step.truncated;
    adder.push(obs, action, step.reward, next_obs, from_warmup, ended, step.terminated, batch);
    let end = ended.then_some(EpisodeEnd { terminated: step.terminated, truncated: step.truncated, blew_up: false });
    Ok(RecordedStep { stored: true, end })
}

/// The actor's side of the weights: the subscriber, and the wake-up listener the learner
/// notifies when weights that an actor waits for are out.
pub(crate) struct WeightsPorts {
    rx: SliceSubscriber<WeightsHeader>,
    wakeup: Listener<Ipc>,
}

impl WeightsPorts {
    pub fn open(services: &RunServices) -> Result<Self> {
        let rx = services::slice_subscriber(&services.weights()?)?;
        let wakeup = services.actor_wakeup()?.listener_builder().create().map_err(|e| anyhow::anyhow!("actor wake-up listener: {e:?}"))?;
        Ok(Self { rx, wakeup })
    }
}

/// What the actor has taken from the weights service: whether it holds trained weights, the
/// newest learner epoch it has heard from, and the newest lockstep acknowledgement.
#[derive(Debug, Default)]
pub(crate) struct WeightsInbox {
    pub have_weights: bool,
    pub newest_epoch: u32,
    acked_sequence: u32,
}

impl WeightsInbox {
    /// Takes every queued weights sample: weights from a learner epoch older than one already
    /// heard from are rejected (a replaced learner's weights are never acted with again), and
    /// version 0 is only an acknowledgement (no update yet: keep acting at random).
    pub fn receive(&mut self, ports: &WeightsPorts, policy: &mut Policy, report: &mut ActorReport) -> Result<()> {
        while let Some(sample) = ports.rx.receive().context("receiving weights")? {
            let header = *sample.user_header();
            if header.learner_epoch < self.newest_epoch {
                report.weights_rejected += 1;
                continue;
            }
            if header.version == 0 {
                // A learner restarted before its first update has no weights to act with: the
                // older epoch's weights are not acted with again either.
                self.have_weights &= header.learner_epoch == self.newest_epoch;
                self.newest_epoch = header.learner_epoch;
                self.acked_sequence = header.acked_sequence;
                continue;
            }
            match policy.load(&header, sample.payload()) {
                Ok(()) => {
                    self.have_weights = true;
                    self.newest_epoch = header.learner_epoch;
                    self.acked_sequence = header.acked_sequence;
                    report.weights_loaded += 1;
                }
                Err(e) => {
                    report.weights_rejected += 1;
                    tracing::warn!(error = %e, "rejected weights");
                }
            }
        }
        Ok(())
    }

    /// Lockstep: waits until the learner has acknowledged batch `sequence` (stored it and done
    /// its updates), loading the weights that come with the acknowledgement. A restarted
    /// learner acknowledges everything before it, so a lost batch never blocks the actor.
    /// Returns false if termination was requested first.
    fn wait_for_ack(&mut self, sequence: u32, ports: &WeightsPorts, policy: &mut Policy, report: &mut ActorReport, services: &RunServices) -> Result<bool> {
        self.wait_until(|inbox, _| inbox.acked_sequence >= sequence, ports, policy, report, services)
    }

    /// Takes weights until `ready` holds; returns false if termination was requested first.
    /// Between looks it sleeps on the wake-up listener, which the learner notifies when the
    /// weights are out, for at most [`poll_interval`] (a host's gateway publishes weights
    /// without notifying, and termination is only seen by looking). Looking every 50 us
    /// instead, a lockstep actor took a quarter of the updates of a learner on the same core
    /// (`cocrit-bench-updates` beside a 50 us sleeper on its core: ~110 against ~150 updates/s).
    pub(crate) fn wait_until(
        &mut self,
        ready: impl Fn(&Self, &Policy) -> bool,
        ports: &WeightsPorts,
        policy: &mut Policy,
        report: &mut ActorReport,
        services: &RunServices,
    ) -> Result<bool> {
        let mut attempt = 0u32;
        loop {
            self.receive(ports, policy, report)?;
            if ready(self, policy) {
                return Ok(true);
            }
            if services.termination_requested() {
                return Ok(false);
            }
            ports.wakeup.timed_wait(|_| {}, poll_interval(attempt)).map_err(|e| anyhow::anyhow!("waiting for weights: {e:?}"))?;
            attempt = attempt.saturating_add(1);
        }
    }
}

/// How long a waiting actor sleeps at most before it looks for weights again the `attempt`-th
/// time, unless woken: 50 us, doubling, at most 1 ms.
fn poll_interval(attempt: u32) -> Duration {
    const FIRST: Duration = Duration::from_micros(50);
    const LONGEST: Duration = Duration::from_millis(1);
    FIRST.saturating_mul(1u32.checked_shl(attempt).unwrap_or(u32::MAX)).min(LONGEST)
}

/// Sends one batch (or segment), retrying while the learner's queue is full or no learner is
/// connected. Returns false if termination was requested before it was delivered.
pub(crate) fn send_batch<H: Copy + std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default>(tx: &SlicePublisher<H>, header: &H, rows: &[f32], services: &RunServices) -> Result<bool> {
    loop {
        if services.termination_requested() {
            return Ok(false);
        }
        let mut sample = tx.loan_slice_uninit(rows.len()).context("loaning a transition sample")?;
        *sample.user_header_mut() = *header;
        let sample = sample.write_from_slice(rows);
        if delivered(sample.send())? {
            return Ok(true);
        }
    }
}

/// Sends one episode summary with the same retry rules as [`send_batch`].
pub(crate) fn send_summary(tx: &Publisher<Ipc, EpisodeSummary, ()>, summary: EpisodeSummary, services: &RunServices) -> Result<bool> {
    loop {
        if services.termination_requested() {
            return Ok(false);
        }
        if delivered(tx.send_copy(summary))? {
            return Ok(true);
        }
    }
}

/// True if a send reached the learner; false if it must be retried with the same data.
fn delivered(result: Result<usize, SendError>) -> Result<bool> {
    match result {
        Ok(0) => {
            std::thread::sleep(NO_LEARNER_RETRY);
            Ok(false)
        }
        Ok(_) => Ok(true),
        Err(SendError::UnableToDeliver) => Ok(false),
        Err(e) => Err(anyhow::anyhow!("sending to the learner failed: {e:?}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_envs::{EnvError, EnvSpec, StepOutcome};

    #[test]
    fn a_waiting_actor_looks_again_soon_at_first_and_at_most_every_millisecond_later() {
        let us = |attempt| poll_interval(attempt).as_micros();
        assert_eq!((0..6).map(us).collect::<Vec<_>>(), [50, 100, 200, 400, 800, 1000]);
        assert_eq!(us(31), 1000);
        assert_eq!(us(32), 1000, "no overflow however long the wait");
        assert_eq!(us(u32::MAX), 1000);
    }

    /// A one-dimensional walk that blows up at step `blow_up_at` (as the rapier envs do: zeros
    /// for the observation, reward 0, terminated) or reaches its goal at step `goal_at`.
    struct Walk {
        steps: usize,
        blow_up_at: usize,
        goal_at: usize,
        blew_up: bool,
    }

    impl Env for Walk {
        fn spec(&self) -> EnvSpec {
            EnvSpec { name: "walk", obs_dim: 1, act_dim: 1, max_episode_steps: 1000 }
        }
        fn reset(&mut self, _seed: u64, obs: &mut [f32]) -> Result<(), EnvError> {
            (self.steps, self.blew_up) = (0, false);
            obs[0] = 0.0;
            Ok(())
        }
        fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
            self.steps += 1;
            if self.steps == self.blow_up_at {
                self.blew_up = true;
                obs[0] = 0.0;
                return Ok(StepOutcome { reward: 0.0, terminated: true, truncated: false });
            }
            obs[0] = self.steps as f32 + action[0];
            Ok(StepOutcome { reward: 1.0, terminated: self.steps == self.goal_at, truncated: false })
        }
        fn blew_up(&self) -> bool {
            self.blew_up
        }
    }

    /// Runs one episode through `record_step`; returns the batch it filled and how it ended.
    fn episode(env: &mut Walk) -> (Vec<f32>, EpisodeRewards, EpisodeEnd) {
        let (mut obs, mut next, mut rewards, mut batch) = ([0.0f32], [0.0f32], EpisodeRewards::default(), Vec::new());
        env.reset(0, &mut obs).unwrap();
        loop {
            let from_warmup = env.steps < 2;
            let recorded = record_step(env, &obs, &[0.5], from_warmup, &mut next, &mut rewards, &mut NStepAdder::new(1, 0.9), &mut batch).unwrap();
            assert_eq!(recorded.stored, !env.blew_up());
            obs = next;
            if let Some(end) = recorded.end {
                return (batch, rewards, end);
            }
        }
    }

    fn rows(batch: &[f32]) -> Vec<TransitionRow<'_>> {
        batch.chunks_exact(TransitionRow::width(1, 1)).map(|r| TransitionRow::parse(r, 1, 1)).collect()
    }

    #[test]
    fn a_blow_up_is_never_stored_as_terminal_and_ends_the_episode_as_truncated() {
        let (batch, rewards, end) = episode(&mut Walk { steps: 0, blow_up_at: 4, goal_at: 100, blew_up: false });
        let rows = rows(&batch);
        assert_eq!(end, EpisodeEnd { terminated: false, truncated: true, blew_up: true });
        assert_eq!(rows.len(), 3, "the step into the blown-up state is dropped");
        assert!(rows.iter().all(|r| !r.terminated));
        assert_eq!(rows[2].next_obs, &[3.5], "the last stored row leads to the last sound state");
        assert_eq!((rewards.len(), rewards.total()), (3, 3.0), "the blow-up's reward is not counted");
    }

    #[test]
    fn a_terminal_state_of_the_task_is_stored_as_terminal() {
        let (batch, rewards, end) = episode(&mut Walk { steps: 0, blow_up_at: 100, goal_at: 3, blew_up: false });
        let rows = rows(&batch);
        assert_eq!(end, EpisodeEnd { terminated: true, truncated: false, blew_up: false });
        assert_eq!(rows.iter().map(|r| r.terminated).collect::<Vec<_>>(), [false, false, true]);
        assert_eq!(rows.iter().map(|r| r.from_warmup).collect::<Vec<_>>(), [true, true, false], "the flag travels with each row");
        assert_eq!(rewards.total(), 3.0);
    }
}
