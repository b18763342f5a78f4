//! A grid on real processes (`cocrit-experiment`, `deploy/experiment.sh`): two tiny cells run
//! side by side to their summaries, scaled by `--budget`; run again, both are skipped.

use cocrit_tests::{bin_dir, csv_rows, fresh_run_dir, summary, wait_with_limit};
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
fn a_grid_runs_its_cells_in_parallel_at_the_budget_and_skips_them_once_finished() {
    let dir = fresh_run_dir("experiment");
    std::fs::create_dir_all(&dir).unwrap();
    let grid = dir.join("tiny.toml");
    // 20000 steps scaled to 2000 by --budget: evaluations every 1000, warm-up 500.
    let text = "name = \"tiny\"\nenvs = [\"inverted_pendulum_swingup\"]\nalgos = [\"ddpg\"]\nseeds = [0, 1]\n[config.run]\nsteps = 20000\neval_every = 10000\nwarmup = 5000\neval_episodes = 1\nactors = 1\n";
    std::fs::write(&grid, text).unwrap();
    let run = || {
        let mut child = Command::new(bin_dir().join("cocrit-experiment"))
            .args([grid.to_str().unwrap(), "--budget", "2000", "--parallel", "2", "--runs-root", dir.to_str().unwrap()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        wait_with_limit(&mut child, Duration::from_secs(300))
    };
    assert!(run().success(), "the grid failed; logs under {}", dir.display());
    for seed in [0, 1] {
        let run_dir = dir.join(format!("tiny/inverted_pendulum_swingup-ddpg-s{seed}"));
        let s = summary(&run_dir);
        assert_eq!((s["seed"].as_u64(), s["completed"].as_bool(), s["algo"].as_str()), (Some(seed), Some(true), Some("ddpg")), "{s}");
        assert!(s["env_steps"].as_u64().unwrap() >= 2000, "the budget: {s}");
        let steps: Vec<u64> = csv_rows(&run_dir.join("evals.csv")).iter().map(|r| r["env_steps"].parse().unwrap()).collect();
        assert!(steps.len() >= 2 && steps[0] < 1100, "evaluations every 1000 steps (the grid's 10000 scaled): {steps:?}");
    }
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("tiny/grid.json")).unwrap()).unwrap();
    assert_eq!(record["budget"], 2000);
    assert!(record["cells"].as_array().unwrap().iter().all(|c| c["outcome"]["status"] == "finished" && c["steps"] == 2000), "{record}");

    assert!(run().success());
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("tiny/grid.json")).unwrap()).unwrap();
    assert!(record["cells"].as_array().unwrap().iter().all(|c| c["outcome"]["status"] == "skipped"), "finished cells are not run again: {record}");
    std::fs::remove_dir_all(&dir).unwrap();
}
