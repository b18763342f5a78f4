//! The off-policy baselines on real processes: a short run of TD3, SAC and D4PG (N-step rows
//! from the actors' adder) side by side, each with its learner killed after its first
//! checkpoint, restarted by the supervisor and resumed from the checkpoint (the algorithm's
//! named networks, optimizers and scalars).

use cocrit_tests::{csv_rows, fresh_run_dir, kill_learners_after_first_checkpoint, launch, summary, wait_with_limit};
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(300);

#[test]
fn td3_sac_and_d4pg_train_checkpoint_and_resume_after_their_learner_is_killed() {
    let algos = [
        ("td3", ["actor", "actor_target", "critic", "critic_target", "critic2", "critic2_target"].as_slice()),
        ("sac", ["actor", "critic", "critic_target", "critic2", "critic2_target"].as_slice()),
        ("d4pg", ["actor", "actor_target", "critic", "critic_target"].as_slice()),
    ];
    let dirs: Vec<_> = algos.iter().map(|(algo, _)| fresh_run_dir(&format!("algo-{algo}"))).collect();
    let mut launchers: Vec<_> = algos
        .iter()
        .zip(&dirs)
        .map(|((algo, _), dir)| {
            let args = ["--algo", algo, "--steps", "3000", "--actors", "1", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1", "--checkpoint-every", "1500", "--seed", "4"];
            launch(dir, &args)
        })
        .collect();
    kill_learners_after_first_checkpoint(&dirs, LIMIT);
    for ((launcher, dir), (algo, networks)) in launchers.iter_mut().zip(&dirs).zip(algos) {
        assert!(wait_with_limit(launcher, LIMIT).success(), "{algo}: logs in {}", dir.display());
        let s = summary(dir);
        assert_eq!((s["algo"].as_str(), s["completed"].as_bool(), s["learner_restarts"].as_u64()), (Some(algo), Some(true), Some(1)), "{s}");
        let env_steps = s["env_steps"].as_u64().unwrap();
        assert_eq!(s["updates"].as_u64().unwrap(), env_steps - 500, "{algo}: the updates go on from the checkpoint's count");
        assert_eq!(s["baseline_recomputations"], 0, "{algo} has no compatible critic");
        assert_eq!(s["rejected_transitions"], 0, "{algo}: every row passed the learner's checks (D4PG's span 5 steps)");
        let resumes = std::fs::read_to_string(dir.join("resumes.jsonl")).unwrap();
        assert!(resumes.contains("ckpt-"), "{algo}: {resumes}");
        // Evaluations every 1000 steps and at the end, finite, with the critic's probe.
        let evals = csv_rows(&dir.join("evals.csv"));
        assert!(evals.len() >= 3, "{algo}: {evals:?}");
        for row in &evals {
            for column in ["mean_return", "mean_q"] {
                assert!(row[column].parse::<f64>().unwrap().is_finite(), "{algo}: {row:?}");
            }
        }
        // SAC logs its temperature, which falls from 1 as the policy's entropy nears -|A|.
        let train = csv_rows(&dir.join("train.csv"));
        let alpha: Vec<f64> = train.iter().filter(|r| r["updates"] != "0").map(|r| r["alpha"].parse().unwrap()).collect();
        assert!(!alpha.is_empty(), "{algo}");
        if algo == "sac" {
            assert!(alpha.iter().all(|a| a.is_finite() && *a > 0.0 && *a < 1.0), "{alpha:?}");
        } else {
            assert!(alpha.iter().all(|a| a.is_nan()), "{alpha:?}");
        }
        let mut saved: Vec<String> = std::fs::read_dir(dir.join("networks")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        saved.sort();
        let mut expected: Vec<String> = networks.iter().map(|n| format!("{n}.safetensors")).chain(["replay.safetensors".into()]).collect();
        expected.sort();
        assert_eq!(saved, expected, "{algo}: the algorithm's networks by name");
        std::fs::remove_dir_all(dir).unwrap();
    }
}
