//! Fuzzes the checkpoint state decoder (`state.bin`: magic, version, length, bincode body, CRC-32) on arbitrary bytes and on mutated valid states.
#![no_main]

use arbitrary::Arbitrary;
use cocrit_learner::checkpoint::{self, AlgorithmState, Counters, DataPathState, LearnerState, LoopState, OptimizerState, ReplayState, WrittenFor};
use cocrit_learner::compat::Scores;
use cocrit_learner::evaluation::Evaluations;
use cocrit_learner::metrics::EvalRow;
use cocrit_learner::overestimation::{Overestimation, Probe};
use cocrit_learner::q_max::QMax;
use cocrit_learner::replay::ReplayBuffer;
use cocrit_protocol::messages::TransitionRow;
use libfuzzer_sys::fuzz_target;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::LazyLock;

#[derive(Debug, Arbitrary)]
enum Input<'a> {
    /// Any bytes as a state file.
    Raw(&'a [u8]),
    /// A valid state file with bytes flipped (framing included, so the checksum mostly fails).
    Flipped(Vec<(u16, u8)>),
    /// A valid state's payload with bytes flipped, cut and extended, then framed with its own
    /// length and checksum, so the bincode decoder sees it.
    Reframed { flips: Vec<(u16, u8)>, cut: Option<u16>, tail: &'a [u8] },
}

/// A small state with something in every part: replay rows, optimizer moments, evaluations,
/// probes, compatibility scores, an algorithm's scalars and the four network checksums.
fn valid_state() -> LearnerState {
    let mut replay = ReplayBuffer::new(4, 2, 1);
    let mut row = Vec::new();
    for k in 0..3 {
        row.clear();
        let x = k as f32 * 0.5;
        TransitionRow { obs: &[x, -x], action: &[0.25], reward: x, next_obs: &[x, 1.0], terminated: k == 2, from_warmup: k == 0, steps: 1 }.append_to(&mut row);
        replay.push_row(&row);
    }
    let mut q_max = QMax::default();
    q_max.observe(&cocrit_protocol::EpisodeSummary { max_discounted_return: 3.5, ..Default::default() });
    let mut evaluations = Evaluations::new(100);
    evaluations.rows.push(EvalRow {
        env_steps: 100,
        updates: 50,
        mean_return: -1.5,
        std_return: 0.5,
        episodes: 2,
        mean_q: 1.0,
        mean_discounted_return: 0.5,
        overestimation_ratio: 1.0,
    });
    let mut overestimation = Overestimation::default();
    overestimation.record(Probe::new(1.0, 0.5), 50);
    let opt = OptimizerState { step: 3, exp_avg: vec![vec![0.1, 0.2], vec![]], exp_avg_sq: vec![vec![0.01, 0.04], vec![]] };
    LearnerState {
        written_for: WrittenFor { algo: "ddpg-cos".into(), env: "hopper".into(), obs_dim: 3, act_dim: 1, hidden: 8, policy_params: 49, policy_layout: 7 },
        run: LoopState {
            counters: Counters { env_steps: 300, updates: 150, episodes: 2, rejected_transitions: 1, lag_sum: 4.0, lag_batches: 2 },
            epoch: 1,
            wall_s: 2.5,
            next_log_at: 1000,
            next_checkpoint_at: 1000,
            rng: ChaCha8Rng::seed_from_u64(7),
            evaluations,
            overestimation,
        },
        data_path: DataPathState::Replay(Box::new(ReplayState {
            replay,
            q_max,
            next_refresh_at: 3000,
            last_compat: Some(Scores { cka: 1.0, nbs: 2.0, cka_pairs: [[0.5; 3]; 3], nbs_pairs: [[0.25; 3]; 3] }),
        })),
        algorithm: AlgorithmState {
            name: "ddpg-cos".into(),
            scalars: vec![("baseline".into(), 0.75)],
            optimizers: vec![("actor".into(), opt.clone()), ("critic".into(), opt)],
            network_crcs: ["actor", "critic", "actor_target", "critic_target"].iter().zip(1..).map(|(n, c)| (n.to_string(), c)).collect(),
        },
    }
}

/// The valid state's payload and its state file; the file must decode.
static VALID: LazyLock<(Vec<u8>, Vec<u8>)> = LazyLock::new(|| {
    let payload = checkpoint::encode_payload(&valid_state()).expect("the valid state encodes");
    let file = checkpoint::frame(&payload);
    checkpoint::decode_state(&file).expect("the valid state decodes");
    (payload, file)
});

fn flip(bytes: &mut [u8], flips: &[(u16, u8)]) {
    if bytes.is_empty() {
        return;
    }
    let n = bytes.len();
    for &(at, mask) in flips {
        bytes[at as usize % n] ^= mask;
    }
}

fuzz_target!(|input: Input| {
    let (payload, file) = &*VALID;
    let bytes = match input {
        Input::Raw(bytes) => bytes.to_vec(),
        Input::Flipped(flips) => {
            let mut bytes = file.clone();
            flip(&mut bytes, &flips);
            bytes
        }
        Input::Reframed { flips, cut, tail } => {
            let mut body = payload.clone();
            flip(&mut body, &flips);
            if let Some(cut) = cut {
                body.truncate(cut as usize % (body.len() + 1));
            }
            body.extend_from_slice(tail);
            checkpoint::frame(&body)
        }
    };
    match checkpoint::decode_state(&bytes) {
        Ok(state) => {
            assert_eq!(state.algorithm.network_crcs.len(), 4);
            // What decodes encodes again, and that encoding decodes to the same encoding.
            let again = checkpoint::encode_state(&state).expect("a decoded state encodes");
            let back = checkpoint::decode_state(&again).expect("a re-encoded state decodes");
            assert_eq!(checkpoint::encode_state(&back).expect("encodes"), again);
        }
        Err(e) => drop(format!("{e:#}")),
    }
});
