//! The loop driven end to end on in-memory ports, for each data path: counts in closed form
//! (updates by the replay ratio, broadcasts and acknowledgements, evaluations, train.csv rows,
//! checkpoints), the checkpoint's round trip, and the stop.

use super::memory_ports::MemoryPorts;
use super::*;
use crate::checkpoint::DataPathState;
use crate::data_path::{replay::ReplayPath, segments::SegmentPath};
use cocrit_protocol::config::ActorCount;
use cocrit_protocol::messages::{EpisodeSummary, SegmentHeader, SegmentStep, TransitionHeader, TransitionRow};
use cocrit_protocol::Algo;
use tch::Device;

pub(super) fn temp_run_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cocrit-shell-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A lockstep DDPG run of `steps` env steps: warm-up 20, batches of 4, one update per step,
/// evaluations every 30 steps, train.csv rows every 25, checkpoints every 50.
pub(super) fn replay_config(steps: u64) -> RunConfig {
    let mut c = RunConfig::default();
    (c.run.algo, c.run.actors, c.run.lockstep, c.run.steps, c.run.warmup, c.run.eval_every) = (Algo::Ddpg, ActorCount::Fixed(1), true, steps, 20, 30);
    let l = &mut c.learner;
    (l.hidden, l.batch_size, l.replay_capacity, l.log_every, l.checkpoint_every, l.compat_scores) = (8, 4, 1000, 25, 50, false);
    c
}

pub(super) fn replay_learner(dir: &Path, config: &RunConfig, resume: bool, seed: i64) -> Learner<ReplayPath, MemoryPorts<TransitionHeader>> {
    let env = crate::env_shape(config).unwrap();
    tch::manual_seed(seed);
    let path = ReplayPath::new(Device::Cpu, config.actor_layout(env.obs_dim, env.act_dim), config, &env).unwrap();
    Learner::start(dir, config, 1, resume, env, 1, path, MemoryPorts::default()).unwrap()
}

/// Queues `batches` lockstep batches of 10 warm-up rows each (sequences 1, 2, ...).
pub(super) fn queue_batches(ports: &mut MemoryPorts<TransitionHeader>, env: &EnvShape, batches: u32) {
    let (o, a) = (env.obs_dim, env.act_dim);
    for sequence in 1..=batches {
        let mut rows = Vec::new();
        for r in 0..10 {
            let obs: Vec<f32> = (0..o).map(|i| ((r + i) % 5) as f32 * 0.1).collect();
            let action = vec![0.5; a];
            TransitionRow { obs: &obs, action: &action, reward: 0.5, next_obs: &obs, terminated: r == 9, from_warmup: true, steps: 1 }.append_to(&mut rows);
        }
        let header = TransitionHeader { policy_version: 0, learner_epoch: 0, actor_id: 0, rows: 10, obs_dim: o as u32, act_dim: a as u32, sequence };
        ports.input.push_back((header, rows));
    }
}

pub(super) fn csv_column(path: &Path, column: &str) -> Vec<String> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let k = reader.headers().unwrap().iter().position(|h| h == column).unwrap();
    reader.records().map(|r| r.unwrap()[k].to_string()).collect()
}

fn policy_values(learner: &mut Learner<ReplayPath, MemoryPorts<TransitionHeader>>) -> Vec<f32> {
    learner.path.weights().to_vec()
}

#[test]
fn a_lockstep_replay_run_updates_at_the_replay_ratio_acknowledges_each_batch_and_evaluates_logs_and_checkpoints_on_schedule() {
    let _generator = crate::test_generator::hold();
    let dir = temp_run_dir("replay");
    let config = replay_config(100);
    let mut learner = replay_learner(&dir, &config, false, 0);
    let env = learner.shell.env.clone();
    queue_batches(&mut learner.shell.ports, &env, 10);
    learner.shell.ports.episodes.push_back(EpisodeSummary { episode_return: 3.0, max_discounted_return: 5.0, ..Default::default() });
    assert_eq!(learner.train().unwrap(), Ending::Completed, "the run's steps are in");
    let ports = &learner.shell.ports;
    // One update per step after the warm-up of 20: 80 in all.
    assert_eq!((learner.shell.counters.env_steps, learner.shell.counters.updates), (100, 80));
    // The first broadcast at the start, then one acknowledgement per batch once its updates
    // are done: the weights after batch k have seen 10 k - 20 updates (none before the third).
    let acks: Vec<(u32, u64)> = ports.weights.iter().map(|w| (w.acked_sequence, w.version)).collect();
    let expected: Vec<(u32, u64)> = std::iter::once((0, 0)).chain((1..=10).map(|k| (k, (10 * k as u64).saturating_sub(20)))).collect();
    assert_eq!(acks, expected);
    assert_eq!(ports.wake_ups, 11, "every lockstep broadcast wakes the actor");
    // Evaluations at 30, 60 and 90 steps, each before that batch's updates.
    let requests: Vec<(u64, u64, u64)> = ports.eval_requests.iter().map(|r| (r.env_steps, r.updates, r.weights.version)).collect();
    assert_eq!(requests, vec![(30, 0, 0), (60, 30, 30), (90, 60, 60)]);

    let summary = learner.finish(Ending::Completed).unwrap();
    assert_eq!(csv_column(&dir.join("evals.csv"), "env_steps"), ["30", "60", "90", "100"], "and the final evaluation at the end");
    assert_eq!(csv_column(&dir.join("evals.csv"), "mean_return"), ["1.0", "2.0", "3.0", "4.0"], "the answers, by request id");
    assert_eq!(csv_column(&dir.join("train.csv"), "env_steps"), ["30", "50", "80", "100"], "a row once each 25 steps are passed");
    assert_eq!(csv_column(&dir.join("train.csv"), "updates"), ["0", "20", "50", "70"]);
    assert_eq!((summary.updates, summary.evaluations, summary.broadcasts, summary.episodes), (80, 4, 11, 1));
    assert_eq!((summary.q_max, summary.final_mean_test_return, summary.completed), (5.0, 4.0, true));
    // Checkpoints at 50 and 100 steps, and the final one at 100 in place of the latter.
    assert_eq!(summary.checkpoints_written, 3);
    let kept: Vec<String> = checkpoint::list(&dir).unwrap().iter().map(|d| d.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(kept, ["ckpt-000000000100", "ckpt-000000000050"]);
    let final_state = checkpoint::read(&checkpoint::list(&dir).unwrap()[0]).unwrap();
    assert_eq!((final_state.run.counters.updates, final_state.run.evaluations.rows.len()), (80, 4));
    assert!(dir.join("networks/actor.safetensors").exists() && dir.join("networks/replay.safetensors").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_replay_checkpoint_restores_the_loop_the_buffer_and_the_networks_and_a_lockstep_resume_acknowledges_all() {
    let _generator = crate::test_generator::hold();
    let dir = temp_run_dir("replay-round-trip");
    let config = replay_config(60);
    let mut learner = replay_learner(&dir, &config, false, 0);
    let env = learner.shell.env.clone();
    queue_batches(&mut learner.shell.ports, &env, 6);
    learner.shell.ports.episodes.push_back(EpisodeSummary { max_discounted_return: 2.5, ..Default::default() });
    assert_eq!(learner.train().unwrap(), Ending::Completed);
    learner.shell.write_checkpoint(&mut learner.path).unwrap();
    let written = learner.shell.loop_state();
    let weights = policy_values(&mut learner);
    let DataPathState::Replay(replay) = learner.path.lend_state() else { panic!("a replay state") };

    let mut resumed = replay_learner(&dir, &config, true, 7);
    let mut restored = resumed.shell.loop_state();
    restored.wall_s = written.wall_s;
    assert_eq!(restored.rng, written.rng, "the generator at the same word");
    // By their encoding: the evaluation rows hold NaN (no probe rows), which equals nothing.
    let encoded = |s: &LoopState| serde_json::to_string(s).unwrap();
    assert_eq!(encoded(&restored), encoded(&written), "counters, schedules, generator and evaluations");
    assert_eq!((restored.counters.updates, restored.evaluations.rows.len(), restored.next_log_at), (40, 2, 75));
    assert_eq!(policy_values(&mut resumed), weights, "the networks, not the fresh ones of seed 7");
    let DataPathState::Replay(back) = resumed.path.lend_state() else { panic!("a replay state") };
    assert_eq!((back.replay.len(), back.q_max, back.next_refresh_at), (replay.replay.len(), replay.q_max, replay.next_refresh_at));
    assert_eq!((back.replay.len(), back.q_max.value()), (60, 2.5));
    assert_eq!(back.replay.get(17), replay.replay.get(17));
    let first = resumed.shell.ports.weights[0];
    assert_eq!((first.acked_sequence, first.version), (u32::MAX, 40), "the resumed weights, acknowledging every batch sent before");
    let resumes = std::fs::read_to_string(dir.join("resumes.jsonl")).unwrap();
    assert!(resumes.contains("\"replay_size\":60") && resumes.contains("\"q_max\":2.5") && resumes.contains("\"updates\":40"), "{resumes}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_stop_request_ends_the_loop_with_a_checkpoint_where_it_stands() {
    let _generator = crate::test_generator::hold();
    let dir = temp_run_dir("stop");
    let config = replay_config(1000);
    let mut learner = replay_learner(&dir, &config, false, 0);
    let env = learner.shell.env.clone();
    queue_batches(&mut learner.shell.ports, &env, 3);
    learner.shell.ports.stop_when_idle = true;
    assert_eq!(learner.train().unwrap(), Ending::Interrupted);
    let summary = learner.finish(Ending::Interrupted).unwrap();
    assert_eq!((summary.env_steps, summary.updates, summary.completed, summary.checkpoints_written), (30, 10, false, 1));
    let newest = checkpoint::list(&dir).unwrap();
    assert_eq!(newest.len(), 1);
    let state = checkpoint::read(&newest[0]).unwrap();
    assert_eq!((state.run.counters.env_steps, state.run.counters.updates), (30, 10));
    assert_eq!((state.run.evaluations.rows.len(), state.run.evaluations.pending()), (1, 0), "the evaluation at 30 steps, answered");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["completed"], false);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A PPO run of two actors and segments of 3 steps, evaluations every 6 steps.
fn segment_config(steps: u64) -> RunConfig {
    let mut c = RunConfig::default();
    (c.run.algo, c.run.actors, c.run.steps, c.run.eval_every, c.learner.hidden) = (Algo::Ppo, ActorCount::Fixed(2), steps, 6, 8);
    c.algorithm.insert("segment_steps".into(), 3.into());
    (c.learner.log_every, c.learner.checkpoint_every) = (9, 9);
    c
}

fn segment_learner(dir: &Path, config: &RunConfig, resume: bool) -> Learner<SegmentPath, MemoryPorts<SegmentHeader>> {
    let env = crate::env_shape(config).unwrap();
    tch::manual_seed(0);
    let path = SegmentPath::new(Device::Cpu, config.actor_layout(env.obs_dim, env.act_dim), config).unwrap();
    Learner::start(dir, config, 1, resume, env, 2, path, MemoryPorts::default()).unwrap()
}

/// A segment of 3 mid-episode steps (end flags 0, every other value 0.25) acted by `version`.
fn segment(env: &EnvShape, version: u64) -> (SegmentHeader, Vec<f32>) {
    let (o, a) = (env.obs_dim, env.act_dim);
    let width = SegmentStep::width(o, a);
    let rows: Vec<f32> = (0..3 * width).map(|i| if [o + a + 1, o + a + 2].contains(&(i % width)) { 0.0 } else { 0.25 }).collect();
    (SegmentHeader { policy_version: version, learner_epoch: 1, actor_id: 0, steps: 3, obs_dim: o as u32, act_dim: a as u32, sequence: 1, waited_us: 0 }, rows)
}

#[test]
fn a_segment_run_updates_once_all_actors_segments_arrived_refuses_stale_ones_and_restores_its_checkpoint() {
    let _generator = crate::test_generator::hold();
    let dir = temp_run_dir("segments");
    let config = segment_config(18);
    let mut learner = segment_learner(&dir, &config, false);
    let env = learner.shell.env.clone();
    // Iteration 1: two fresh segments of version 1; 2: one of version 2 and a stale one of
    // version 1; 3: two of version 3.
    for version in [1, 1, 2, 1, 3, 3] {
        learner.shell.ports.input.push_back(segment(&env, version));
    }
    assert_eq!(learner.train().unwrap(), Ending::Completed);
    let ports = &learner.shell.ports;
    let versions: Vec<u64> = ports.weights.iter().map(|w| w.version).collect();
    assert_eq!(versions, [1, 2, 3, 4], "the initial networks, then one broadcast per iteration");
    assert_eq!(ports.wake_ups, 4, "the actors wait for every broadcast");
    let requests: Vec<(u64, u64, u64)> = ports.eval_requests.iter().map(|r| (r.env_steps, r.updates, r.weights.version)).collect();
    assert_eq!(requests, vec![(6, 0, 1), (12, 1, 2), (18, 2, 3)]);
    let summary = learner.finish(Ending::Completed).unwrap();
    assert_eq!((summary.env_steps, summary.updates, summary.fresh_segments, summary.stale_segments, summary.rejected_steps), (18, 3, 5, 1, 3));
    assert_eq!(summary.gradient_steps, 30, "10 epochs of one minibatch per iteration");
    assert_eq!((summary.evaluations, summary.checkpoints_written), (3, 1), "no checkpoint while an evaluation is in flight: the final one only");
    assert_eq!(csv_column(&dir.join("train.csv"), "env_steps"), ["12", "18"]);
    assert_eq!(csv_column(&dir.join("train.csv"), "policy_lag"), ["0.0", "0.0"]);
    let state = checkpoint::read(&checkpoint::list(&dir).unwrap()[0]).unwrap();
    assert!(matches!(state.data_path, DataPathState::Segments), "the segment path keeps nothing");

    let resumed = segment_learner(&dir, &config, true);
    assert_eq!((resumed.shell.counters.env_steps, resumed.shell.counters.updates, resumed.shell.book.evals.rows.len()), (18, 3, 3));
    assert_eq!(resumed.shell.ports.weights[0].version, 4, "the restored networks go out as the version they are");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_checkpoint_of_the_other_data_path_is_refused() {
    let _generator = crate::test_generator::hold();
    let dir = temp_run_dir("other-path");
    let config = replay_config(100);
    let mut learner = replay_learner(&dir, &config, false, 0);
    learner.shell.write_checkpoint(&mut learner.path).unwrap();
    let state = checkpoint::read(&checkpoint::list(&dir).unwrap()[0]).unwrap();
    let segments = segment_config(18);
    let env = crate::env_shape(&segments).unwrap();
    let mut path = SegmentPath::new(Device::Cpu, segments.actor_layout(env.obs_dim, env.act_dim), &segments).unwrap();
    let e = path.restore(state.data_path).unwrap_err().to_string();
    assert!(e.contains("holds a replay buffer") && e.contains("start a new run"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
