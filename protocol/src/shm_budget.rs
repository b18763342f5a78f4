//! What a run's shared memory will take in /dev/shm, before it starts: iceoryx2 gives each
//! publisher one data segment holding every sample its service's queues can pin at once
//! (`QueueShape::samples_per_publisher`), each of the largest payload that publisher sends;
//! the services' management segments (a few KiB each) are covered by a flat allowance.
//!
//! Measured on this machine (apparent sizes of the files a run created in /dev/shm): swing-up
//! with 1 actor 27.5 MiB, half_cheetah with 1 actor 40.8 MiB (its weights 20.8, evaluation
//! results 14.5, evaluation requests 7.4), ant with 3 actors 43.0 MiB.

use crate::messages::{EvalResultHeader, SegmentHeader, SegmentStep, TransitionHeader, TransitionRow, WeightsHeader};
use crate::services::{EPISODES, EVAL_REQUESTS, EVAL_RESULTS, QueueShape, SEGMENTS, TRANSITIONS, WEIGHTS};
use crate::EpisodeSummary;

/// Bytes iceoryx2 adds to every sample besides payload and user header (its own header and
/// alignment; an upper bound).
const SAMPLE_OVERHEAD: u64 = 64;

/// The services' and ports' management segments and the events (measured: under 0.1 MiB a run).
const MANAGEMENT_ALLOWANCE: u64 = 1 << 20;

/// The sizes of a run that its shared memory depends on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunSizes {
    pub actors: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// Transitions per published batch (`actor.batch_rows`); 0 for an on-policy run.
    pub batch_rows: usize,
    /// Steps per on-policy segment (`[a2c]`'s or `[ppo]`'s); 0 for an off-policy run.
    pub segment_steps: usize,
    /// The actor network's parameters (a weights sample, and an evaluation request).
    pub param_count: usize,
    /// Test episodes per evaluation and the env's longest episode (an evaluation result).
    pub eval_episodes: usize,
    pub max_episode_steps: usize,
}

/// The bytes of one publisher's data segment.
fn segment(shape: QueueShape, payload_bytes: u64, header_bytes: u64) -> u64 {
    shape.samples_per_publisher() as u64 * (payload_bytes + header_bytes + SAMPLE_OVERHEAD)
}

/// The bytes a run takes in /dev/shm: per actor a transitions (or segments) and an episodes
/// publisher's segment, the learner's weights and evaluation requests, the evaluator's results, and the
/// management allowance.
pub fn run_bytes(s: &RunSizes) -> u64 {
    let f32s = |n: usize| (n * std::mem::size_of::<f32>()) as u64;
    let size_of = |n: usize| n as u64;
    let batch = f32s(s.batch_rows * TransitionRow::width(s.obs_dim, s.act_dim));
    let samples = if s.segment_steps > 0 {
        segment(SEGMENTS, f32s(s.segment_steps * SegmentStep::width(s.obs_dim, s.act_dim)), size_of(std::mem::size_of::<SegmentHeader>()))
    } else {
        segment(TRANSITIONS, batch, size_of(std::mem::size_of::<TransitionHeader>()))
    };
    let per_actor = samples
        + segment(EPISODES, size_of(std::mem::size_of::<EpisodeSummary>()), 0);
    let weights = segment(WEIGHTS, f32s(s.param_count), size_of(std::mem::size_of::<WeightsHeader>()));
    let requests = segment(EVAL_REQUESTS, f32s(s.param_count), size_of(std::mem::size_of::<crate::messages::EvalRequestHeader>()));
    let results = segment(EVAL_RESULTS, f32s(EvalResultHeader::max_payload(s.eval_episodes, s.max_episode_steps, s.obs_dim, s.act_dim)), size_of(std::mem::size_of::<EvalResultHeader>()));
    s.actors as u64 * per_actor + weights + requests + results + MANAGEMENT_ALLOWANCE
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIB: f64 = 1024.0 * 1024.0;

    #[test]
    fn half_cheetahs_segments_match_what_a_run_made_in_dev_shm() {
        // half_cheetah: obs 26, act 6, 1000-step episodes; the actor 26-256-256-6.
        let param_count = 26 * 256 + 256 + 256 * 256 + 256 + 256 * 6 + 6;
        let s = RunSizes { actors: 1, obs_dim: 26, act_dim: 6, batch_rows: 16, segment_steps: 0, param_count, eval_episodes: 10, max_episode_steps: 1000 };
        // By hand: weights 34 subscribers x (1 + 1) + 1 + 1 = 70 samples, requests
        // 4 x (4 + 1) + 4 + 1 = 25, results 2 x (4 + 1) + 1 = 11 of 10 x (2 + 1000 x 33) floats.
        assert_eq!((WEIGHTS.samples_per_publisher(), EVAL_REQUESTS.samples_per_publisher(), EVAL_RESULTS.samples_per_publisher()), (70, 25, 11));
        let total = run_bytes(&s) as f64 / MIB;
        // The files a half_cheetah run with one actor created: 40.83 MiB in all; the estimate
        // is an upper bound by at most the allowance.
        assert!((40.83..41.9).contains(&total), "{total:.2} MiB");
        // Evaluations of 100 episodes take ten times the results' room.
        let many = run_bytes(&RunSizes { eval_episodes: 100, ..s }) as f64 / MIB;
        assert!(many > total + 120.0, "{many:.1} MiB");
        // Each actor adds its transitions segment (7 batches of 16 x 61 floats) and its
        // episodes segment (35 summaries) only: as the 3-actor ant run measured, actors are cheap.
        let per_actor = run_bytes(&RunSizes { actors: 2, ..s }) - run_bytes(&s);
        assert!((7 * 16 * 61 * 4..7 * 16 * 61 * 4 + 12_000).contains(&per_actor), "{per_actor}");
        // A PPO actor's segments instead: 2 x (1 + 1) + 1 = 5 segments of 2048 x (26 + 6 + 6) floats.
        let ppo = RunSizes { batch_rows: 0, segment_steps: 2048, ..s };
        assert_eq!(SEGMENTS.samples_per_publisher(), 5);
        let per_ppo_actor = run_bytes(&RunSizes { actors: 2, ..ppo }) - run_bytes(&ppo);
        assert!((5 * 2048 * 38 * 4..5 * 2048 * 38 * 4 + 12_000).contains(&per_ppo_actor), "{per_ppo_actor}");
    }
}
