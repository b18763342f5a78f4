//! The off-policy data path: transition batches into the replay buffer, the algorithm's
//! updates at the configured replay ratio, the weights broadcast every `broadcast_every`
//! updates (lockstep: an acknowledgement of each batch once its updates are done), Q_max from
//! the episode summaries, the algorithm's refresh over the whole buffer, and the actor-critic
//! compatibility scores at each evaluation.
//!
//! The replay ratio is enforced by backpressure: the loop takes a batch off the transition
//! queue only when it has done the updates the steps so far are owed. While it is busy the
//! queue fills and the actors wait in `send`, so no data is dropped.

use super::DataPath;
use crate::algorithms::settings::AlgorithmSettings;
use crate::algorithms::{self, Algorithm, Checkpointed};
use crate::checkpoint::{DataPathState, ReplayState};
use crate::compat;
use crate::figures::{FigureLog, UpdateFigures};
use crate::metrics::{CompatRow, Summary, SupervisorCounts, TrainRow};
use crate::overestimation::Estimator;
use crate::q_max::QMax;
use crate::replay::{Batch, ReplayBuffer};
use crate::schedule::Schedule;
use crate::shell::{Ending, Ports, Shell};
use anyhow::Result;
use cocrit_protocol::messages::{EpisodeSummary, TransitionHeader, TransitionRow};
use cocrit_protocol::{ActorLayout, EnvShape, RunConfig, services};
use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};
use tch::Device;

/// Most transition batches taken off the queue in one go (every actor's full queue, with room
/// for the batches that blocked senders deliver meanwhile).
const MAX_BATCHES_PER_INGEST: usize = 2 * cocrit_protocol::MAX_ACTORS * services::TRANSITION_QUEUE_DEPTH;

/// This path's counts and timings in this learner process.
#[derive(Debug, Default)]
struct Totals {
    /// The algorithm's refreshes (the compatible critic's baseline).
    refresh_time: Duration,
    refreshes: u64,
    compat_time: Duration,
    compat_scores: u64,
    /// Rows from actors on other hosts (ids from the local actor count on, given out by the
    /// gateway), and those actors, since this learner process started.
    remote_env_steps: u64,
    remote_actor_ids: BTreeSet<u32>,
    /// When the first and the latest update ran: the training phase, warm-up excluded.
    first_update: Option<Instant>,
    last_update: Option<Instant>,
}

/// The off-policy path: its algorithm, replay buffer, Q_max, refresh schedule and sampled
/// batches.
pub struct ReplayPath {
    algo: Box<dyn Algorithm>,
    replay: ReplayBuffer,
    q_max: QMax,
    /// The algorithm's work over the whole buffer (the compatible critic's baseline), where it
    /// has such work.
    refresh: Option<Schedule>,
    last_compat: Option<compat::Scores>,
    batches: Vec<Batch>,
    /// The buffer's capacity and row dimensions (what a restored buffer must have).
    buffer_shape: (usize, usize, usize),
    lockstep: bool,
    /// Whether each evaluation also scores the actor-critic compatibility (compat.csv).
    compat_scores: bool,
    /// Lockstep: the batch whose updates are being done, acknowledged once they are.
    ack_due: Option<u32>,
    /// Set once a period's losses are non-finite: why the run must stop.
    diverged: Option<String>,
    /// The period's update figures (read once per train.csv row).
    figures: FigureLog,
    totals: Totals,
}

impl ReplayPath {
    /// The path of the off-policy algorithm `config.run.algo` names, its networks freshly
    /// initialized (from tch's generator: seed it first) for the actor `layout`.
    pub fn new(device: Device, layout: ActorLayout, config: &RunConfig, env: &EnvShape) -> Result<Self> {
        let lc = &config.learner;
        let (obs_dim, act_dim) = (env.obs_dim, env.act_dim);
        Ok(Self {
            algo: algorithms::build(device, layout, config)?,
            replay: ReplayBuffer::new(lc.replay_capacity, obs_dim, act_dim),
            q_max: QMax::default(),
            refresh: AlgorithmSettings::of(config)?.refresh_every().map(|every| Schedule::new(every, 0)),
            last_compat: None,
            batches: (0..lc.critic_steps_per_update).map(|_| Batch::new(lc.batch_size, obs_dim, act_dim, device)).collect(),
            buffer_shape: (lc.replay_capacity, obs_dim, act_dim),
            lockstep: config.run.lockstep,
            compat_scores: lc.compat_scores,
            ack_due: None,
            diverged: None,
            figures: FigureLog::new(device),
            totals: Totals::default(),
        })
    }

    /// Updates owed by the steps so far: `updates_per_step` per env step after the warm-up,
    /// none before a minibatch is stored.
    fn updates_due(&self, config: &RunConfig, env_steps: u64) -> u64 {
        let lc = &config.learner;
        if self.replay.len() < lc.batch_size {
            0
        } else {
            (env_steps.saturating_sub(config.run.warmup) as f64 * lc.updates_per_step).floor() as u64
        }
    }

    /// Whether the steps so far are owed an update.
    pub fn owes_update<X: Ports>(&self, shell: &Shell<X>) -> bool {
        shell.counters.updates < self.updates_due(&shell.config, shell.counters.env_steps)
    }

    /// One update, the algorithm's refresh (the compatible critic's baseline) first when due.
    pub fn update<X: Ports>(&mut self, shell: &mut Shell<X>) -> Result<()> {
        self.prepare_update(shell);
        let t0 = Instant::now();
        let figures = self.algo.update(&self.batches, &self.q_max, &mut shell.rng);
        self.record_update(shell, &figures, t0, t0.elapsed())
    }

    /// What comes before an update's gradient steps: the algorithm's refresh where due, then
    /// the update's minibatches sampled (from the run's generator).
    pub fn prepare_update<X: Ports>(&mut self, shell: &mut Shell<X>) {
        let env_steps = shell.counters.env_steps;
        if let Some(refresh) = self.refresh.as_mut().filter(|r| r.due(env_steps)) {
            let t0 = Instant::now();
            let retry_soon = self.algo.refresh(&self.replay);
            if retry_soon.is_some() {
                self.totals.refresh_time += t0.elapsed();
                self.totals.refreshes += 1;
            }
            let wait = if retry_soon == Some(true) { 1 } else { refresh.every };
            refresh.advance_by(env_steps, wait);
        }
        for batch in &mut self.batches {
            self.replay.sample_into(batch, &mut shell.rng);
        }
    }

    /// What an update leaves, started at `t0` and (of a pack's update, this run's share) taking
    /// `took`: the counts and figures, and the weights broadcast where due.
    pub fn record_update<X: Ports>(&mut self, shell: &mut Shell<X>, figures: &UpdateFigures, t0: Instant, took: Duration) -> Result<()> {
        shell.totals.update_time += took;
        shell.counters.updates += 1;
        self.totals.first_update.get_or_insert(t0);
        self.totals.last_update = Some(Instant::now());
        self.figures.record(figures);
        if !self.lockstep && shell.counters.updates.is_multiple_of(shell.config.learner.broadcast_every) {
            shell.broadcast(self, 0)?;
        }
        Ok(())
    }

    /// Lockstep: acknowledges the batch whose updates are done, if one waits.
    pub fn acknowledge<X: Ports>(&mut self, shell: &mut Shell<X>) -> Result<()> {
        if let Some(sequence) = self.ack_due.take() {
            shell.broadcast(self, sequence)?;
        }
        Ok(())
    }

    /// What a pack's update of this run takes: its algorithm, its sampled minibatches and its
    /// Q_max.
    pub fn update_parts(&mut self) -> (&mut dyn Algorithm, &[Batch], QMax) {
        (self.algo.as_mut(), &self.batches, self.q_max)
    }

    /// The actor-critic compatibility scores on the replay buffer, written to compat.csv.
    fn score_compat<X: Ports>(&mut self, shell: &mut Shell<X>) -> Result<compat::Scores> {
        let t0 = Instant::now();
        let lc = &shell.config.learner;
        let seed = shell.config.run.seed ^ shell.counters.env_steps;
        let rows = compat::sample_rows(&self.replay, lc.compat_samples, seed);
        // The scores run on the CPU (their count sketch lives there): snapshots of networks elsewhere.
        let algo = &self.algo;
        let snapshot = (algo.device() != Device::Cpu).then(|| (algo.policy().duplicate_on(Device::Cpu), algo.critic().duplicate_on(Device::Cpu)));
        let (actor, critic) = snapshot.as_ref().map_or((algo.policy(), algo.critic()), |(a, c)| (a, c));
        let scores = compat::actor_critic_scores(actor, critic, &self.replay, &rows, lc.compat_buckets, seed);
        let seconds = t0.elapsed().as_secs_f64();
        self.totals.compat_time += t0.elapsed();
        self.totals.compat_scores += 1;
        shell.log.compat(&CompatRow { env_steps: shell.counters.env_steps, updates: shell.counters.updates, samples: rows.len(), seconds, scores: scores.clone() })?;
        Ok(scores)
    }
}

impl DataPath for ReplayPath {
    type Input = TransitionHeader;
    type Summary = Summary;

    fn algorithm(&self) -> &dyn Checkpointed {
        self.algo.as_ref()
    }

    fn algorithm_mut(&mut self) -> &mut dyn Checkpointed {
        self.algo.as_mut()
    }

    /// The actor's weights.
    fn weights(&mut self) -> &[f32] {
        self.algo.policy_mut().broadcast_values()
    }

    /// The number of updates (0: no update yet, the warm-up's acknowledgements).
    fn version(&self, updates: u64) -> u64 {
        updates
    }

    fn actors_wait_for_weights(&self) -> bool {
        self.lockstep
    }

    /// A resumed learner serves its restored weights at once; in lockstep its first
    /// acknowledgement covers every batch sent before it (a waiting actor goes on).
    fn first_broadcast<X: Ports>(&self, shell: &Shell<X>, resumed: bool) -> Option<u32> {
        (self.lockstep || shell.counters.updates > 0).then_some(if self.lockstep && resumed { u32::MAX } else { 0 })
    }

    fn estimator(&self) -> Estimator {
        Estimator::Critic(self.algo.critic().duplicate_on(Device::Cpu))
    }

    fn scores_compatibility(&self) -> bool {
        self.compat_scores
    }

    fn observe_episode(&mut self, episode: &EpisodeSummary) {
        self.q_max.observe(episode);
    }

    /// An update while the steps so far are owed one; else the acknowledgement of the
    /// lockstep batch whose updates are done.
    fn work<X: Ports<Input = TransitionHeader>>(&mut self, shell: &mut Shell<X>) -> Result<bool> {
        if self.owes_update(shell) {
            self.update(shell)?;
            return Ok(true);
        }
        self.acknowledge(shell)?;
        Ok(false)
    }

    /// Takes the queued batches into the replay buffer (validating each first): all of them
    /// (at most [`MAX_BATCHES_PER_INGEST`]), or in lockstep one, whose acknowledgement is then
    /// due. Draining all queues, rather than one batch at a time, keeps the actors fair:
    /// iceoryx2's subscriber always serves the first publisher that has data, so a single
    /// `receive` per phase would starve all but the fastest actor. Returns whether rows were
    /// stored.
    fn ingest<X: Ports<Input = TransitionHeader>>(&mut self, shell: &mut Shell<X>) -> Result<bool> {
        let max_batches = if self.lockstep { 1 } else { MAX_BATCHES_PER_INGEST };
        let (obs_dim, act_dim) = (shell.env.obs_dim, shell.env.act_dim);
        let width = TransitionRow::width(obs_dim, act_dim);
        let mut stored = 0u64;
        let mut last_sequence = None;
        for _ in 0..max_batches {
            let replay = &mut self.replay;
            let Some((header, checked, floats)) = shell.ports.receive_input(|header, payload| {
                let checked = header.validate(payload, obs_dim, act_dim);
                if checked.is_ok() {
                    replay.push_rows(payload);
                }
                (header, checked, payload.len())
            })?
            else {
                break;
            };
            last_sequence = Some(header.sequence);
            match checked {
                Ok(rows) => {
                    let rows = rows as u64;
                    stored += rows;
                    shell.counters.env_steps += rows;
                    shell.period.env_steps += rows;
                    if header.actor_id as usize >= shell.actors {
                        self.totals.remote_env_steps += rows;
                        self.totals.remote_actor_ids.insert(header.actor_id);
                    }
                    if header.policy_version > 0 && header.learner_epoch == shell.epoch {
                        let lag = shell.counters.updates.saturating_sub(header.policy_version) as f64;
                        shell.counters.lag_sum += lag;
                        shell.counters.lag_batches += 1;
                        shell.period.lag_sum += lag;
                        shell.period.lagged += 1;
                    }
                }
                Err(e) => {
                    let rows = (floats / width).max(1) as u64;
                    shell.counters.rejected_transitions += rows;
                    if shell.counters.rejected_transitions <= 10 * rows {
                        tracing::warn!(error = %e, rows, "rejected a transition batch");
                    }
                }
            }
        }
        if self.lockstep {
            self.ack_due = last_sequence;
        }
        Ok(stored > 0)
    }

    fn after_eval_request<X: Ports>(&mut self, shell: &mut Shell<X>) -> Result<()> {
        if self.compat_scores {
            self.last_compat = Some(self.score_compat(shell)?);
        }
        Ok(())
    }

    /// Closes the period into a train.csv row (its figures read from the tensors here, once).
    fn log_period<X: Ports>(&mut self, shell: &mut Shell<X>) -> Result<()> {
        let (p, counters) = (&shell.period, &shell.counters);
        let dt = p.start.elapsed().as_secs_f64().max(1e-9);
        let figures = self.figures.read();
        if figures.updates > 0 && self.diverged.is_none() {
            let losses = [("critic loss", figures.critic_loss), ("actor loss", figures.actor_loss), ("mean Q", figures.mean_q)];
            if let Some((name, value)) = losses.into_iter().find(|(_, v)| !v.is_finite()) {
                self.diverged = Some(format!("its {name} went non-finite ({value}) in the updates before env step {} (update {})", counters.env_steps, counters.updates));
            }
        }
        let rates = figures.rates;
        let row = TrainRow {
            env_steps: counters.env_steps,
            updates: counters.updates,
            wall_s: shell.started.elapsed().as_secs_f64(),
            env_steps_per_s: p.env_steps as f64 / dt,
            updates_per_s: figures.updates as f64 / dt,
            policy_lag: if p.lagged > 0 { p.lag_sum / p.lagged as f64 } else { 0.0 },
            critic_loss: figures.critic_loss,
            actor_loss: figures.actor_loss,
            mean_q: figures.mean_q,
            replay_size: self.replay.len(),
            episodes: counters.episodes,
            train_return: if p.episodes > 0 { p.episode_return_sum / p.episodes as f64 } else { f64::NAN },
            rejected_transitions: counters.rejected_transitions,
            baseline: self.algo.scalar("baseline").unwrap_or(f64::NAN),
            rate_mean: rates.map_or(f64::NAN, |r| r.mean),
            rate_min: rates.map_or(f64::NAN, |r| r.min),
            rate_max: rates.map_or(f64::NAN, |r| r.max),
            rate_clipped_low: rates.map_or(f64::NAN, |r| r.clipped_low),
            rate_clipped_high: rates.map_or(f64::NAN, |r| r.clipped_high),
            warmup_share: figures.warmup_share,
            q_max: self.q_max.value(),
            target_clipped_share: figures.target_clipped_share,
            alpha: self.algo.scalar("log_alpha").map_or(f64::NAN, f64::exp),
        };
        shell.log.train(&row, shell.book.evals.last())
    }

    fn restore(&mut self, state: DataPathState) -> Result<()> {
        let DataPathState::Replay(state) = state else {
            anyhow::bail!("the checkpoint holds an on-policy run's state, and this run's algorithm trains from a replay buffer: start a new run");
        };
        let (capacity, obs_dim, act_dim) = self.buffer_shape;
        state.replay.validate(capacity, obs_dim, act_dim)?;
        self.return_state(DataPathState::Replay(state));
        Ok(())
    }

    fn stopped_because(&self) -> Option<String> {
        self.diverged.clone()
    }

    fn weights_finite(&mut self, env_steps: u64) -> bool {
        let finite = self.algo.policy_mut().broadcast_values().iter().all(|w| w.is_finite());
        if !finite && self.diverged.is_none() {
            self.diverged = Some(format!("its actor's weights went non-finite before env step {env_steps}"));
        }
        finite
    }

    fn resume_record(&self) -> serde_json::Map<String, serde_json::Value> {
        let record = serde_json::json!({ "replay_size": self.replay.len(), "q_max": self.q_max.value() });
        record.as_object().expect("an object").clone()
    }

    fn lend_state(&mut self) -> DataPathState {
        DataPathState::Replay(Box::new(ReplayState {
            replay: std::mem::replace(&mut self.replay, ReplayBuffer::new(0, 0, 0)),
            q_max: self.q_max,
            next_refresh_at: self.refresh.as_ref().map_or(0, |r| r.next_at),
            last_compat: self.last_compat.clone(),
        }))
    }

    fn return_state(&mut self, state: DataPathState) {
        if let DataPathState::Replay(state) = state {
            let ReplayState { replay, q_max, next_refresh_at, last_compat } = *state;
            (self.replay, self.q_max, self.last_compat) = (replay, q_max, last_compat);
            if let Some(refresh) = &mut self.refresh {
                refresh.next_at = next_refresh_at;
            }
        }
    }

    /// The replay buffer's rows, for offline compatibility scores.
    fn save_data(&self, dir: &Path) -> Result<()> {
        let path = dir.join("replay.safetensors");
        tch::Tensor::write_safetensors(&[("rows", self.replay.rows_tensor())], &path).map_err(|e| anyhow::anyhow!("saving {}: {e}", path.display()))
    }

    fn summary<X: Ports>(&self, shell: &Shell<X>, ending: &Ending) -> Summary {
        let (totals, ours, counters, book) = (&shell.totals, &self.totals, &shell.counters, &shell.book);
        let wall_s = shell.started.elapsed().as_secs_f64();
        let counts = SupervisorCounts::read(&shell.run_dir);
        Summary {
            env: shell.env.name.clone(),
            algo: shell.config.run.algo.to_string(),
            seed: shell.config.run.seed,
            obs_dim: shell.env.obs_dim,
            act_dim: shell.env.act_dim,
            actors: shell.actors,
            remote_actors: ours.remote_actor_ids.len(),
            remote_env_steps: ours.remote_env_steps,
            env_steps: counters.env_steps,
            updates: counters.updates,
            episodes: counters.episodes,
            wall_s,
            best_mean_test_return: book.evals.best().unwrap_or(f64::NAN),
            final_mean_test_return: book.evals.last().unwrap_or(f64::NAN),
            evaluations: book.evals.rows.len(),
            env_steps_per_s: counters.env_steps as f64 / wall_s,
            updates_per_s: counters.updates as f64 / wall_s,
            updates_per_update_s: counters.updates as f64 / totals.update_time.as_secs_f64().max(1e-9),
            training_updates_per_s: match (ours.first_update, ours.last_update) {
                (Some(first), Some(last)) if last > first => counters.updates as f64 / (last - first).as_secs_f64(),
                _ => 0.0,
            },
            mean_policy_lag: if counters.lag_batches > 0 { counters.lag_sum / counters.lag_batches as f64 } else { 0.0 },
            batches_from_learned_policy: counters.lag_batches,
            rejected_transitions: counters.rejected_transitions,
            actor_restarts: counts.actor_restarts,
            evaluator_restarts: counts.evaluator_restarts,
            learner_restarts: counts.learner_restarts,
            dead_nodes_cleaned: counts.dead_nodes_cleaned,
            blown_up_episodes: totals.blown_up_episodes,
            learner_epoch: shell.epoch,
            checkpoints_written: totals.checkpoints,
            mean_checkpoint_s: if totals.checkpoints > 0 { totals.checkpoint_time.as_secs_f64() / totals.checkpoints as f64 } else { 0.0 },
            mean_broadcast_us: if totals.broadcasts > 0 { totals.broadcast_time.as_secs_f64() * 1e6 / totals.broadcasts as f64 } else { 0.0 },
            broadcasts: totals.broadcasts,
            completed: ending.completed(),
            stopped_because: ending.stopped_because(),
            q_max: self.q_max.value(),
            overestimation_share_above_max: book.overestimation.share_above_max(),
            overestimation_peak_excess_pct: book.overestimation.peak_excess_pct(),
            baseline_recomputations: ours.refreshes,
            baseline_share_of_time: ours.refresh_time.as_secs_f64() / wall_s,
            mean_baseline_ms: if ours.refreshes > 0 { ours.refresh_time.as_secs_f64() * 1e3 / ours.refreshes as f64 } else { 0.0 },
            cka: self.last_compat.as_ref().map_or(f64::NAN, |s| s.cka),
            nbs: self.last_compat.as_ref().map_or(f64::NAN, |s| s.nbs),
            compat_share_of_time: ours.compat_time.as_secs_f64() / wall_s,
            mean_compat_s: if ours.compat_scores > 0 { ours.compat_time.as_secs_f64() / ours.compat_scores as f64 } else { 0.0 },
        }
    }
}
