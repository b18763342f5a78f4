//! The on-policy actor's loop (A2C, PPO): act with the newest policy from the first step (no
//! warm-up: the learner sends its initial networks as version 1), collect a segment of
//! `segment_steps` steps (`segments`), send it stamped with the policy version that made it,
//! then wait for weights new enough that the next segment is fresh: version > v - max lag
//! (`[acting]` `max_policy_lag`, from the algorithm's section; default 0: the next version), or
//! any weights of a newer learner epoch. The wait is timed and travels in the next segment's header.
//!
//! Episodes run across segment boundaries: a segment that ends mid-episode bootstraps from its
//! last step's V(s'), and the next segment goes on from that state with the new weights.

use crate::policy::Policy;
use crate::returns::EpisodeRewards;
use crate::seeds::{actor_rng_seed, training_episode_seed};
use crate::segments::SegmentRecorder;
use crate::training::{ActorIdentity, ActorReport, WeightsInbox, WeightsPorts, send_batch, send_summary};
use anyhow::{Context, Result};
use cocrit_protocol::messages::{SegmentHeader, SegmentStep};
use cocrit_protocol::services::{self, RunServices};
use cocrit_protocol::{RunConfig, RunNamespace};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::time::{Duration, Instant};

/// Runs the on-policy training actor until SIGTERM/SIGINT.
pub fn run(config: &RunConfig, namespace: RunNamespace, id: ActorIdentity) -> Result<ActorReport> {
    let spec = cocrit_envs::spec(&config.run.env)?;
    let (obs_dim, act_dim) = (spec.obs_dim, spec.act_dim);
    let (segment_steps, max_policy_lag) = config.acting()?.on_policy_segments().with_context(|| format!("{} is not an on-policy algorithm", config.run.algo))?;
    let layout = config.actor_layout(obs_dim, act_dim);

    let services = RunServices::new(namespace, &format!("actor-{}", id.actor_id))?;
    let tx = services::blocking_slice_publisher(&services.segments()?, segment_steps * SegmentStep::width(obs_dim, act_dim))?;
    let episode_tx = services::episode_publisher(&services.episodes()?)?;
    let weights_ports = WeightsPorts::open(&services)?;
    let wakeup = services.learner_wakeup()?;
    let notifier = wakeup.notifier_builder().create().map_err(|e| anyhow::anyhow!("learner wake-up notifier: {e:?}"))?;

    let mut env = cocrit_envs::make(&config.run.env)?;
    let mut rng = ChaCha8Rng::seed_from_u64(actor_rng_seed(config.run.seed, id.actor_id, id.incarnation));
    let mut policy = Policy::new(layout);
    let mut report = ActorReport::default();
    let mut inbox = WeightsInbox::default();
    let mut recorder = SegmentRecorder::new(obs_dim, act_dim);
    let mut rewards = EpisodeRewards::default();
    let (mut obs, mut next_obs) = (vec![0.0f32; obs_dim], vec![0.0f32; obs_dim]);
    let mut episode_index = 0u64;
    let mut sequence = 0u32;
    env.reset(training_episode_seed(config.run.seed, id.actor_id, id.incarnation, episode_index), &mut obs)?;
    tracing::info!(env = spec.name, obs_dim, act_dim, segment_steps, max_policy_lag, "on-policy actor started");

    // The first weights: the learner's initial networks (a wait for its start, not counted).
    if !inbox.wait_until(|inbox, _| inbox.have_weights, &weights_ports, &mut policy, &mut report, &services)? {
        return Ok(report);
    }
    let mut waited = Duration::ZERO;

    'segments: loop {
        inbox.receive(&weights_ports, &mut policy, &mut report)?;
        let (version, epoch) = (policy.version, policy.epoch);
        while recorder.len() < segment_steps {
            let recorded = recorder.step(env.as_mut(), &mut policy, &obs, &mut next_obs, &mut rewards, &mut rng)?;
            report.env_steps += 1;
            std::mem::swap(&mut obs, &mut next_obs);
            if let Some(end) = recorded.end {
                let summary = end.summary(&rewards, config.learner.gamma, version, id.actor_id, false);
                if !send_summary(&episode_tx, summary, &services)? {
                    break 'segments;
                }
                let _ = notifier.notify();
                report.episodes += 1;
                rewards.clear();
                episode_index += 1;
                env.reset(training_episode_seed(config.run.seed, id.actor_id, id.incarnation, episode_index), &mut obs)?;
            }
            if report.env_steps % 64 == 0 && services.termination_requested() {
                break 'segments;
            }
        }
        let rows = recorder.take();
        sequence += 1;
        let header = SegmentHeader {
            policy_version: version,
            learner_epoch: epoch,
            actor_id: id.actor_id,
            steps: (rows.len() / SegmentStep::width(obs_dim, act_dim)) as u32,
            obs_dim: obs_dim as u32,
            act_dim: act_dim as u32,
            sequence,
            waited_us: waited.as_micros().min(u64::MAX as u128) as u64,
        };
        if !send_batch(&tx, &header, &rows, &services)? {
            break;
        }
        let _ = notifier.notify();
        report.batches_sent += 1;
        // Fresh enough for the next segment: a version within the allowed lag of the
        // learner's next one, or the weights of a learner that replaced this one's.
        let t0 = Instant::now();
        let fresh = |_: &WeightsInbox, policy: &Policy| policy.epoch > epoch || policy.version + max_policy_lag > version;
        if !inbox.wait_until(fresh, &weights_ports, &mut policy, &mut report, &services)? {
            break;
        }
        waited = t0.elapsed();
    }
    tracing::info!(?report, "actor stopping");
    Ok(report)
}
