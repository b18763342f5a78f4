//! Fault injection on real processes: the learner killed and resumed from its checkpoint, a
//! truncated checkpoint, malformed samples from a foreign publisher, two runs side by side.

use cocrit_protocol::messages::{TransitionHeader, TransitionRow};
use cocrit_protocol::services::{self, RunServices};
use cocrit_protocol::RunNamespace;
use cocrit_tests::{csv_rows, fresh_run_dir, kill_learners_after_first_checkpoint, launch, launch_raw, summary, wait_for_path, wait_with_limit};
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(240);

fn eval_steps(run_dir: &std::path::Path) -> Vec<u64> {
    csv_rows(&run_dir.join("evals.csv")).iter().map(|r| r["env_steps"].parse().unwrap()).collect()
}

#[test]
fn a_learner_killed_mid_run_resumes_from_its_checkpoint() {
    let run_dir = fresh_run_dir("learner-kill");
    let args = ["--steps", "5000", "--actors", "1", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1", "--checkpoint-every", "2000", "--seed", "3"];
    let mut launcher = launch(&run_dir, &args);
    kill_learners_after_first_checkpoint(&[&run_dir], LIMIT);

    assert!(wait_with_limit(&mut launcher, LIMIT).success());
    let s = summary(&run_dir);
    assert_eq!(s["learner_restarts"], 1, "{s}");
    assert_eq!(s["learner_epoch"], 2);
    assert_eq!(s["completed"], true);
    let env_steps = s["env_steps"].as_u64().unwrap();
    assert!(env_steps >= 5000);
    assert_eq!(s["updates"].as_u64().unwrap(), env_steps - 500, "updates continue from the checkpoint");
    // The restarted learner restored the checkpoint's replay buffer.
    let resumes = std::fs::read_to_string(run_dir.join("resumes.jsonl")).unwrap();
    let resume: serde_json::Value = serde_json::from_str(resumes.lines().next().unwrap()).unwrap();
    let at = resume["env_steps"].as_u64().unwrap();
    assert!((2000..2200).contains(&at), "the first checkpoint is due at 2000 steps: {resume}");
    assert!(resume["checkpoint"].as_str().unwrap().ends_with(&format!("ckpt-{at:012}")), "{resume}");
    assert_eq!(resume["replay_size"], at, "the buffer (capacity 5e4) held every step up to the checkpoint");
    // The curves continue without a duplicate or a missing evaluation.
    let steps = eval_steps(&run_dir);
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    for k in 1..=env_steps / 1000 {
        let n = steps.iter().filter(|&&s| k * 1000 <= s && s < (k + 1) * 1000).count();
        assert_eq!(n, 1, "one evaluation per 1000 steps: {steps:?}");
    }
    assert_eq!(*steps.last().unwrap(), env_steps, "the last at the end: {steps:?}");
    let train: Vec<u64> = csv_rows(&run_dir.join("train.csv")).iter().map(|r| r["env_steps"].parse().unwrap()).collect();
    assert!(train.windows(2).all(|w| w[0] < w[1]), "{train:?}");
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn resume_falls_back_from_a_truncated_checkpoint_and_says_so() {
    let run_dir = fresh_run_dir("truncated");
    let args = ["--steps", "2500", "--actors", "1", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1", "--checkpoint-every", "1000", "--seed", "4"];
    assert!(wait_with_limit(&mut launch(&run_dir, &args), LIMIT).success());
    let checkpoints = std::fs::read_dir(run_dir.join("checkpoints")).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect::<Vec<_>>();
    assert_eq!(checkpoints.len(), 2, "the two newest are kept: {checkpoints:?}");
    let mut names = checkpoints.clone();
    names.sort();
    let (older, newest) = (&names[0], &names[1]);
    let state = run_dir.join("checkpoints").join(newest).join("state.bin");
    let bytes = std::fs::read(&state).unwrap();
    std::fs::write(&state, &bytes[..bytes.len() / 2]).unwrap();

    let mut resumed = launch_raw(&["--resume", run_dir.to_str().unwrap()]);
    assert!(wait_with_limit(&mut resumed, LIMIT).success());
    let log = std::fs::read_to_string(run_dir.join("logs/learner.log")).unwrap();
    assert!(log.contains("skipping damaged checkpoint") && log.contains("truncated"), "{log}");
    let resumes = std::fs::read_to_string(run_dir.join("resumes.jsonl")).unwrap();
    assert!(resumes.contains(older.as_str()), "resumed from the previous checkpoint: {resumes}");
    let s = summary(&run_dir);
    assert_eq!(s["learner_epoch"], 2);
    assert_eq!(s["completed"], true);
    let steps = eval_steps(&run_dir);
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn malformed_samples_from_a_foreign_publisher_are_rejected_and_counted() {
    let run_dir = fresh_run_dir("malformed");
    let args = ["--steps", "4000", "--actors", "1", "--warmup", "500", "--eval-every", "2000", "--eval-episodes", "1", "--seed", "5"];
    let mut launcher = launch(&run_dir, &args);
    wait_for_path(&run_dir.join("train.csv"), LIMIT);

    // A buggy process of the same run: same services, wrong contents.
    let services = RunServices::new(RunNamespace::for_run_dir(&run_dir).unwrap(), "intruder").unwrap();
    let transitions = services.transitions().unwrap();
    let (obs, act) = (5usize, 1usize);
    let width = TransitionRow::width(obs, act);
    let tx = services::blocking_slice_publisher(&transitions, 4 * width).unwrap();
    let good = TransitionHeader { policy_version: 0, learner_epoch: 0, actor_id: 99, rows: 4, obs_dim: obs as u32, act_dim: act as u32, sequence: 0 };
    let mut nan = vec![0.5f32; 4 * width];
    nan[width + 2] = f32::NAN;
    let batches = [
        (good, nan),                                          // a NaN in row 1
        (TransitionHeader { obs_dim: 6, ..good }, vec![0.5; 4 * width]), // foreign sizes
        (TransitionHeader { rows: 5, ..good }, vec![0.5; 4 * width]),    // row count lies
    ];
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    for (header, rows) in batches {
        loop {
            assert!(std::time::Instant::now() < deadline, "the learner never took the malformed batches");
            let mut sample = tx.loan_slice_uninit(rows.len()).unwrap();
            *sample.user_header_mut() = header;
            if sample.write_from_slice(&rows).send().unwrap_or(0) == 1 {
                break;
            }
        }
    }
    drop(tx);

    assert!(wait_with_limit(&mut launcher, LIMIT).success(), "the learner keeps running");
    let s = summary(&run_dir);
    assert_eq!(s["rejected_transitions"], 12, "three batches of four rows: {s}");
    assert_eq!(s["completed"], true);
    assert_eq!(s["updates"].as_u64().unwrap(), s["env_steps"].as_u64().unwrap() - 500, "no bad row reached the buffer's count");
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn two_runs_at_once_never_see_each_others_data() {
    // Different observation sizes: a batch crossing over would be rejected and counted.
    let a = fresh_run_dir("pair-a");
    let b = fresh_run_dir("pair-b");
    let common = ["--steps", "2500", "--actors", "1", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1"];
    let mut run_a = launch(&a, &[&common[..], &["--env", "inverted_pendulum_swingup", "--seed", "6"]].concat());
    let mut run_b = launch(&b, &[&common[..], &["--env", "inverted_double_pendulum", "--seed", "7"]].concat());
    assert!(wait_with_limit(&mut run_a, LIMIT).success());
    assert!(wait_with_limit(&mut run_b, LIMIT).success());
    for (dir, env, obs) in [(&a, "inverted_pendulum_swingup", 5), (&b, "inverted_double_pendulum", 9)] {
        let s = summary(dir);
        assert_eq!(s["env"], env);
        assert_eq!(s["obs_dim"], obs);
        assert_eq!(s["rejected_transitions"], 0, "{env}: {s}");
        assert_eq!(s["updates"].as_u64().unwrap(), s["env_steps"].as_u64().unwrap() - 500);
    }
    std::fs::remove_dir_all(&a).unwrap();
    std::fs::remove_dir_all(&b).unwrap();
}
