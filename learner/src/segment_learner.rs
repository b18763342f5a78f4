//! The on-policy learner process's loop (A2C, PPO): take the actors' segments, train only on
//! those the current policy made, update once every actor has sent its segment of the
//! iteration, broadcast the new weights (the actors wait for them), ask the evaluator for test
//! episodes, and write the run's metrics and checkpoints.
//!
//! Versions: the weights the actors act with are version `iterations + 1` (the initial
//! networks are version 1, sent at the start, so the actors act with the policy from their
//! first step: there is no warm-up). A segment of version v from this learner epoch is fresh
//! while `iterations + 1 - v <= max_policy_lag` (`[a2c]`/`[ppo]`, default 0: only the current
//! version); any other is refused and counted, its steps still counted as drawn. An iteration
//! ends once as many segments as there are actors have arrived, fresh or not, so that an actor
//! whose segment was refused is never left waiting for weights that would not come.

use crate::algorithms::rollout::Rollout;
use crate::algorithms::{self, OnPolicy};
use crate::checkpoint::{self, Counters, LearnerState};
use crate::learner::{EvalBook, Ports, publish, record_resume, save_networks};
use crate::metrics::{OnPolicySummary, OnPolicyTrainRow, RunLog, SupervisorCounts};
use crate::overestimation::Estimator;
use crate::q_max::QMax;
use crate::replay::ReplayBuffer;
use crate::schedule::Schedule;
use anyhow::{Context, Result};
use cocrit_protocol::messages::{EvalRequestHeader, SegmentHeader, SegmentStep, WeightsHeader};
use cocrit_protocol::services::RunServices;
use cocrit_protocol::{ActorLayout, Algo, EnvShape, RunConfig};
use iceoryx2::port::update_connections::UpdateConnections;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::time::{Duration, Instant};
use tch::{Device, Kind};

/// How long an idle learner sleeps before looking at its queues again, at most.
const IDLE_WAIT: Duration = Duration::from_millis(2);
/// Refused segments reported in the log one by one (the rest are counted).
const REPORTED_REFUSALS: u64 = 10;

/// The rollout being gathered: the fresh segments' steps, and how many segments of the
/// iteration have arrived.
#[derive(Debug, Default)]
struct Gathering {
    segments: Vec<Vec<f32>>,
    arrived: usize,
}

/// Sums over one logging period.
#[derive(Debug)]
struct Period {
    start: Instant,
    env_steps: u64,
    lag_sum: f64,
    fresh_segments: u64,
    waited_us: u64,
    episode_return_sum: f64,
    episodes: u64,
    iterations: u64,
    /// Sums of the iterations' figures: policy loss, value loss, entropy, approx KL, clip
    /// fraction, gradient norm, mean V(s).
    figures: [f64; 7],
}

impl Period {
    fn start() -> Self {
        Self { start: Instant::now(), env_steps: 0, lag_sum: 0.0, fresh_segments: 0, waited_us: 0, episode_return_sum: 0.0, episodes: 0, iterations: 0, figures: [0.0; 7] }
    }
}

/// This learner process's counts and timings (the run's counters are checkpointed apart).
#[derive(Debug, Default)]
struct Totals {
    gradient_steps: u64,
    fresh_segments: u64,
    stale_segments: u64,
    invalid_segments: u64,
    waited_us: u64,
    update_time: Duration,
    broadcast_time: Duration,
    broadcasts: u64,
    checkpoints: u64,
    blown_up_episodes: u64,
}

/// Runs the on-policy learner of the run in `run_dir` to completion; with `resume`, from the
/// run's newest valid checkpoint.
pub fn run(run_dir: &Path, config: &RunConfig, epoch: u32, resume: bool) -> Result<OnPolicySummary> {
    let mut learner = SegmentLearner::start(run_dir, config, epoch, resume)?;
    let interrupted = learner.train()?;
    learner.finish(interrupted)
}

struct SegmentLearner<'a> {
    run_dir: &'a Path,
    config: &'a RunConfig,
    epoch: u32,
    started: Instant,
    env: EnvShape,
    layout: ActorLayout,
    actors: usize,
    segment_steps: usize,
    max_policy_lag: u64,
    gae_lambda: f64,
    algo: Box<dyn OnPolicy>,
    rng: ChaCha8Rng,
    counters: Counters,
    gathering: Gathering,
    book: EvalBook,
    totals: Totals,
    period: Period,
    log_schedule: Schedule,
    checkpoint_schedule: Schedule,
    log: RunLog,
    ports: Ports<SegmentHeader>,
}

impl<'a> SegmentLearner<'a> {
    /// Builds the networks and ports, restores the newest checkpoint when resuming, and
    /// broadcasts the weights the actors start with.
    fn start(run_dir: &'a Path, config: &'a RunConfig, epoch: u32, resume: bool) -> Result<Self> {
        let mut started = Instant::now();
        let env = crate::env_shape(config)?;
        let (obs_dim, act_dim) = (env.obs_dim, env.act_dim);
        let lc = &config.learner;
        let layout = config.actor_layout(obs_dim, act_dim);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let actors = config.run.actors.resolve(cores);
        let (segment_steps, max_policy_lag) = config.on_policy_segments().with_context(|| format!("{} is not an on-policy algorithm", config.run.algo))?;
        let gae_lambda = if config.run.algo == Algo::A2c { config.a2c.gae_lambda } else { config.ppo.gae_lambda };
        crate::denormals::flush_to_zero();
        tch::set_num_threads(lc.threads as i32);
        tch::manual_seed(config.run.seed as i64);
        let device = crate::device::resolve(lc.device)?;
        let ports = Ports::open(run_dir, layout.param_count(), RunServices::segments)?;
        let mut algo = algorithms::build_on_policy(device, layout, config)?;
        let restored = if resume { checkpoint::newest_valid(run_dir)? } else { None };
        let mut learner_state = None;
        let log = match restored {
            Some((dir, state)) => {
                checkpoint::restore(&dir, algo.nets_mut(), config.run.algo.name(), &state)?;
                let log = RunLog::resume(run_dir, config.run.steps, false, state.counters.env_steps, &state.evaluations.rows)?;
                record_resume(run_dir, epoch, &dir, &state)?;
                tracing::info!(checkpoint = %dir.display(), env_steps = state.counters.env_steps, iterations = state.counters.updates, "resumed");
                started = Instant::now().checked_sub(Duration::from_secs_f64(state.wall_s)).unwrap_or(started);
                learner_state = Some(state);
                log
            }
            None => {
                if resume {
                    tracing::warn!("no valid checkpoint to resume from: starting the run afresh");
                }
                RunLog::create(run_dir, config.run.steps, false)?
            }
        };
        let mut learner = Self {
            run_dir,
            config,
            epoch,
            started,
            env,
            layout,
            actors,
            segment_steps,
            max_policy_lag,
            gae_lambda,
            algo,
            rng: ChaCha8Rng::seed_from_u64(config.run.seed ^ 0x006c_6561_726e_6572),
            counters: Counters::default(),
            gathering: Gathering::default(),
            book: EvalBook::new(config.run.eval_every, obs_dim, act_dim),
            totals: Totals::default(),
            period: Period::start(),
            log_schedule: Schedule::new(lc.log_every, lc.log_every),
            checkpoint_schedule: Schedule::new(lc.checkpoint_every, lc.checkpoint_every),
            log,
            ports,
        };
        if let Some(state) = learner_state {
            learner.counters = state.counters;
            learner.rng = state.rng;
            learner.book.evals = state.evaluations;
            learner.book.overestimation = state.overestimation;
            learner.log_schedule.next_at = state.next_log_at;
            learner.checkpoint_schedule.next_at = state.next_checkpoint_at;
        }
        learner.broadcast()?;
        tracing::info!(env = %learner.env.name, algo = %config.run.algo, actors, segment_steps, max_policy_lag, steps = config.run.steps, "on-policy learner started");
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
            if self.gathering.arrived >= self.actors {
                self.update()?;
                continue;
            }
            if self.counters.env_steps >= self.config.run.steps {
                return Ok(false);
            }
            if !self.ingest()? {
                self.ports.wait(IDLE_WAIT)?;
                continue;
            }
            if self.book.evals.due(self.counters.env_steps) {
                self.evaluate()?;
            }
            self.log_if_due()?;
            self.checkpoint_if_due()?;
        }
    }

    /// The version of the weights the actors act with now.
    fn version(&self) -> u64 {
        self.counters.updates + 1
    }

    /// Takes every episode summary that has arrived.
    fn take_episodes(&mut self) -> Result<()> {
        while let Some(summary) = self.ports.episodes.receive().context("receiving episode summaries")? {
            let episode = summary.payload();
            self.counters.episodes += 1;
            self.period.episodes += 1;
            self.period.episode_return_sum += episode.episode_return;
            if episode.blew_up != 0 {
                self.totals.blown_up_episodes += 1;
                tracing::warn!(actor = episode.actor_id, "an episode ended in a physics blow-up");
            }
        }
        Ok(())
    }

    /// Takes the queued segments: validated, then kept if fresh, else refused and counted.
    /// Returns whether any arrived.
    fn ingest(&mut self) -> Result<bool> {
        let mut any = false;
        while let Some(sample) = self.ports.input.receive().context("receiving segments")? {
            any = true;
            self.gathering.arrived += 1;
            let header: SegmentHeader = *sample.user_header();
            let (obs_dim, act_dim) = (self.env.obs_dim, self.env.act_dim);
            let checked = header.validate(sample.payload(), obs_dim, act_dim, self.segment_steps);
            let lag = self.version().checked_sub(header.policy_version).filter(|&lag| header.learner_epoch == self.epoch && lag <= self.max_policy_lag);
            let fresh = match (&checked, lag) {
                (Ok(_), Some(_)) => Some(sample.payload().to_vec()),
                _ => None,
            };
            let received_steps = (sample.payload().len() / SegmentStep::width(obs_dim, act_dim)) as u64;
            drop(sample);
            let steps = match checked {
                Ok(steps) => steps as u64,
                Err(e) => {
                    self.totals.invalid_segments += 1;
                    self.refuse(received_steps, &format!("invalid: {e}"));
                    continue;
                }
            };
            self.counters.env_steps += steps;
            self.period.env_steps += steps;
            self.period.waited_us += header.waited_us;
            self.totals.waited_us += header.waited_us;
            match (fresh, lag) {
                (Some(rows), Some(lag)) => {
                    self.gathering.segments.push(rows);
                    self.counters.lag_sum += lag as f64;
                    self.counters.lag_batches += 1;
                    self.period.lag_sum += lag as f64;
                    self.period.fresh_segments += 1;
                    self.totals.fresh_segments += 1;
                }
                _ => {
                    self.totals.stale_segments += 1;
                    let why = format!(
                        "stale: version {} of learner epoch {}, the learner is at version {} of epoch {} and allows a lag of {}",
                        header.policy_version,
                        header.learner_epoch,
                        self.version(),
                        self.epoch,
                        self.max_policy_lag
                    );
                    self.refuse(steps, &why);
                }
            }
            if self.gathering.arrived >= self.actors {
                break;
            }
        }
        Ok(any)
    }

    /// Counts a refused segment's steps, and reports the first few.
    fn refuse(&mut self, steps: u64, why: &str) {
        self.counters.rejected_transitions += steps;
        if self.totals.stale_segments + self.totals.invalid_segments <= REPORTED_REFUSALS {
            tracing::warn!(steps, "refused a segment, {why}");
        }
    }

    /// One iteration: the update over the fresh segments (none: no update, the weights stay),
    /// then the next version's broadcast.
    fn update(&mut self) -> Result<()> {
        let t0 = Instant::now();
        let segments = std::mem::take(&mut self.gathering.segments);
        self.gathering.arrived = 0;
        if !segments.is_empty() {
            let device = self.algo.nets().actor.device();
            let rollout = Rollout::new(segments.iter().map(Vec::as_slice), self.env.obs_dim, self.env.act_dim, self.config.learner.gamma, self.gae_lambda, device);
            let figures = self.algo.update(&rollout, &mut self.rng);
            let read = |t: Option<&tch::Tensor>| t.map_or(f64::NAN, |t| t.double_value(&[]));
            let values = [
                read(Some(&figures.policy_loss)),
                read(Some(&figures.value_loss)),
                read(Some(&figures.entropy)),
                read(figures.approx_kl.as_ref()),
                read(figures.clip_fraction.as_ref()),
                read(Some(&figures.grad_norm)),
                rollout.values.mean(Kind::Double).double_value(&[]),
            ];
            for (sum, v) in self.period.figures.iter_mut().zip(values) {
                *sum += v;
            }
            self.period.iterations += 1;
            self.totals.gradient_steps += figures.gradient_steps;
        }
        self.counters.updates += 1;
        self.totals.update_time += t0.elapsed();
        self.broadcast()
    }

    fn weights_header(&self) -> WeightsHeader {
        WeightsHeader { version: self.version(), layout_hash: self.layout.layout_hash(), learner_epoch: self.epoch, param_count: self.layout.param_count() as u32, acked_sequence: 0, _reserved: 0 }
    }

    /// Sends the current version's weights (actor, then value network) to the actors.
    fn broadcast(&mut self) -> Result<()> {
        let t0 = Instant::now();
        let header = self.weights_header();
        publish(&self.ports.weights, header, self.algo.nets_mut().broadcast_values())?;
        self.ports.wake_actors();
        self.totals.broadcast_time += t0.elapsed();
        self.totals.broadcasts += 1;
        Ok(())
    }

    /// Sends the current policy to the evaluator, keeping its value network for the probe.
    fn evaluate(&mut self) -> Result<()> {
        let (env_steps, updates) = (self.counters.env_steps, self.counters.updates);
        let request_id = self.book.evals.request(env_steps, updates);
        self.book.critics.insert(request_id, Estimator::Value(self.algo.nets().value.duplicate_on(Device::Cpu)));
        let header = EvalRequestHeader { request_id, env_steps, updates, weights: self.weights_header(), episodes: self.config.run.eval_episodes, _reserved: 0 };
        publish(&self.ports.eval_requests, header, self.algo.nets_mut().broadcast_values())
    }

    /// A train.csv row once a logging period is over.
    fn log_if_due(&mut self) -> Result<()> {
        let env_steps = self.counters.env_steps;
        if !self.log_schedule.due(env_steps) {
            return Ok(());
        }
        self.log_schedule.advance_aligned(env_steps);
        let p = &self.period;
        let dt = p.start.elapsed().as_secs_f64().max(1e-9);
        let mean = |k: usize| if p.iterations > 0 { p.figures[k] / p.iterations as f64 } else { f64::NAN };
        let row = OnPolicyTrainRow {
            env_steps,
            updates: self.counters.updates,
            gradient_steps: self.totals.gradient_steps,
            wall_s: self.started.elapsed().as_secs_f64(),
            env_steps_per_s: p.env_steps as f64 / dt,
            updates_per_s: p.iterations as f64 / dt,
            policy_lag: if p.fresh_segments > 0 { p.lag_sum / p.fresh_segments as f64 } else { f64::NAN },
            policy_loss: mean(0),
            value_loss: mean(1),
            entropy: mean(2),
            approx_kl: mean(3),
            clip_fraction: mean(4),
            grad_norm: mean(5),
            mean_value: mean(6),
            episodes: self.counters.episodes,
            train_return: if p.episodes > 0 { p.episode_return_sum / p.episodes as f64 } else { f64::NAN },
            rejected_steps: self.counters.rejected_transitions,
            actor_waiting_share: (p.waited_us as f64 * 1e-6 / (dt * self.actors as f64)).min(1.0),
        };
        self.log.on_policy_train(&row, self.book.evals.last())?;
        self.period = Period::start();
        let _ = self.ports.weights.update_connections();
        let _ = self.ports.eval_requests.update_connections();
        Ok(())
    }

    /// A checkpoint once one is due and no evaluation is in flight.
    fn checkpoint_if_due(&mut self) -> Result<()> {
        let env_steps = self.counters.env_steps;
        if self.checkpoint_schedule.due(env_steps) && self.book.evals.pending() == 0 {
            self.checkpoint_schedule.advance_aligned(env_steps);
            self.write_checkpoint()?;
        }
        Ok(())
    }

    /// Writes the networks, optimizers, counters, generator and evaluations. The segments
    /// being gathered are not kept: a resumed learner is a new epoch, whose actors send anew.
    fn write_checkpoint(&mut self) -> Result<()> {
        let t0 = Instant::now();
        let mut state = LearnerState {
            algo: self.config.run.algo.name().into(),
            counters: self.counters.clone(),
            epoch: self.epoch,
            wall_s: self.started.elapsed().as_secs_f64(),
            q_max: QMax::default(),
            next_refresh_at: 0,
            next_log_at: self.log_schedule.next_at,
            next_checkpoint_at: self.checkpoint_schedule.next_at,
            rng: self.rng.clone(),
            evaluations: self.book.evals.clone(),
            overestimation: self.book.overestimation.clone(),
            last_compat: None,
            scalars: Vec::new(),
            optimizers: Vec::new(),
            replay: ReplayBuffer::new(0, self.env.obs_dim, self.env.act_dim),
            network_crcs: Vec::new(),
        };
        let dir = checkpoint::write(self.run_dir, self.algo.nets(), &mut state)?;
        self.totals.checkpoints += 1;
        tracing::info!(env_steps = state.counters.env_steps, checkpoint = %dir.display(), seconds = format!("{:.2}", t0.elapsed().as_secs_f64()), "checkpoint written");
        Ok(())
    }

    /// The end of the run: the final evaluation and checkpoint (or, after a stop request, a
    /// checkpoint where it stands), the final networks and the summary.
    fn finish(mut self, interrupted: bool) -> Result<OnPolicySummary> {
        if !interrupted {
            if !self.book.evals.requested_at(self.counters.env_steps) {
                self.evaluate()?;
            }
            if self.book.await_answers(&self.ports, &mut self.log)? {
                self.write_checkpoint()?;
            }
        } else {
            self.book.evals.cancel_pending();
            self.book.critics.clear();
            self.write_checkpoint()?;
        }
        self.log.finish();
        save_networks(self.run_dir, self.algo.nets(), None)?;
        let summary = self.summary(interrupted);
        crate::metrics::write_summary(self.run_dir, &summary)?;
        tracing::info!(env_steps = summary.env_steps, iterations = summary.updates, best = summary.best_mean_test_return, wall_s = format!("{:.1}", summary.wall_s), "learner finished");
        Ok(summary)
    }

    fn summary(&self, interrupted: bool) -> OnPolicySummary {
        let (totals, counters, book) = (&self.totals, &self.counters, &self.book);
        let wall_s = self.started.elapsed().as_secs_f64();
        let counts = SupervisorCounts::read(self.run_dir);
        OnPolicySummary {
            env: self.env.name.clone(),
            algo: self.config.run.algo.to_string(),
            seed: self.config.run.seed,
            obs_dim: self.env.obs_dim,
            act_dim: self.env.act_dim,
            actors: self.actors,
            env_steps: counters.env_steps,
            updates: counters.updates,
            gradient_steps: totals.gradient_steps,
            episodes: counters.episodes,
            wall_s,
            best_mean_test_return: book.evals.best().unwrap_or(f64::NAN),
            final_mean_test_return: book.evals.last().unwrap_or(f64::NAN),
            evaluations: book.evals.rows.len(),
            env_steps_per_s: counters.env_steps as f64 / wall_s,
            updates_per_s: counters.updates as f64 / wall_s,
            gradient_steps_per_update_s: totals.gradient_steps as f64 / totals.update_time.as_secs_f64().max(1e-9),
            mean_policy_lag: if counters.lag_batches > 0 { counters.lag_sum / counters.lag_batches as f64 } else { 0.0 },
            fresh_segments: totals.fresh_segments,
            stale_segments: totals.stale_segments,
            invalid_segments: totals.invalid_segments,
            rejected_steps: counters.rejected_transitions,
            actor_waiting_share: (totals.waited_us as f64 * 1e-6 / (wall_s * self.actors as f64)).min(1.0),
            actor_restarts: counts.actor_restarts,
            evaluator_restarts: counts.evaluator_restarts,
            learner_restarts: counts.learner_restarts,
            dead_nodes_cleaned: counts.dead_nodes_cleaned,
            blown_up_episodes: totals.blown_up_episodes,
            learner_epoch: self.epoch,
            checkpoints_written: totals.checkpoints,
            mean_broadcast_us: if totals.broadcasts > 0 { totals.broadcast_time.as_secs_f64() * 1e6 / totals.broadcasts as f64 } else { 0.0 },
            broadcasts: totals.broadcasts,
            completed: !interrupted,
            overestimation_share_above_max: book.overestimation.share_above_max(),
            overestimation_peak_excess_pct: book.overestimation.peak_excess_pct(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::config::ActorCount;
    use cocrit_protocol::RunNamespace;
    use cocrit_protocol::services;

    /// Sends one segment of `header.steps` mid-episode steps (end flags 0, every other value
    /// 0.25) with `header`'s stamps from `tx`.
    fn send(tx: &services::SlicePublisher<SegmentHeader>, header: SegmentHeader, o: usize, a: usize) {
        let width = SegmentStep::width(o, a);
        let rows: Vec<f32> = (0..header.steps as usize * width).map(|i| if [o + a + 1, o + a + 2].contains(&(i % width)) { 0.0 } else { 0.25 }).collect();
        let mut sample = tx.loan_slice_uninit(rows.len()).unwrap();
        *sample.user_header_mut() = header;
        assert_eq!(sample.write_from_slice(&rows).send().unwrap(), 1, "delivered to the learner");
    }

    #[test]
    fn only_the_current_versions_segments_are_kept_and_stale_ones_are_refused_and_counted() {
        let _generator = crate::test_generator::hold();
        let dir = std::env::temp_dir().join(format!("cocrit-segment-learner-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut config = RunConfig::default();
        (config.run.algo, config.run.actors, config.learner.hidden, config.ppo.segment_steps) = (Algo::Ppo, ActorCount::Fixed(4), 8, 3);
        let mut learner = SegmentLearner::start(&dir, &config, 2, false).unwrap();
        assert_eq!(learner.version(), 1, "the initial networks are version 1");
        let (o, a) = (learner.env.obs_dim, learner.env.act_dim);
        let width = SegmentStep::width(o, a);

        let actor = RunServices::new(RunNamespace::for_run_dir(&dir).unwrap(), "actor-0").unwrap();
        let tx = services::blocking_slice_publisher(&actor.segments().unwrap(), 3 * width).unwrap();
        let stamp = |policy_version, learner_epoch, steps| SegmentHeader { policy_version, learner_epoch, actor_id: 0, steps, obs_dim: o as u32, act_dim: a as u32, sequence: 1, waited_us: 500 };
        assert!(!learner.ingest().unwrap(), "nothing sent yet");
        // Fresh (version 1 of epoch 2), then one of a replaced learner's epoch, then a newer
        // version than the learner's own, one at a time through the one-deep queue.
        for (header, fresh) in [(stamp(1, 2, 3), true), (stamp(1, 1, 3), false), (stamp(2, 2, 2), false)] {
            send(&tx, header, o, a);
            assert!(learner.ingest().unwrap());
            assert_eq!(learner.gathering.segments.len(), 1, "{header:?} fresh: {fresh}");
        }
        assert_eq!((learner.totals.fresh_segments, learner.totals.stale_segments, learner.totals.invalid_segments), (1, 2, 0));
        assert_eq!((learner.counters.env_steps, learner.counters.rejected_transitions), (8, 5), "refused steps are counted as drawn and as rejected");
        assert_eq!(learner.gathering.arrived, 3);

        // The fourth actor's segment completes the iteration: the update, version 2.
        send(&tx, stamp(1, 2, 3), o, a);
        assert!(learner.ingest().unwrap());
        learner.update().unwrap();
        assert_eq!((learner.version(), learner.gathering.arrived, learner.gathering.segments.len()), (2, 0, 0));
        assert_eq!(learner.totals.gradient_steps, 10, "10 epochs of one minibatch of 6 rows");
        // Now version 1 is one behind: stale at the default lag of 0, fresh with a lag of 1.
        send(&tx, stamp(1, 2, 3), o, a);
        learner.ingest().unwrap();
        assert_eq!(learner.totals.stale_segments, 3);
        learner.max_policy_lag = 1;
        send(&tx, stamp(1, 2, 3), o, a);
        learner.ingest().unwrap();
        assert_eq!((learner.totals.stale_segments, learner.totals.fresh_segments, learner.counters.lag_sum), (3, 3, 1.0));
        // A segment that fails validation (too long) is refused as invalid.
        let long = SegmentHeader { steps: 4, ..stamp(2, 2, 4) };
        let tx_long = services::blocking_slice_publisher(&actor.segments().unwrap(), 4 * width).unwrap();
        drop(tx);
        assert!(!learner.ingest().unwrap(), "the learner connects to the new publisher");
        send(&tx_long, long, o, a);
        learner.ingest().unwrap();
        assert_eq!((learner.totals.invalid_segments, learner.counters.rejected_transitions), (1, 5 + 3 + 4));
        drop(learner);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
