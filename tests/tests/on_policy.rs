//! The on-policy methods on real processes: short A2C and PPO runs side by side on the swing-up
//! (segments through shared memory, the actors waiting for each new version), each with its
//! learner killed after its first checkpoint, restarted by the supervisor and resumed from the
//! checkpoint (the actor, the value network and their optimizers).

use cocrit_tests::{csv_rows, fresh_run_dir, kill_learners_after_first_checkpoint, launch, summary, wait_with_limit};
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(300);

#[test]
fn a2c_and_ppo_train_on_fresh_segments_checkpoint_and_resume_after_their_learner_is_killed() {
    // PPO: 2 actors x 250-step segments, 2 epochs of minibatches of 125; A2C: 2 x 5 steps. The
    // budgets are long enough (seconds) that the learner is still there to be killed.
    let runs = [("a2c", 30_000, 5, "[a2c]\nsegment_steps = 5\n"), ("ppo", 100_000, 250, "[ppo]\nsegment_steps = 250\nepochs = 2\nminibatch_size = 125\n")];
    let dirs: Vec<_> = runs.iter().map(|(algo, ..)| fresh_run_dir(&format!("on-policy-{algo}"))).collect();
    let mut launchers: Vec<_> = runs
        .iter()
        .zip(&dirs)
        .map(|((algo, steps, _, settings), dir)| {
            let config = dir.with_extension("toml");
            std::fs::write(&config, format!("[learner]\nhidden = 32\n{settings}")).unwrap();
            let (steps, eval_every) = (steps.to_string(), (steps / 3).to_string());
            let args = ["--algo", algo, "--steps", &steps, "--actors", "2", "--eval-every", &eval_every, "--eval-episodes", "1", "--checkpoint-every", "1500", "--seed", "5", "--config", config.to_str().unwrap()];
            launch(dir, &args)
        })
        .collect();
    kill_learners_after_first_checkpoint(&dirs, LIMIT);
    for ((launcher, dir), (algo, steps, segment_steps, _)) in launchers.iter_mut().zip(&dirs).zip(runs) {
        assert!(wait_with_limit(launcher, LIMIT).success(), "{algo}: logs in {}", dir.display());
        let s = summary(dir);
        assert_eq!((s["algo"].as_str(), s["completed"].as_bool(), s["learner_restarts"].as_u64()), (Some(algo), Some(true), Some(1)), "{s}");
        let (env_steps, fresh, stale) = (s["env_steps"].as_u64().unwrap(), s["fresh_segments"].as_u64().unwrap(), s["stale_segments"].as_u64().unwrap());
        assert!(env_steps >= steps && s["updates"].as_u64().unwrap() > 0 && fresh > 0, "{algo}: {s}");
        assert_eq!(s["mean_policy_lag"].as_f64(), Some(0.0), "{algo}: only the current version's segments are trained on");
        assert_eq!(s["invalid_segments"], 0, "{algo}: every segment passed the learner's checks");
        // Refused segments are the old epoch's, made before the restart; their steps are counted.
        assert_eq!(s["rejected_steps"].as_u64().unwrap(), stale * segment_steps, "{algo}: {s}");
        let waiting = s["actor_waiting_share"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&waiting), "{algo}: {waiting}");
        let resumes = std::fs::read_to_string(dir.join("resumes.jsonl")).unwrap();
        assert!(resumes.contains("ckpt-"), "{algo}: {resumes}");
        // Evaluations every third of the run and at the end, finite, with the value network's probe.
        let evals = csv_rows(&dir.join("evals.csv"));
        assert!(evals.len() >= 3, "{algo}: {evals:?}");
        for row in &evals {
            for column in ["mean_return", "mean_q", "mean_discounted_return"] {
                assert!(row[column].parse::<f64>().unwrap().is_finite(), "{algo}: {row:?}");
            }
        }
        // The policy's entropy in every period with an iteration; PPO's KL estimate, not A2C's.
        let train = csv_rows(&dir.join("train.csv"));
        let trained: Vec<_> = train.iter().filter(|r| r["entropy"] != "NaN").collect();
        assert!(!trained.is_empty(), "{algo}: {train:?}");
        for row in trained {
            assert!(row["entropy"].parse::<f64>().unwrap().is_finite() && row["value_loss"].parse::<f64>().unwrap() >= 0.0, "{row:?}");
            assert_eq!(row["approx_kl"].parse::<f64>().unwrap().is_finite(), algo == "ppo", "{row:?}");
        }
        let mut saved: Vec<String> = std::fs::read_dir(dir.join("networks")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        saved.sort();
        assert_eq!(saved, ["actor.safetensors", "value.safetensors"], "{algo}: the actor and the value network, no replay buffer");
        std::fs::remove_dir_all(dir).unwrap();
        let _ = std::fs::remove_file(dir.with_extension("toml"));
    }
}
