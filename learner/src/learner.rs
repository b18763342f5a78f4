//! The learner process's loop: ingest transition batches into the replay buffer, run the
//! algorithm's updates at the configured replay ratio, broadcast the actor's weights, ask the
//! evaluator for test episodes, and write the run's metrics.
//!
//! The replay ratio is enforced by backpressure: the learner takes a batch off the transition
//! queue only when it has done the updates the steps so far are owed. While it is busy the
//! queue fills and the actors wait in `send`, so no data is dropped.

use crate::algorithms::{self, Algorithm, Checkpointed};
use crate::checkpoint::{self, Counters, LearnerState};
use crate::compat;
use crate::evaluation::Evaluations;
use crate::figures::FigureLog;
use crate::metrics::{self, CompatRow, RunLog, Summary, SupervisorCounts, TrainRow};
use crate::overestimation::{Estimator, Overestimation, Probe};
use crate::q_max::QMax;
use crate::replay::{Batch, ReplayBuffer};
use crate::schedule::Schedule;
use anyhow::{Context, Result};
use cocrit_protocol::messages::{EpisodeSummary, EvalRequestHeader, EvalResultHeader, TransitionHeader, TransitionRow, WeightsHeader};
use cocrit_protocol::services::{self, RunServices, SlicePublisher};
use iceoryx2::port::update_connections::UpdateConnections;
use cocrit_protocol::{ActorLayout, EnvShape, RunConfig, RunNamespace};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};
use tch::Device;

/// How long the learner waits at the end for the final evaluation before giving up on it.
const FINAL_EVAL_TIMEOUT: Duration = Duration::from_secs(600);
/// How long an idle learner sleeps before looking at its queues again, at most.
const IDLE_WAIT: Duration = Duration::from_millis(2);

/// One logging period: its start, sums over what it ingested, and its updates' figures.
#[derive(Debug)]
struct Period {
    start: Instant,
    env_steps: u64,
    lag_sum: f64,
    lag_batches: u64,
    episode_return_sum: f64,
    episodes: u64,
    figures: FigureLog,
}

impl Period {
    fn start(figures: FigureLog) -> Self {
        Self { start: Instant::now(), env_steps: 0, lag_sum: 0.0, lag_batches: 0, episode_return_sum: 0.0, episodes: 0, figures }
    }

    /// Starts the next period (the figure log starts afresh when it is read).
    fn restart(&mut self) {
        (self.start, self.env_steps, self.lag_sum, self.lag_batches, self.episode_return_sum, self.episodes) = (Instant::now(), 0, 0.0, 0, 0.0, 0);
    }
}

/// Everything the learner counts: the run's counters (checkpointed) and this learner
/// process's timings.
#[derive(Debug, Default)]
struct Totals {
    counters: Counters,
    update_time: Duration,
    broadcast_time: Duration,
    broadcasts: u64,
    /// The algorithm's refreshes (the compatible critic's baseline).
    refresh_time: Duration,
    refreshes: u64,
    compat_time: Duration,
    compat_scores: u64,
    checkpoint_time: Duration,
    checkpoints: u64,
    blown_up_episodes: u64,
    /// Rows from actors on other hosts (ids from the local actor count on, given out by the
    /// gateway), and those actors, since this learner process started.
    remote_env_steps: u64,
    remote_actor_ids: std::collections::BTreeSet<u32>,
    /// When the first and the latest update ran: the training phase, warm-up excluded.
    first_update: Option<Instant>,
    last_update: Option<Instant>,
}

/// The evaluation side of a learner: pending requests with the critic (or value network) each
/// was sent with, and what the answers add up to.
pub(crate) struct EvalBook {
    pub evals: Evaluations,
    pub critics: BTreeMap<u64, Estimator>,
    pub overestimation: Overestimation,
    pub obs_dim: usize,
    pub act_dim: usize,
}

impl EvalBook {
    pub fn new(eval_every: u64, obs_dim: usize, act_dim: usize) -> Self {
        Self { evals: Evaluations::new(eval_every), critics: BTreeMap::new(), overestimation: Overestimation::default(), obs_dim, act_dim }
    }

    /// At the end of a run: waits for the answers to the evaluations in flight, at most
    /// [`FINAL_EVAL_TIMEOUT`] (or until a stop is requested); returns whether all came.
    pub fn await_answers<H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default>(&mut self, ports: &Ports<H>, log: &mut RunLog) -> Result<bool> {
        let deadline = Instant::now() + FINAL_EVAL_TIMEOUT;
        while self.evals.pending() > 0 && Instant::now() < deadline && !ports.services.termination_requested() {
            self.collect(&ports.eval_results, log)?;
            let _ = ports.eval_requests.update_connections();
            ports.wait(Duration::from_millis(20))?;
        }
        if self.evals.pending() > 0 {
            tracing::warn!(pending = self.evals.pending(), "evaluations left unanswered at the end of the run");
        }
        Ok(self.evals.pending() == 0)
    }

    /// Records every answer that has arrived; writes its evals.csv row.
    pub fn collect(&mut self, rx: &services::SliceSubscriber<EvalResultHeader>, log: &mut RunLog) -> Result<()> {
        while let Some(result) = rx.receive().context("receiving evaluation results")? {
            let header = *result.user_header();
            let probe = match header.probe(result.payload(), self.obs_dim, self.act_dim) {
                Ok(rows) => self.critics.get(&header.request_id).and_then(|c| Probe::measure(c, rows, self.obs_dim, self.act_dim)),
                Err(e) => {
                    tracing::warn!(error = %e, "rejected an evaluation result's probe");
                    None
                }
            };
            let Some(row) = self.evals.answer(&header, probe) else { continue };
            self.critics.remove(&header.request_id);
            if let Some(p) = probe {
                self.overestimation.record(p, header.updates);
            }
            log.eval(&row)?;
        }
        Ok(())
    }
}

/// Runs the learner of the run in `run_dir` to completion; returns its summary. With
/// `resume`, it continues from the run's newest valid checkpoint (or starts afresh if there
/// is none).
pub fn run(run_dir: &Path, config: &RunConfig, epoch: u32, resume: bool) -> Result<Summary> {
    let mut learner = Learner::start(run_dir, config, epoch, resume)?;
    let interrupted = learner.train()?;
    learner.finish(interrupted)
}

/// A learner's ports on the run's services (the node last, so that it outlives them): the
/// actors' input (`H`: transition batches, or the on-policy segments), their episode summaries,
/// the weights broadcast, the evaluator's requests and results, and the wake-up.
pub(crate) struct Ports<H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default> {
    pub input: services::SliceSubscriber<H>,
    pub episodes: iceoryx2::port::subscriber::Subscriber<services::Ipc, EpisodeSummary, ()>,
    pub weights: SlicePublisher<WeightsHeader>,
    pub eval_requests: SlicePublisher<EvalRequestHeader>,
    pub eval_results: services::SliceSubscriber<EvalResultHeader>,
    pub wakeup: iceoryx2::port::listener::Listener<services::Ipc>,
    pub actor_wakeup: iceoryx2::port::notifier::Notifier<services::Ipc>,
    pub services: RunServices,
}

impl<H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default> Ports<H> {
    /// Opens the ports, the input on the service `input` opens.
    pub fn open(run_dir: &Path, param_count: usize, input: impl FnOnce(&RunServices) -> Result<services::SliceService<H>, services::ServiceError>) -> Result<Self> {
        let services = RunServices::new(RunNamespace::for_run_dir(run_dir)?, "learner")?;
        let episodes = services.episodes()?;
        let wakeup = services.learner_wakeup()?;
        Ok(Self {
            input: services::slice_subscriber(&input(&services)?)?,
            episodes: episodes.subscriber_builder().create().map_err(|e| anyhow::anyhow!("episode subscriber: {e:?}"))?,
            weights: services::latest_slice_publisher(&services.weights()?, param_count)?,
            eval_requests: services::latest_slice_publisher(&services.eval_requests()?, param_count)?,
            eval_results: services::slice_subscriber(&services.eval_results()?)?,
            wakeup: wakeup.listener_builder().create().map_err(|e| anyhow::anyhow!("wake-up listener: {e:?}"))?,
            actor_wakeup: services.actor_wakeup()?.notifier_builder().create().map_err(|e| anyhow::anyhow!("actor wake-up notifier: {e:?}"))?,
            services,
        })
    }

    /// Sleeps until an actor notifies or `limit` passes.
    pub fn wait(&self, limit: Duration) -> Result<()> {
        self.wakeup.timed_wait(|_| {}, limit).map_err(|e| anyhow::anyhow!("waiting for actors: {e:?}"))?;
        Ok(())
    }

    /// Wakes the actors that wait for the weights just sent. A lost wake-up costs a waiting
    /// actor at most its next look (1 ms), never the weights, so its error is not one.
    pub fn wake_actors(&self) {
        let _ = self.actor_wakeup.notify();
    }
}

/// The periodic jobs of the loop.
struct Schedules {
    log: Schedule,
    /// The algorithm's work over the whole buffer (`learner.baseline_every`).
    refresh: Schedule,
    checkpoint: Schedule,
}

/// One learner process: its algorithm, replay buffer, counters, schedules and ports, and the
/// loop's steps as methods (ingest, update when owed, evaluate, log and checkpoint when due,
/// finish).
struct Learner<'a> {
    run_dir: &'a Path,
    config: &'a RunConfig,
    epoch: u32,
    started: Instant,
    env: EnvShape,
    layout: ActorLayout,
    actors: usize,
    algo: Box<dyn Algorithm>,
    q_max: QMax,
    replay: ReplayBuffer,
    rng: ChaCha8Rng,
    batches: Vec<Batch>,
    book: EvalBook,
    totals: Totals,
    period: Period,
    schedules: Schedules,
    last_compat: Option<compat::Scores>,
    log: RunLog,
    /// Lockstep: the batch whose updates are being done, acknowledged once they are.
    ack_due: Option<u32>,
    ports: Ports<TransitionHeader>,
}

impl<'a> Learner<'a> {
    /// Builds the networks and ports, restores the newest checkpoint when resuming, and serves
    /// the first weights where they are owed.
    fn start(run_dir: &'a Path, config: &'a RunConfig, epoch: u32, resume: bool) -> Result<Self> {
        let mut started = Instant::now();
        let env = crate::env_shape(config)?;
        let (obs_dim, act_dim) = (env.obs_dim, env.act_dim);
        let lc = &config.learner;
        let layout = config.actor_layout(obs_dim, act_dim);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let actors = config.run.actors.resolve(cores);

        if lc.threads > 1 && lc.threads + actors > cores {
            // libtorch's OpenMP threads wait for each other at every operation: on cores the actors
            // need, a second thread made updates 14-18x slower here (2 cores, one actor).
            tracing::warn!(threads = lc.threads, actors, cores, "learner.threads + actors exceed the cores: expect far slower updates; 1 thread is the measured best here");
        }
        // Before the first tensor operation and libtorch's thread pool: see `denormals`.
        crate::denormals::flush_to_zero();
        tch::set_num_threads(lc.threads as i32);
        tch::manual_seed(config.run.seed as i64);
        let device = crate::device::resolve(lc.device)?;
        let ports = Ports::open(run_dir, layout.param_count(), RunServices::transitions)?;
        let mut algo = algorithms::build(device, layout, config)?;
        let mut learner_state = None;
        let restored = if resume { checkpoint::newest_valid(run_dir)? } else { None };
        let log = match restored {
            Some((dir, state)) => {
                checkpoint::restore(&dir, algo.as_mut(), config.run.algo.name(), &state)?;
                state.replay.validate(lc.replay_capacity, obs_dim, act_dim)?;
                let log = RunLog::resume(run_dir, config.run.steps, lc.compat_scores, state.counters.env_steps, &state.evaluations.rows)?;
                record_resume(run_dir, epoch, &dir, &state)?;
                tracing::info!(checkpoint = %dir.display(), env_steps = state.counters.env_steps, replay = state.replay.len(), "resumed");
                started = Instant::now().checked_sub(Duration::from_secs_f64(state.wall_s)).unwrap_or(started);
                learner_state = Some(state);
                log
            }
            None => {
                if resume {
                    tracing::warn!("no valid checkpoint to resume from: starting the run afresh");
                }
                RunLog::create(run_dir, config.run.steps, lc.compat_scores)?
            }
        };
        let mut learner = Self {
            run_dir,
            config,
            epoch,
            started,
            layout,
            actors,
            algo,
            q_max: QMax::default(),
            replay: ReplayBuffer::new(lc.replay_capacity, obs_dim, act_dim),
            rng: ChaCha8Rng::seed_from_u64(config.run.seed ^ 0x006c_6561_726e_6572),
            batches: (0..lc.critic_steps_per_update).map(|_| Batch::new(lc.batch_size, obs_dim, act_dim, device)).collect(),
            book: EvalBook::new(config.run.eval_every, obs_dim, act_dim),
            totals: Totals::default(),
            period: Period::start(FigureLog::new(device)),
            schedules: Schedules { log: Schedule::new(lc.log_every, lc.log_every), refresh: Schedule::new(lc.baseline_every, 0), checkpoint: Schedule::new(lc.checkpoint_every, lc.checkpoint_every) },
            last_compat: None,
            log,
            ack_due: None,
            ports,
            env,
        };
        if let Some(state) = learner_state {
            learner.totals.counters = state.counters;
            learner.q_max = state.q_max;
            learner.rng = state.rng;
            learner.replay = state.replay;
            learner.book.evals = state.evaluations;
            learner.book.overestimation = state.overestimation;
            learner.last_compat = state.last_compat;
            learner.schedules.log.next_at = state.next_log_at;
            learner.schedules.refresh.next_at = state.next_refresh_at;
            learner.schedules.checkpoint.next_at = state.next_checkpoint_at;
        }
        if config.run.lockstep || learner.totals.counters.updates > 0 {
            // A resumed learner serves its restored weights at once; in lockstep its first
            // acknowledgement covers every batch sent before it (a waiting actor goes on).
            let acked_sequence = if config.run.lockstep && resume { u32::MAX } else { 0 };
            learner.broadcast(acked_sequence)?;
        }
        tracing::info!(env = %learner.env.name, algo = %config.run.algo, actors, steps = config.run.steps, "learner started");
        Ok(learner)
    }

    /// The loop: until the run's steps are in or a stop is requested (then returns true).
    fn train(&mut self) -> Result<bool> {
        loop {
            if self.ports.services.termination_requested() {
                return Ok(true);
            }
            self.take_episodes()?;
            self.book.collect(&self.ports.eval_results, &mut self.log)?;
            if self.totals.counters.updates < self.updates_due() {
                self.update()?;
                continue;
            }
            if let Some(sequence) = self.ack_due.take() {
                self.broadcast(sequence)?;
            }
            if self.totals.counters.env_steps >= self.config.run.steps {
                return Ok(false);
            }
            if self.ingest()? == 0 {
                self.ports.wait(IDLE_WAIT)?;
                continue;
            }
            if self.book.evals.due(self.totals.counters.env_steps) {
                self.evaluate()?;
            }
            self.log_if_due()?;
            self.checkpoint_if_due()?;
        }
    }

    /// Updates owed by the steps so far: `updates_per_step` per env step after the warm-up,
    /// none before a minibatch is stored.
    fn updates_due(&self) -> u64 {
        let lc = &self.config.learner;
        if self.replay.len() < lc.batch_size {
            0
        } else {
            (self.totals.counters.env_steps.saturating_sub(self.config.run.warmup) as f64 * lc.updates_per_step).floor() as u64
        }
    }

    /// Takes every episode summary that has arrived (Q_max, returns, blow-ups).
    fn take_episodes(&mut self) -> Result<()> {
        while let Some(summary) = self.ports.episodes.receive().context("receiving episode summaries")? {
            let episode = summary.payload();
            self.totals.counters.episodes += 1;
            self.period.episodes += 1;
            self.period.episode_return_sum += episode.episode_return;
            self.q_max.observe(episode);
            if episode.blew_up != 0 {
                self.totals.blown_up_episodes += 1;
                tracing::warn!(actor = episode.actor_id, "an episode ended in a physics blow-up");
            }
        }
        Ok(())
    }

    /// One update, the algorithm's refresh (the compatible critic's baseline) first when due.
    fn update(&mut self) -> Result<()> {
        let env_steps = self.totals.counters.env_steps;
        if self.schedules.refresh.due(env_steps) {
            let t0 = Instant::now();
            let retry_soon = self.algo.refresh(&self.replay);
            if retry_soon.is_some() {
                self.totals.refresh_time += t0.elapsed();
                self.totals.refreshes += 1;
            }
            let wait = if retry_soon == Some(true) { 1 } else { self.schedules.refresh.every };
            self.schedules.refresh.advance_by(env_steps, wait);
        }
        let t0 = Instant::now();
        for batch in &mut self.batches {
            self.replay.sample_into(batch, &mut self.rng);
        }
        let figures = self.algo.update(&self.batches, &self.q_max, &mut self.rng);
        self.totals.update_time += t0.elapsed();
        self.totals.counters.updates += 1;
        self.totals.first_update.get_or_insert(t0);
        self.totals.last_update = Some(Instant::now());
        self.period.figures.record(&figures);
        if !self.config.run.lockstep && self.totals.counters.updates.is_multiple_of(self.config.learner.broadcast_every) {
            self.broadcast(0)?;
        }
        Ok(())
    }

    /// Takes queued batches into the replay buffer; returns the rows stored.
    fn ingest(&mut self) -> Result<u64> {
        let lockstep = self.config.run.lockstep;
        let max_batches = if lockstep { 1 } else { MAX_BATCHES_PER_INGEST };
        let (rows, last_sequence) = ingest_available(&self.ports.input, &mut self.replay, &mut self.totals, &mut self.period, self.env.obs_dim, self.env.act_dim, self.epoch, max_batches, self.actors)?;
        if lockstep {
            self.ack_due = last_sequence;
        }
        Ok(rows)
    }

    /// The header of the weights after the updates so far.
    fn weights_header(&self, acked_sequence: u32) -> WeightsHeader {
        WeightsHeader {
            version: self.totals.counters.updates,
            layout_hash: self.layout.layout_hash(),
            learner_epoch: self.epoch,
            param_count: self.layout.param_count() as u32,
            acked_sequence,
            _reserved: 0,
        }
    }

    /// Sends the current actor's weights to the actors, timed and counted.
    fn broadcast(&mut self, acked_sequence: u32) -> Result<()> {
        let t0 = Instant::now();
        let header = self.weights_header(acked_sequence);
        publish(&self.ports.weights, header, self.algo.policy_mut().broadcast_values())?;
        if self.config.run.lockstep {
            self.ports.wake_actors();
        }
        self.totals.broadcast_time += t0.elapsed();
        self.totals.broadcasts += 1;
        Ok(())
    }

    /// Sends a snapshot of the current actor to the evaluator, keeping a snapshot of the critic
    /// to compare with the returns the test episodes will see; and scores the compatibility.
    fn evaluate(&mut self) -> Result<()> {
        let (env_steps, updates) = (self.totals.counters.env_steps, self.totals.counters.updates);
        let request_id = self.book.evals.request(env_steps, updates);
        self.book.critics.insert(request_id, Estimator::Critic(self.algo.critic().duplicate_on(Device::Cpu)));
        let header = EvalRequestHeader { request_id, env_steps, updates, weights: self.weights_header(0), episodes: self.config.run.eval_episodes, _reserved: 0 };
        publish(&self.ports.eval_requests, header, self.algo.policy_mut().broadcast_values())?;
        if self.config.learner.compat_scores {
            self.last_compat = Some(self.score_compat()?);
        }
        Ok(())
    }

    /// The actor-critic compatibility scores on the replay buffer, written to compat.csv.
    fn score_compat(&mut self) -> Result<compat::Scores> {
        let t0 = Instant::now();
        let lc = &self.config.learner;
        let seed = self.config.run.seed ^ self.totals.counters.env_steps;
        let rows = compat::sample_rows(&self.replay, lc.compat_samples, seed);
        // The scores run on the CPU (their count sketch lives there): snapshots of networks elsewhere.
        let algo = &self.algo;
        let snapshot = (algo.device() != Device::Cpu).then(|| (algo.policy().duplicate_on(Device::Cpu), algo.critic().duplicate_on(Device::Cpu)));
        let (actor, critic) = snapshot.as_ref().map_or((algo.policy(), algo.critic()), |(a, c)| (a, c));
        let scores = compat::actor_critic_scores(actor, critic, &self.replay, &rows, lc.compat_buckets, seed);
        let seconds = t0.elapsed().as_secs_f64();
        self.totals.compat_time += t0.elapsed();
        self.totals.compat_scores += 1;
        self.log.compat(&CompatRow { env_steps: self.totals.counters.env_steps, updates: self.totals.counters.updates, samples: rows.len(), seconds, scores: scores.clone() })?;
        Ok(scores)
    }

    /// A train.csv row once a logging period is over.
    fn log_if_due(&mut self) -> Result<()> {
        let env_steps = self.totals.counters.env_steps;
        if !self.schedules.log.due(env_steps) {
            return Ok(());
        }
        self.schedules.log.advance_aligned(env_steps);
        let algorithm_figures = AlgorithmFigures { baseline: self.algo.scalar("baseline").unwrap_or(f64::NAN), alpha: self.algo.scalar("log_alpha").map_or(f64::NAN, f64::exp) };
        let row = train_row(&mut self.period, &self.totals, self.replay.len(), self.started, algorithm_figures, self.q_max.value());
        self.log.train(&row, self.book.evals.last())?;
        let _ = self.ports.weights.update_connections();
        let _ = self.ports.eval_requests.update_connections();
        Ok(())
    }

    /// A checkpoint once one is due and no evaluation is in flight.
    fn checkpoint_if_due(&mut self) -> Result<()> {
        let env_steps = self.totals.counters.env_steps;
        if self.schedules.checkpoint.due(env_steps) && self.book.evals.pending() == 0 {
            self.schedules.checkpoint.advance_aligned(env_steps);
            self.write_checkpoint()?;
        }
        Ok(())
    }

    /// Writes a checkpoint of everything the run needs to go on.
    fn write_checkpoint(&mut self) -> Result<()> {
        let t0 = Instant::now();
        let replay = std::mem::replace(&mut self.replay, ReplayBuffer::new(0, 0, 0));
        let mut state = LearnerState {
            algo: self.config.run.algo.name().into(),
            counters: self.totals.counters.clone(),
            epoch: self.epoch,
            wall_s: self.started.elapsed().as_secs_f64(),
            q_max: self.q_max,
            next_refresh_at: self.schedules.refresh.next_at,
            next_log_at: self.schedules.log.next_at,
            next_checkpoint_at: self.schedules.checkpoint.next_at,
            rng: self.rng.clone(),
            evaluations: self.book.evals.clone(),
            overestimation: self.book.overestimation.clone(),
            last_compat: self.last_compat.clone(),
            scalars: Vec::new(),
            optimizers: Vec::new(),
            replay,
            network_crcs: Vec::new(),
        };
        let written = checkpoint::write(self.run_dir, self.algo.as_ref(), &mut state);
        // The buffer comes back whether or not the write succeeded.
        self.replay = state.replay;
        let dir = written?;
        self.totals.checkpoint_time += t0.elapsed();
        self.totals.checkpoints += 1;
        tracing::info!(env_steps = state.counters.env_steps, checkpoint = %dir.display(), seconds = format!("{:.2}", t0.elapsed().as_secs_f64()), "checkpoint written");
        Ok(())
    }

    /// The end of the run: the final evaluation and checkpoint (or, after a stop request, a
    /// checkpoint where it stands), the final networks and the summary.
    fn finish(mut self, interrupted: bool) -> Result<Summary> {
        if !interrupted {
            if !self.book.evals.requested_at(self.totals.counters.env_steps) {
                self.evaluate()?;
            }
            if self.book.await_answers(&self.ports, &mut self.log)? {
                self.write_checkpoint()?;
            }
        } else {
            // A graceful stop (SIGINT, SIGTERM) checkpoints where it stands, so that `--resume`
            // continues from here; evaluations in flight are made good after the resume.
            let cancelled = self.book.evals.cancel_pending();
            self.book.critics.clear();
            if cancelled > 0 {
                tracing::info!(cancelled, "evaluations in flight at the stop will be made at the resume's first step");
            }
            self.write_checkpoint()?;
        }
        self.log.finish();
        save_networks(self.run_dir, self.algo.as_ref(), Some(&self.replay))?;
        let summary = self.summary(interrupted);
        metrics::write_summary(self.run_dir, &summary)?;
        tracing::info!(env_steps = summary.env_steps, updates = summary.updates, best = summary.best_mean_test_return, wall_s = format!("{:.1}", summary.wall_s), "learner finished");
        Ok(summary)
    }

    fn summary(&self, interrupted: bool) -> Summary {
        let (totals, book, last_compat) = (&self.totals, &self.book, &self.last_compat);
        let wall_s = self.started.elapsed().as_secs_f64();
        let counts = SupervisorCounts::read(self.run_dir);
        Summary {
            env: self.env.name.clone(),
            algo: self.config.run.algo.to_string(),
            seed: self.config.run.seed,
            obs_dim: self.env.obs_dim,
            act_dim: self.env.act_dim,
            actors: self.actors,
            remote_actors: totals.remote_actor_ids.len(),
            remote_env_steps: totals.remote_env_steps,
            env_steps: totals.counters.env_steps,
            updates: totals.counters.updates,
            episodes: totals.counters.episodes,
            wall_s,
            best_mean_test_return: book.evals.best().unwrap_or(f64::NAN),
            final_mean_test_return: book.evals.last().unwrap_or(f64::NAN),
            evaluations: book.evals.rows.len(),
            env_steps_per_s: totals.counters.env_steps as f64 / wall_s,
            updates_per_s: totals.counters.updates as f64 / wall_s,
            updates_per_update_s: totals.counters.updates as f64 / totals.update_time.as_secs_f64().max(1e-9),
            training_updates_per_s: match (totals.first_update, totals.last_update) {
                (Some(first), Some(last)) if last > first => totals.counters.updates as f64 / (last - first).as_secs_f64(),
                _ => 0.0,
            },
            mean_policy_lag: if totals.counters.lag_batches > 0 { totals.counters.lag_sum / totals.counters.lag_batches as f64 } else { 0.0 },
            batches_from_learned_policy: totals.counters.lag_batches,
            rejected_transitions: totals.counters.rejected_transitions,
            actor_restarts: counts.actor_restarts,
            evaluator_restarts: counts.evaluator_restarts,
            learner_restarts: counts.learner_restarts,
            dead_nodes_cleaned: counts.dead_nodes_cleaned,
            blown_up_episodes: totals.blown_up_episodes,
            learner_epoch: self.epoch,
            checkpoints_written: totals.checkpoints,
            mean_checkpoint_s: if totals.checkpoints > 0 { totals.checkpoint_time.as_secs_f64() / totals.checkpoints as f64 } else { 0.0 },
            mean_broadcast_us: if totals.broadcasts > 0 { totals.broadcast_time.as_secs_f64() * 1e6 / totals.broadcasts as f64 } else { 0.0 },
            broadcasts: totals.broadcasts,
            completed: !interrupted,
            q_max: self.q_max.value(),
            overestimation_share_above_max: book.overestimation.share_above_max(),
            overestimation_peak_excess_pct: book.overestimation.peak_excess_pct(),
            baseline_recomputations: totals.refreshes,
            baseline_share_of_time: totals.refresh_time.as_secs_f64() / wall_s,
            mean_baseline_ms: if totals.refreshes > 0 { totals.refresh_time.as_secs_f64() * 1e3 / totals.refreshes as f64 } else { 0.0 },
            cka: last_compat.as_ref().map_or(f64::NAN, |s| s.cka),
            nbs: last_compat.as_ref().map_or(f64::NAN, |s| s.nbs),
            compat_share_of_time: totals.compat_time.as_secs_f64() / wall_s,
            mean_compat_s: if totals.compat_scores > 0 { totals.compat_time.as_secs_f64() / totals.compat_scores as f64 } else { 0.0 },
        }
    }
}

/// Most transition batches taken off the queue in one go (every actor's full queue, with room
/// for the batches that blocked senders deliver meanwhile).
const MAX_BATCHES_PER_INGEST: usize = 2 * cocrit_protocol::MAX_ACTORS * services::TRANSITION_QUEUE_DEPTH;

/// Takes up to `max_batches` queued transition batches into the replay buffer (validating
/// each first); returns the number of rows stored and the sequence number of the last batch
/// taken, stored or rejected. Draining all queues, rather than one batch at a time, keeps the
/// actors fair: iceoryx2's subscriber always serves the first publisher that has data, so a
/// single `receive` per phase would starve all but the fastest actor (lockstep has one actor
/// and takes one batch at a time).
#[allow(clippy::too_many_arguments)]
fn ingest_available(
    rx: &services::SliceSubscriber<TransitionHeader>,
    replay: &mut ReplayBuffer,
    totals: &mut Totals,
    period: &mut Period,
    obs_dim: usize,
    act_dim: usize,
    epoch: u32,
    max_batches: usize,
    local_actors: usize,
) -> Result<(u64, Option<u32>)> {
    let width = TransitionRow::width(obs_dim, act_dim);
    let mut stored = 0u64;
    let mut last_sequence = None;
    for _ in 0..max_batches {
        let Some(sample) = rx.receive().context("receiving transitions")? else {
            break;
        };
        let header: TransitionHeader = *sample.user_header();
        last_sequence = Some(header.sequence);
        match header.validate(sample.payload(), obs_dim, act_dim) {
            Ok(rows) => {
                replay.push_rows(sample.payload());
                stored += rows as u64;
                totals.counters.env_steps += rows as u64;
                period.env_steps += rows as u64;
                if header.actor_id as usize >= local_actors {
                    totals.remote_env_steps += rows as u64;
                    totals.remote_actor_ids.insert(header.actor_id);
                }
                if header.policy_version > 0 && header.learner_epoch == epoch {
                    let lag = totals.counters.updates.saturating_sub(header.policy_version) as f64;
                    totals.counters.lag_sum += lag;
                    totals.counters.lag_batches += 1;
                    period.lag_sum += lag;
                    period.lag_batches += 1;
                }
            }
            Err(e) => {
                let rows = (sample.payload().len() / width).max(1) as u64;
                totals.counters.rejected_transitions += rows;
                if totals.counters.rejected_transitions <= 10 * rows {
                    tracing::warn!(error = %e, rows, "rejected a transition batch");
                }
            }
        }
    }
    Ok((stored, last_sequence))
}

/// Appends a line to `resumes.jsonl`: which checkpoint a learner epoch resumed from.
pub(crate) fn record_resume(run_dir: &Path, epoch: u32, dir: &Path, state: &LearnerState) -> Result<()> {
    use std::io::Write;
    let line = serde_json::json!({
        "epoch": epoch,
        "checkpoint": dir.display().to_string(),
        "env_steps": state.counters.env_steps,
        "updates": state.counters.updates,
        "replay_size": state.replay.len(),
        "q_max": state.q_max.value(),
    });
    let mut f = std::fs::OpenOptions::new().create(true).append(true).open(run_dir.join("resumes.jsonl"))?;
    writeln!(f, "{line}")?;
    Ok(())
}

/// Writes the final networks (safetensors, by the algorithm's names: `actor`, `critic`, ...) and
/// the replay buffer's rows, if there is one, to `run_dir/networks`, for offline compatibility
/// scores and for replaying the trained policy.
pub(crate) fn save_networks(run_dir: &Path, algo: &dyn Checkpointed, replay: Option<&ReplayBuffer>) -> Result<()> {
    let dir = run_dir.join("networks");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    for (name, net) in algo.networks() {
        net.save(&dir.join(format!("{name}.safetensors")))?;
    }
    let Some(replay) = replay else { return Ok(()) };
    let path = dir.join("replay.safetensors");
    tch::Tensor::write_safetensors(&[("rows", replay.rows_tensor())], &path).map_err(|e| anyhow::anyhow!("saving {}: {e}", path.display()))?;
    Ok(())
}

/// Publishes `params` behind `header` on a latest-value slice service.
pub(crate) fn publish<H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default>(tx: &SlicePublisher<H>, header: H, params: &[f32]) -> Result<()> {
    let mut sample = tx.loan_slice_uninit(params.len()).map_err(|e| anyhow::anyhow!("loaning a sample: {e:?}"))?;
    *sample.user_header_mut() = header;
    sample.write_from_slice(params).send().map_err(|e| anyhow::anyhow!("sending: {e:?}"))?;
    Ok(())
}

/// The algorithm's own figures in train.csv: NaN where the algorithm has no such thing.
struct AlgorithmFigures {
    /// The compatible critic's baseline.
    baseline: f64,
    /// SAC's entropy temperature.
    alpha: f64,
}

/// Closes a logging period into a train.csv row (its figures read from the tensors here, once).
fn train_row(period: &mut Period, totals: &Totals, replay_size: usize, started: Instant, algorithm: AlgorithmFigures, q_max: f64) -> TrainRow {
    let dt = period.start.elapsed().as_secs_f64().max(1e-9);
    let figures = period.figures.read();
    let rates = figures.rates;
    let row = TrainRow {
        env_steps: totals.counters.env_steps,
        updates: totals.counters.updates,
        wall_s: started.elapsed().as_secs_f64(),
        env_steps_per_s: period.env_steps as f64 / dt,
        updates_per_s: figures.updates as f64 / dt,
        policy_lag: if period.lag_batches > 0 { period.lag_sum / period.lag_batches as f64 } else { 0.0 },
        critic_loss: figures.critic_loss,
        actor_loss: figures.actor_loss,
        mean_q: figures.mean_q,
        replay_size,
        episodes: totals.counters.episodes,
        train_return: if period.episodes > 0 { period.episode_return_sum / period.episodes as f64 } else { f64::NAN },
        rejected_transitions: totals.counters.rejected_transitions,
        baseline: algorithm.baseline,
        rate_mean: rates.map_or(f64::NAN, |r| r.mean),
        rate_min: rates.map_or(f64::NAN, |r| r.min),
        rate_max: rates.map_or(f64::NAN, |r| r.max),
        rate_clipped_low: rates.map_or(f64::NAN, |r| r.clipped_low),
        rate_clipped_high: rates.map_or(f64::NAN, |r| r.clipped_high),
        warmup_share: figures.warmup_share,
        q_max,
        target_clipped_share: figures.target_clipped_share,
        alpha: algorithm.alpha,
    };
    period.restart();
    row
}
