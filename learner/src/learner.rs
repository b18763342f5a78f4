//! The learner process's loop: ingest transition batches into the replay buffer, run DDPG
//! updates at the configured replay ratio, broadcast the actor's weights, ask the evaluator
//! for test episodes, and write the run's metrics.
//!
//! The replay ratio is enforced by backpressure: the learner takes a batch off the transition
//! queue only when it has done the updates the steps so far are owed. While it is busy the
//! queue fills and the actors wait in `send`, so no data is dropped.

use crate::checkpoint::{self, Counters, LearnerState};
use crate::compat;
use crate::ddpg::Ddpg;
use crate::evaluation::Evaluations;
use crate::figures::FigureLog;
use crate::metrics::{self, CompatRow, RunLog, Summary, SupervisorCounts, TrainRow};
use crate::networks::CriticNet;
use crate::overestimation::{Overestimation, Probe};
use crate::q_max::QMax;
use crate::replay::{Batch, ReplayBuffer};
use anyhow::{Context, Result};
use cocrit_protocol::messages::{EvalRequestHeader, EvalResultHeader, TransitionHeader, TransitionRow, WeightsHeader};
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
    baseline_time: Duration,
    baselines: u64,
    compat_time: Duration,
    compat_scores: u64,
    checkpoint_time: Duration,
    checkpoints: u64,
    blown_up_episodes: u64,
    /// When the first and the latest update ran: the training phase, warm-up excluded.
    first_update: Option<Instant>,
    last_update: Option<Instant>,
}

/// The evaluation side of the learner: pending requests with the critic each was sent with,
/// and what the answers add up to.
struct EvalBook {
    evals: Evaluations,
    critics: BTreeMap<u64, CriticNet>,
    overestimation: Overestimation,
    obs_dim: usize,
    act_dim: usize,
}

impl EvalBook {
    /// Records every answer that has arrived; writes its evals.csv row.
    fn collect(&mut self, rx: &services::SliceSubscriber<EvalResultHeader>, log: &mut RunLog) -> Result<()> {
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
    let mut started = Instant::now();
    let spec = config.env_shape(|name| cocrit_envs::spec(name).map(|s| EnvShape { name: s.name.into(), obs_dim: s.obs_dim, act_dim: s.act_dim, max_episode_steps: s.max_episode_steps }))?;
    let (obs_dim, act_dim) = (spec.obs_dim, spec.act_dim);
    let lc = &config.learner;
    let layout = ActorLayout { obs_dim, hidden: lc.hidden, act_dim };
    let param_count = layout.param_count();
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
    let mut rng = ChaCha8Rng::seed_from_u64(config.run.seed ^ 0x006c_6561_726e_6572);
    let device = crate::device::resolve(lc.device)?;
    let mut ddpg = Ddpg::new(device, layout, lc, config.run.algo)?;
    let mut q_max = QMax::default();
    let mut replay = ReplayBuffer::new(lc.replay_capacity, obs_dim, act_dim);

    let namespace = RunNamespace::for_run_dir(run_dir)?;
    let services = RunServices::new(namespace, "learner")?;
    let transitions = services.transitions()?;
    let transitions_rx = services::slice_subscriber(&transitions)?;
    let episodes = services.episodes()?;
    let episodes_rx = episodes.subscriber_builder().create().map_err(|e| anyhow::anyhow!("episode subscriber: {e:?}"))?;
    let weights = services.weights()?;
    let weights_tx = services::latest_slice_publisher(&weights, param_count)?;
    let requests = services.eval_requests()?;
    let requests_tx = services::latest_slice_publisher(&requests, param_count)?;
    let results = services.eval_results()?;
    let results_rx = services::slice_subscriber(&results)?;
    let wakeup = services.learner_wakeup()?;
    let listener = wakeup.listener_builder().create().map_err(|e| anyhow::anyhow!("wake-up listener: {e:?}"))?;

    let mut last_compat: Option<compat::Scores> = None;
    let mut book = EvalBook { evals: Evaluations::new(config.run.eval_every), critics: BTreeMap::new(), overestimation: Overestimation::default(), obs_dim, act_dim };
    let mut totals = Totals::default();
    let mut next_log_at = lc.log_every;
    let mut next_baseline_at = 0u64;
    let mut next_checkpoint_at = lc.checkpoint_every;
    let restored = if resume { checkpoint::newest_valid(run_dir)? } else { None };
    let mut log = match restored {
        Some((dir, state)) => {
            checkpoint::restore_networks(&dir, &mut ddpg, &state)?;
            state.replay.validate(lc.replay_capacity, obs_dim, act_dim)?;
            let log = RunLog::resume(run_dir, config.run.steps, lc.compat_scores, state.counters.env_steps, &state.evaluations.rows)?;
            record_resume(run_dir, epoch, &dir, &state)?;
            tracing::info!(checkpoint = %dir.display(), env_steps = state.counters.env_steps, replay = state.replay.len(), "resumed");
            started = Instant::now().checked_sub(Duration::from_secs_f64(state.wall_s)).unwrap_or(started);
            totals.counters = state.counters;
            q_max = state.q_max;
            rng = state.rng;
            replay = state.replay;
            book.evals = state.evaluations;
            book.overestimation = state.overestimation;
            last_compat = state.last_compat;
            next_log_at = state.next_log_at;
            next_baseline_at = state.next_baseline_at;
            next_checkpoint_at = state.next_checkpoint_at;
            log
        }
        None => {
            if resume {
                tracing::warn!("no valid checkpoint to resume from: starting the run afresh");
            }
            RunLog::create(run_dir, config.run.steps, lc.compat_scores)?
        }
    };
    let mut period = Period::start(FigureLog::new(device));
    let mut batches: Vec<Batch> = (0..lc.critic_steps_per_update).map(|_| Batch::new(lc.batch_size, obs_dim, act_dim, device)).collect();
    let weights_header = |version: u64| WeightsHeader {
        version,
        layout_hash: layout.layout_hash(),
        learner_epoch: epoch,
        param_count: param_count as u32,
        acked_sequence: 0,
        _reserved: 0,
    };
    let lockstep = config.run.lockstep;
    // Lockstep: the batch whose updates are being done, acknowledged once they are.
    let mut ack_due: Option<u32> = None;
    if lockstep || totals.counters.updates > 0 {
        // A resumed learner serves its restored weights at once; in lockstep its first
        // acknowledgement covers every batch sent before it (a waiting actor goes on).
        let acked_sequence = if lockstep && resume { u32::MAX } else { 0 };
        broadcast_weights(&weights_tx, &mut ddpg, WeightsHeader { acked_sequence, ..weights_header(totals.counters.updates) }, &mut totals)?;
    }
    let updates_due = |env_steps: u64, stored: usize| -> u64 {
        if stored < lc.batch_size { 0 } else { (env_steps.saturating_sub(config.run.warmup) as f64 * lc.updates_per_step).floor() as u64 }
    };
    let mut interrupted = false;
    tracing::info!(env = %spec.name, algo = %config.run.algo, actors, steps = config.run.steps, "learner started");

    loop {
        if services.termination_requested() {
            interrupted = true;
            break;
        }
        while let Some(summary) = episodes_rx.receive().context("receiving episode summaries")? {
            totals.counters.episodes += 1;
            period.episodes += 1;
            period.episode_return_sum += summary.payload().episode_return;
            q_max.observe(summary.payload());
            if summary.payload().blew_up != 0 {
                totals.blown_up_episodes += 1;
                tracing::warn!(actor = summary.payload().actor_id, "an episode ended in a physics blow-up");
            }
        }
        book.collect(&results_rx, &mut log)?;

        if totals.counters.updates < updates_due(totals.counters.env_steps, replay.len()) {
            if totals.counters.env_steps >= next_baseline_at {
                totals.baseline_time += ddpg.recompute_baseline(&replay);
                totals.baselines += 1;
                // Without a row to weigh (warm-up rows left out, no other rows yet) there is no
                // baseline: look again once new rows are in rather than f steps later.
                let wait = if ddpg.algo().compatible_critic() && ddpg.baseline.is_nan() { 1 } else { lc.baseline_every };
                next_baseline_at = totals.counters.env_steps + wait;
            }
            let t0 = Instant::now();
            for batch in &mut batches {
                replay.sample_into(batch, &mut rng);
            }
            let figures = ddpg.update(&batches, &q_max);
            totals.update_time += t0.elapsed();
            totals.counters.updates += 1;
            totals.first_update.get_or_insert(t0);
            totals.last_update = Some(Instant::now());
            period.figures.record(&figures);
            if !lockstep && totals.counters.updates % lc.broadcast_every == 0 {
                broadcast_weights(&weights_tx, &mut ddpg, weights_header(totals.counters.updates), &mut totals)?;
            }
            continue;
        }
        if let Some(sequence) = ack_due.take() {
            broadcast_weights(&weights_tx, &mut ddpg, WeightsHeader { acked_sequence: sequence, ..weights_header(totals.counters.updates) }, &mut totals)?;
        }
        if totals.counters.env_steps >= config.run.steps {
            break;
        }

        let max_batches = if lockstep { 1 } else { MAX_BATCHES_PER_INGEST };
        let (rows, last_sequence) = ingest_available(&transitions_rx, &mut replay, &mut totals, &mut period, obs_dim, act_dim, epoch, max_batches)?;
        if lockstep {
            ack_due = last_sequence;
        }
        if rows == 0 {
            listener.timed_wait(|_| {}, IDLE_WAIT).map_err(|e| anyhow::anyhow!("waiting for actors: {e:?}"))?;
            continue;
        }

        if book.evals.due(totals.counters.env_steps) {
            request_eval(&requests_tx, &mut book, &mut ddpg, weights_header(totals.counters.updates), &totals, config)?;
            if lc.compat_scores {
                last_compat = Some(score_compat(&ddpg, &replay, &mut totals, &mut log, config)?);
            }
        }
        if totals.counters.env_steps >= next_log_at {
            next_log_at = (totals.counters.env_steps / lc.log_every + 1) * lc.log_every;
            let row = train_row(&mut period, &totals, replay.len(), started, ddpg.baseline, q_max.value());
            log.train(&row, book.evals.last())?;
            let _ = weights_tx.update_connections();
            let _ = requests_tx.update_connections();
        }
        if totals.counters.env_steps >= next_checkpoint_at && book.evals.pending() == 0 {
            next_checkpoint_at = (totals.counters.env_steps / lc.checkpoint_every + 1) * lc.checkpoint_every;
            let state = learner_state(&totals, epoch, started, &q_max, &ddpg, next_baseline_at, next_log_at, next_checkpoint_at, &rng, &book, &last_compat, replay);
            replay = write_checkpoint(run_dir, &ddpg, state, &mut totals)?;
        }
    }

    if !interrupted {
        if !book.evals.requested_at(totals.counters.env_steps) {
            request_eval(&requests_tx, &mut book, &mut ddpg, weights_header(totals.counters.updates), &totals, config)?;
            if lc.compat_scores {
                last_compat = Some(score_compat(&ddpg, &replay, &mut totals, &mut log, config)?);
            }
        }
        let deadline = Instant::now() + FINAL_EVAL_TIMEOUT;
        while book.evals.pending() > 0 && Instant::now() < deadline && !services.termination_requested() {
            book.collect(&results_rx, &mut log)?;
            let _ = requests_tx.update_connections();
            listener.timed_wait(|_| {}, Duration::from_millis(20)).map_err(|e| anyhow::anyhow!("waiting for the evaluator: {e:?}"))?;
        }
        if book.evals.pending() > 0 {
            tracing::warn!(pending = book.evals.pending(), "evaluations left unanswered at the end of the run");
        } else {
            let state = learner_state(&totals, epoch, started, &q_max, &ddpg, next_baseline_at, next_log_at, next_checkpoint_at, &rng, &book, &last_compat, replay);
            replay = write_checkpoint(run_dir, &ddpg, state, &mut totals)?;
        }
    } else {
        // A graceful stop (SIGINT, SIGTERM) checkpoints where it stands, so that `--resume`
        // continues from here; evaluations in flight are made good after the resume.
        let cancelled = book.evals.cancel_pending();
        book.critics.clear();
        if cancelled > 0 {
            tracing::info!(cancelled, "evaluations in flight at the stop will be made at the resume's first step");
        }
        let state = learner_state(&totals, epoch, started, &q_max, &ddpg, next_baseline_at, next_log_at, next_checkpoint_at, &rng, &book, &last_compat, replay);
        replay = write_checkpoint(run_dir, &ddpg, state, &mut totals)?;
    }
    log.finish();
    save_networks(run_dir, &ddpg, &replay)?;

    let wall_s = started.elapsed().as_secs_f64();
    let counts = SupervisorCounts::read(run_dir);
    let summary = Summary {
        env: spec.name.clone(),
        algo: config.run.algo.to_string(),
        seed: config.run.seed,
        obs_dim,
        act_dim,
        actors,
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
        learner_epoch: epoch,
        checkpoints_written: totals.checkpoints,
        mean_checkpoint_s: if totals.checkpoints > 0 { totals.checkpoint_time.as_secs_f64() / totals.checkpoints as f64 } else { 0.0 },
        mean_broadcast_us: if totals.broadcasts > 0 { totals.broadcast_time.as_secs_f64() * 1e6 / totals.broadcasts as f64 } else { 0.0 },
        broadcasts: totals.broadcasts,
        completed: !interrupted,
        q_max: q_max.value(),
        overestimation_share_above_max: book.overestimation.share_above_max(),
        overestimation_peak_excess_pct: book.overestimation.peak_excess_pct(),
        baseline_recomputations: totals.baselines,
        baseline_share_of_time: totals.baseline_time.as_secs_f64() / wall_s,
        mean_baseline_ms: if totals.baselines > 0 { totals.baseline_time.as_secs_f64() * 1e3 / totals.baselines as f64 } else { 0.0 },
        cka: last_compat.as_ref().map_or(f64::NAN, |s| s.cka),
        nbs: last_compat.as_ref().map_or(f64::NAN, |s| s.nbs),
        compat_share_of_time: totals.compat_time.as_secs_f64() / wall_s,
        mean_compat_s: if totals.compat_scores > 0 { totals.compat_time.as_secs_f64() / totals.compat_scores as f64 } else { 0.0 },
    };
    metrics::write_summary(run_dir, &summary)?;
    tracing::info!(
        env_steps = summary.env_steps,
        updates = summary.updates,
        best = summary.best_mean_test_return,
        wall_s = format!("{wall_s:.1}"),
        "learner finished"
    );
    Ok(summary)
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

/// The checkpointable state of the learner (the replay buffer moves in and comes back out of
/// [`write_checkpoint`], so it is not copied).
#[allow(clippy::too_many_arguments)]
fn learner_state(
    totals: &Totals,
    epoch: u32,
    started: Instant,
    q_max: &QMax,
    ddpg: &Ddpg,
    next_baseline_at: u64,
    next_log_at: u64,
    next_checkpoint_at: u64,
    rng: &ChaCha8Rng,
    book: &EvalBook,
    last_compat: &Option<compat::Scores>,
    replay: ReplayBuffer,
) -> LearnerState {
    let empty = checkpoint::OptimizerState { step: 0, exp_avg: Vec::new(), exp_avg_sq: Vec::new() };
    LearnerState {
        counters: totals.counters.clone(),
        epoch,
        wall_s: started.elapsed().as_secs_f64(),
        q_max: *q_max,
        baseline: ddpg.baseline,
        next_baseline_at,
        next_log_at,
        next_checkpoint_at,
        rng: rng.clone(),
        evaluations: book.evals.clone(),
        overestimation: book.overestimation.clone(),
        last_compat: last_compat.clone(),
        actor_opt: empty.clone(),
        critic_opt: empty,
        replay,
        network_crcs: Vec::new(),
    }
}

/// Writes a checkpoint; hands the replay buffer back.
fn write_checkpoint(run_dir: &Path, ddpg: &Ddpg, state: LearnerState, totals: &mut Totals) -> Result<ReplayBuffer> {
    let t0 = Instant::now();
    let env_steps = state.counters.env_steps;
    let mut state = state;
    let dir = checkpoint::write(run_dir, ddpg, &mut state)?;
    totals.checkpoint_time += t0.elapsed();
    totals.checkpoints += 1;
    tracing::info!(env_steps, checkpoint = %dir.display(), seconds = format!("{:.2}", t0.elapsed().as_secs_f64()), "checkpoint written");
    Ok(state.replay)
}

/// Appends a line to `resumes.jsonl`: which checkpoint a learner epoch resumed from.
fn record_resume(run_dir: &Path, epoch: u32, dir: &Path, state: &LearnerState) -> Result<()> {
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

/// The actor-critic compatibility scores on the replay buffer, written to compat.csv.
fn score_compat(ddpg: &Ddpg, replay: &ReplayBuffer, totals: &mut Totals, log: &mut RunLog, config: &RunConfig) -> Result<compat::Scores> {
    let t0 = Instant::now();
    let lc = &config.learner;
    let seed = config.run.seed ^ totals.counters.env_steps;
    let rows = compat::sample_rows(replay, lc.compat_samples, seed);
    // The scores run on the CPU (their count sketch lives there): snapshots of networks elsewhere.
    let snapshot = (ddpg.device() != Device::Cpu).then(|| (ddpg.actor.duplicate_on(Device::Cpu), ddpg.critic.duplicate_on(Device::Cpu)));
    let (actor, critic) = snapshot.as_ref().map_or((&ddpg.actor, &ddpg.critic), |(a, c)| (a, c));
    let scores = compat::actor_critic_scores(actor, critic, replay, &rows, lc.compat_buckets, seed);
    let seconds = t0.elapsed().as_secs_f64();
    totals.compat_time += t0.elapsed();
    totals.compat_scores += 1;
    log.compat(&CompatRow { env_steps: totals.counters.env_steps, updates: totals.counters.updates, samples: rows.len(), seconds, scores: scores.clone() })?;
    Ok(scores)
}

/// Writes the final networks (safetensors) and the replay buffer's rows to `run_dir/networks`,
/// for offline compatibility scores and for replaying the trained policy.
fn save_networks(run_dir: &Path, ddpg: &Ddpg, replay: &ReplayBuffer) -> Result<()> {
    let dir = run_dir.join("networks");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    ddpg.actor.mlp.save(&dir.join("actor.safetensors"))?;
    ddpg.critic.mlp.save(&dir.join("critic.safetensors"))?;
    ddpg.actor_target.mlp.save(&dir.join("actor_target.safetensors"))?;
    ddpg.critic_target.mlp.save(&dir.join("critic_target.safetensors"))?;
    let path = dir.join("replay.safetensors");
    tch::Tensor::write_safetensors(&[("rows", replay.rows_tensor())], &path).map_err(|e| anyhow::anyhow!("saving {}: {e}", path.display()))?;
    Ok(())
}

/// Sends the current actor's weights to the actors behind `header`, timed and counted.
fn broadcast_weights(tx: &SlicePublisher<WeightsHeader>, ddpg: &mut Ddpg, header: WeightsHeader, totals: &mut Totals) -> Result<()> {
    let t0 = Instant::now();
    publish(tx, header, ddpg.actor.broadcast_values())?;
    totals.broadcast_time += t0.elapsed();
    totals.broadcasts += 1;
    Ok(())
}

/// Publishes `params` behind `header` on a latest-value slice service.
fn publish<H: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend + Default>(tx: &SlicePublisher<H>, header: H, params: &[f32]) -> Result<()> {
    let mut sample = tx.loan_slice_uninit(params.len()).map_err(|e| anyhow::anyhow!("loaning a sample: {e:?}"))?;
    *sample.user_header_mut() = header;
    sample.write_from_slice(params).send().map_err(|e| anyhow::anyhow!("sending: {e:?}"))?;
    Ok(())
}

/// Sends a snapshot of the current actor to the evaluator, keeping a snapshot of the critic
/// to compare with the returns the test episodes will see.
fn request_eval(
    tx: &SlicePublisher<EvalRequestHeader>,
    book: &mut EvalBook,
    ddpg: &mut Ddpg,
    weights: WeightsHeader,
    totals: &Totals,
    config: &RunConfig,
) -> Result<()> {
    let request_id = book.evals.request(totals.counters.env_steps, totals.counters.updates);
    book.critics.insert(request_id, ddpg.critic.duplicate_on(Device::Cpu));
    let header = EvalRequestHeader {
        request_id,
        env_steps: totals.counters.env_steps,
        updates: totals.counters.updates,
        weights,
        episodes: config.run.eval_episodes,
        _reserved: 0,
    };
    publish(tx, header, ddpg.actor.broadcast_values())
}

/// Closes a logging period into a train.csv row (its figures read from the tensors here, once).
fn train_row(period: &mut Period, totals: &Totals, replay_size: usize, started: Instant, baseline: f64, q_max: f64) -> TrainRow {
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
        baseline,
        rate_mean: rates.map_or(f64::NAN, |r| r.mean),
        rate_min: rates.map_or(f64::NAN, |r| r.min),
        rate_max: rates.map_or(f64::NAN, |r| r.max),
        rate_clipped_low: rates.map_or(f64::NAN, |r| r.clipped_low),
        rate_clipped_high: rates.map_or(f64::NAN, |r| r.clipped_high),
        warmup_share: figures.warmup_share,
        q_max,
        target_clipped_share: figures.target_clipped_share,
    };
    period.restart();
    row
}
