//! The on-policy data path (A2C, PPO): take the actors' segments, train only on those the
//! current policy made, update once every actor has sent its segment of the iteration, and
//! broadcast the new weights (the actors wait for them).
//!
//! Versions: the weights the actors act with are version `iterations + 1` (the initial
//! networks are version 1, sent at the start, so the actors act with the policy from their
//! first step: there is no warm-up). A segment of version v from this learner epoch is fresh
//! while `iterations + 1 - v <= max_policy_lag` (`[a2c]`/`[ppo]`, default 0: only the current
//! version); any other is refused and counted, its steps still counted as drawn. An iteration
//! ends once as many segments as there are actors have arrived, fresh or not, so that an actor
//! whose segment was refused is never left waiting for weights that would not come.

use super::DataPath;
use crate::algorithms::rollout::Rollout;
use crate::algorithms::settings::AlgorithmSettings;
use crate::algorithms::{self, Checkpointed, OnPolicy};
use crate::checkpoint::DataPathState;
use crate::metrics::{OnPolicySummary, OnPolicyTrainRow, SupervisorCounts};
use crate::overestimation::Estimator;
use crate::shell::{Ending, Ports, Shell};
use anyhow::{Context, Result};
use cocrit_protocol::messages::{SegmentHeader, SegmentStep};
use cocrit_protocol::{ActorLayout, RunConfig};
use std::path::Path;
use std::time::Instant;
use tch::{Device, Kind};

/// Refused segments reported in the log one by one (the rest are counted).
const REPORTED_REFUSALS: u64 = 10;

/// The rollout being gathered: the fresh segments' steps, and how many segments of the
/// iteration have arrived.
#[derive(Debug, Default)]
struct Gathering {
    segments: Vec<Vec<f32>>,
    arrived: usize,
}

/// This path's sums over one logging period (the shell keeps the steps, lags and returns).
#[derive(Debug, Default)]
struct Period {
    waited_us: u64,
    iterations: u64,
    /// Sums of the iterations' figures: policy loss, value loss, entropy, approx KL, clip
    /// fraction, gradient norm, mean V(s).
    figures: [f64; 7],
}

/// This path's counts in this learner process.
#[derive(Debug, Default)]
struct Totals {
    gradient_steps: u64,
    fresh_segments: u64,
    stale_segments: u64,
    invalid_segments: u64,
    waited_us: u64,
}

/// The on-policy path: its algorithm, freshness rule and the iteration being gathered.
pub struct SegmentPath {
    algo: Box<dyn OnPolicy>,
    segment_steps: usize,
    max_policy_lag: u64,
    gae_lambda: f64,
    gathering: Gathering,
    period: Period,
    totals: Totals,
}

impl SegmentPath {
    /// The path of the on-policy algorithm `config.run.algo` names, freshly initialized (from
    /// tch's generator: seed it first) for the actor `layout`.
    pub fn new(device: Device, layout: ActorLayout, config: &RunConfig) -> Result<Self> {
        let settings = AlgorithmSettings::of(config)?;
        let (segment_steps, max_policy_lag) = settings.acting().on_policy_segments().with_context(|| format!("{} is not an on-policy algorithm", config.run.algo))?;
        let gae_lambda = settings.gae_lambda().with_context(|| format!("{} has no GAE lambda", config.run.algo))?;
        Ok(Self {
            algo: algorithms::build_on_policy(device, layout, config)?,
            segment_steps,
            max_policy_lag,
            gae_lambda,
            gathering: Gathering::default(),
            period: Period::default(),
            totals: Totals::default(),
        })
    }

    /// Counts a refused segment's steps, and reports the first few.
    fn refuse<X: Ports>(&self, shell: &mut Shell<X>, steps: u64, why: &str) {
        shell.counters.rejected_transitions += steps;
        if self.totals.stale_segments + self.totals.invalid_segments <= REPORTED_REFUSALS {
            tracing::warn!(steps, "refused a segment, {why}");
        }
    }

    /// One iteration: the update over the fresh segments (none: no update, the weights stay),
    /// then the next version's broadcast.
    fn update<X: Ports>(&mut self, shell: &mut Shell<X>) -> Result<()> {
        let t0 = Instant::now();
        let segments = std::mem::take(&mut self.gathering.segments);
        self.gathering.arrived = 0;
        if !segments.is_empty() {
            let device = self.algo.nets().actor.device();
            let (obs_dim, act_dim) = (shell.env.obs_dim, shell.env.act_dim);
            let rollout = Rollout::new(segments.iter().map(Vec::as_slice), obs_dim, act_dim, shell.config.learner.gamma, self.gae_lambda, device);
            let figures = self.algo.update(&rollout, &mut shell.rng);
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
        shell.counters.updates += 1;
        shell.totals.update_time += t0.elapsed();
        shell.broadcast(self, 0)
    }
}

impl DataPath for SegmentPath {
    type Input = SegmentHeader;
    type Summary = OnPolicySummary;

    fn algorithm(&self) -> &dyn Checkpointed {
        self.algo.nets()
    }

    fn algorithm_mut(&mut self) -> &mut dyn Checkpointed {
        self.algo.nets_mut()
    }

    /// The actor's weights, then the value network's.
    fn weights(&mut self) -> &[f32] {
        self.algo.nets_mut().broadcast_values()
    }

    /// The version the actors act with after `updates` iterations.
    fn version(&self, updates: u64) -> u64 {
        updates + 1
    }

    fn actors_wait_for_weights(&self) -> bool {
        true
    }

    /// The initial (or restored) networks, which the actors act with from their first step.
    fn first_broadcast<X: Ports>(&self, _shell: &Shell<X>, _resumed: bool) -> Option<u32> {
        Some(0)
    }

    fn estimator(&self) -> Estimator {
        Estimator::Value(self.algo.nets().value.duplicate_on(Device::Cpu))
    }

    fn scores_compatibility(&self) -> bool {
        false
    }

    /// The iteration's update once every actor's segment has arrived.
    fn work<X: Ports<Input = SegmentHeader>>(&mut self, shell: &mut Shell<X>) -> Result<bool> {
        if self.gathering.arrived < shell.actors {
            return Ok(false);
        }
        self.update(shell)?;
        Ok(true)
    }

    /// Takes the queued segments (up to the iteration's last): validated, then kept if fresh,
    /// else refused and counted.
    fn ingest<X: Ports<Input = SegmentHeader>>(&mut self, shell: &mut Shell<X>) -> Result<bool> {
        let (obs_dim, act_dim) = (shell.env.obs_dim, shell.env.act_dim);
        let mut any = false;
        loop {
            let (version, epoch, max_policy_lag, segment_steps) = (self.version(shell.counters.updates), shell.epoch, self.max_policy_lag, self.segment_steps);
            let Some((header, checked, lag, fresh, received_steps)) = shell.ports.receive_input(|header: SegmentHeader, payload| {
                let checked = header.validate(payload, obs_dim, act_dim, segment_steps);
                let lag = version.checked_sub(header.policy_version).filter(|&lag| header.learner_epoch == epoch && lag <= max_policy_lag);
                let fresh = (checked.is_ok() && lag.is_some()).then(|| payload.to_vec());
                let received_steps = (payload.len() / SegmentStep::width(obs_dim, act_dim)) as u64;
                (header, checked, lag, fresh, received_steps)
            })?
            else {
                break;
            };
            any = true;
            self.gathering.arrived += 1;
            let steps = match checked {
                Ok(steps) => steps as u64,
                Err(e) => {
                    self.totals.invalid_segments += 1;
                    self.refuse(shell, received_steps, &format!("invalid: {e}"));
                    continue;
                }
            };
            shell.counters.env_steps += steps;
            shell.period.env_steps += steps;
            self.period.waited_us += header.waited_us;
            self.totals.waited_us += header.waited_us;
            match (fresh, lag) {
                (Some(rows), Some(lag)) => {
                    self.gathering.segments.push(rows);
                    shell.counters.lag_sum += lag as f64;
                    shell.counters.lag_batches += 1;
                    shell.period.lag_sum += lag as f64;
                    shell.period.lagged += 1;
                    self.totals.fresh_segments += 1;
                }
                _ => {
                    self.totals.stale_segments += 1;
                    let why = format!(
                        "stale: version {} of learner epoch {}, the learner is at version {version} of epoch {epoch} and allows a lag of {max_policy_lag}",
                        header.policy_version, header.learner_epoch,
                    );
                    self.refuse(shell, steps, &why);
                }
            }
            if self.gathering.arrived >= shell.actors {
                break;
            }
        }
        Ok(any)
    }

    fn log_period<X: Ports>(&mut self, shell: &mut Shell<X>) -> Result<()> {
        let (p, ours) = (&shell.period, &self.period);
        let dt = p.start.elapsed().as_secs_f64().max(1e-9);
        let mean = |k: usize| if ours.iterations > 0 { ours.figures[k] / ours.iterations as f64 } else { f64::NAN };
        let row = OnPolicyTrainRow {
            env_steps: shell.counters.env_steps,
            updates: shell.counters.updates,
            gradient_steps: self.totals.gradient_steps,
            wall_s: shell.started.elapsed().as_secs_f64(),
            env_steps_per_s: p.env_steps as f64 / dt,
            updates_per_s: ours.iterations as f64 / dt,
            policy_lag: if p.lagged > 0 { p.lag_sum / p.lagged as f64 } else { f64::NAN },
            policy_loss: mean(0),
            value_loss: mean(1),
            entropy: mean(2),
            approx_kl: mean(3),
            clip_fraction: mean(4),
            grad_norm: mean(5),
            mean_value: mean(6),
            episodes: shell.counters.episodes,
            train_return: if p.episodes > 0 { p.episode_return_sum / p.episodes as f64 } else { f64::NAN },
            rejected_steps: shell.counters.rejected_transitions,
            actor_waiting_share: (ours.waited_us as f64 * 1e-6 / (dt * shell.actors as f64)).min(1.0),
        };
        self.period = Period::default();
        shell.log.on_policy_train(&row, shell.book.evals.last())
    }

    fn restore(&mut self, state: DataPathState) -> Result<()> {
        match state {
            DataPathState::Segments => Ok(()),
            DataPathState::Replay(_) => anyhow::bail!("the checkpoint holds a replay buffer, and this run's algorithm trains on segments: start a new run"),
        }
    }

    fn resume_record(&self) -> serde_json::Map<String, serde_json::Value> {
        serde_json::Map::new()
    }

    /// Nothing: the segments being gathered are not kept (a resumed learner is a new epoch,
    /// whose actors send anew).
    fn lend_state(&mut self) -> DataPathState {
        DataPathState::Segments
    }

    fn return_state(&mut self, _state: DataPathState) {}

    fn save_data(&self, _dir: &Path) -> Result<()> {
        Ok(())
    }

    fn summary<X: Ports>(&self, shell: &Shell<X>, ending: &Ending) -> OnPolicySummary {
        let (totals, ours, counters, book) = (&shell.totals, &self.totals, &shell.counters, &shell.book);
        let wall_s = shell.started.elapsed().as_secs_f64();
        let counts = SupervisorCounts::read(&shell.run_dir);
        OnPolicySummary {
            env: shell.env.name.clone(),
            algo: shell.config.run.algo.to_string(),
            seed: shell.config.run.seed,
            obs_dim: shell.env.obs_dim,
            act_dim: shell.env.act_dim,
            actors: shell.actors,
            env_steps: counters.env_steps,
            updates: counters.updates,
            gradient_steps: ours.gradient_steps,
            episodes: counters.episodes,
            wall_s,
            best_mean_test_return: book.evals.best().unwrap_or(f64::NAN),
            final_mean_test_return: book.evals.last().unwrap_or(f64::NAN),
            evaluations: book.evals.rows.len(),
            env_steps_per_s: counters.env_steps as f64 / wall_s,
            updates_per_s: counters.updates as f64 / wall_s,
            gradient_steps_per_update_s: ours.gradient_steps as f64 / totals.update_time.as_secs_f64().max(1e-9),
            mean_policy_lag: if counters.lag_batches > 0 { counters.lag_sum / counters.lag_batches as f64 } else { 0.0 },
            fresh_segments: ours.fresh_segments,
            stale_segments: ours.stale_segments,
            invalid_segments: ours.invalid_segments,
            rejected_steps: counters.rejected_transitions,
            actor_waiting_share: (ours.waited_us as f64 * 1e-6 / (wall_s * shell.actors as f64)).min(1.0),
            actor_restarts: counts.actor_restarts,
            evaluator_restarts: counts.evaluator_restarts,
            learner_restarts: counts.learner_restarts,
            dead_nodes_cleaned: counts.dead_nodes_cleaned,
            blown_up_episodes: totals.blown_up_episodes,
            learner_epoch: shell.epoch,
            checkpoints_written: totals.checkpoints,
            mean_broadcast_us: if totals.broadcasts > 0 { totals.broadcast_time.as_secs_f64() * 1e6 / totals.broadcasts as f64 } else { 0.0 },
            broadcasts: totals.broadcasts,
            completed: ending.completed(),
            stopped_because: ending.stopped_because(),
            overestimation_share_above_max: book.overestimation.share_above_max(),
            overestimation_peak_excess_pct: book.overestimation.peak_excess_pct(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::Algo;
    use crate::shell::Learner;
    use crate::shell::memory_ports::MemoryPorts;
    use cocrit_protocol::config::ActorCount;

    /// One segment of `header.steps` mid-episode steps (end flags 0, every other value 0.25).
    fn segment(header: SegmentHeader, o: usize, a: usize) -> (SegmentHeader, Vec<f32>) {
        let width = SegmentStep::width(o, a);
        (header, (0..header.steps as usize * width).map(|i| if [o + a + 1, o + a + 2].contains(&(i % width)) { 0.0 } else { 0.25 }).collect())
    }

    #[test]
    fn only_the_current_versions_segments_are_kept_and_stale_and_invalid_ones_are_refused_and_counted() {
        let _generator = crate::test_generator::hold();
        let dir = std::env::temp_dir().join(format!("cocrit-segment-path-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut config = RunConfig::default();
        (config.run.algo, config.run.actors, config.learner.hidden) = (Algo::Ppo, ActorCount::Fixed(4), 8);
        config.algorithm.insert("segment_steps".into(), 3.into());
        let env = crate::env_shape(&config).unwrap();
        let (o, a) = (env.obs_dim, env.act_dim);
        let path = SegmentPath::new(Device::Cpu, config.actor_layout(o, a), &config).unwrap();
        let mut learner = Learner::start(&dir, &config, 2, false, env, 4, path, MemoryPorts::default()).unwrap();
        let (shell, path) = (&mut learner.shell, &mut learner.path);
        assert_eq!(shell.ports.weights[0].version, 1, "the initial networks are version 1");
        let stamp = |policy_version, learner_epoch, steps| SegmentHeader { policy_version, learner_epoch, actor_id: 0, steps, obs_dim: o as u32, act_dim: a as u32, sequence: 1, waited_us: 500 };
        assert!(!path.ingest(shell).unwrap(), "nothing sent yet");
        // Fresh (version 1 of epoch 2), then one of a replaced learner's epoch, then a newer
        // version than the learner's own.
        for (header, fresh) in [(stamp(1, 2, 3), true), (stamp(1, 1, 3), false), (stamp(2, 2, 2), false)] {
            shell.ports.input.push_back(segment(header, o, a));
            assert!(path.ingest(shell).unwrap());
            assert_eq!(path.gathering.segments.len(), 1, "{header:?} fresh: {fresh}");
        }
        assert_eq!((path.totals.fresh_segments, path.totals.stale_segments, path.totals.invalid_segments), (1, 2, 0));
        assert_eq!((shell.counters.env_steps, shell.counters.rejected_transitions), (8, 5), "refused steps are counted as drawn and as rejected");
        assert!(!path.work(shell).unwrap(), "3 of 4 segments: no update yet");

        // The fourth actor's segment completes the iteration: the update, version 2.
        shell.ports.input.push_back(segment(stamp(1, 2, 3), o, a));
        assert!(path.ingest(shell).unwrap());
        assert!(path.work(shell).unwrap());
        assert_eq!((path.version(shell.counters.updates), path.gathering.arrived, path.gathering.segments.len()), (2, 0, 0));
        assert_eq!(shell.ports.weights.last().unwrap().version, 2);
        assert_eq!(path.totals.gradient_steps, 10, "10 epochs of one minibatch of 6 rows");
        // Now version 1 is one behind: stale at the default lag of 0, fresh with a lag of 1.
        shell.ports.input.push_back(segment(stamp(1, 2, 3), o, a));
        path.ingest(shell).unwrap();
        assert_eq!(path.totals.stale_segments, 3);
        path.max_policy_lag = 1;
        shell.ports.input.push_back(segment(stamp(1, 2, 3), o, a));
        path.ingest(shell).unwrap();
        assert_eq!((path.totals.stale_segments, path.totals.fresh_segments, shell.counters.lag_sum), (3, 3, 1.0));
        // A segment that fails validation (longer than segment_steps) is refused as invalid.
        shell.ports.input.push_back(segment(stamp(2, 2, 4), o, a));
        path.ingest(shell).unwrap();
        assert_eq!((path.totals.invalid_segments, shell.counters.rejected_transitions), (1, 5 + 3 + 4));
        drop(learner);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
