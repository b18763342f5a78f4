//! Reproducibility: two lockstep runs with one actor and the same seed, started at the same
//! time so that they compete for the cores, write byte-identical evals.csv.

use cocrit_tests::{csv_rows, fresh_run_dir, launch, summary, wait_with_limit};
use std::time::Duration;

const LOCKSTEP_RUN: &[&str] = &["--lockstep", "--algo", "ddpg-cos", "--steps", "3000", "--warmup", "1000", "--eval-every", "1000", "--eval-episodes", "2", "--seed", "5"];

#[test]
fn lockstep_runs_with_one_seed_write_identical_evals() {
    let dirs = [fresh_run_dir("lockstep-a"), fresh_run_dir("lockstep-b")];
    let mut launchers: Vec<_> = dirs.iter().map(|d| launch(d, LOCKSTEP_RUN)).collect();
    for (launcher, dir) in launchers.iter_mut().zip(&dirs) {
        let status = wait_with_limit(launcher, Duration::from_secs(240));
        assert!(status.success(), "lockstep run failed: {status:?}; logs in {}", dir.display());
    }
    let evals: Vec<Vec<u8>> = dirs.iter().map(|d| std::fs::read(d.join("evals.csv")).unwrap()).collect();
    assert_eq!(String::from_utf8_lossy(&evals[0]), String::from_utf8_lossy(&evals[1]), "same seed, same evals.csv");

    // The runs really trained: evaluations at 1e3, 2e3 and the end, with returns that moved.
    let rows = csv_rows(&dirs[0].join("evals.csv"));
    assert!(rows.len() >= 3, "{rows:?}");
    let returns: Vec<f64> = rows.iter().map(|r| r["mean_return"].parse().unwrap()).collect();
    assert!(returns.iter().all(|r| r.is_finite()) && returns.windows(2).any(|w| w[0] != w[1]), "{returns:?}");
    let s = summary(&dirs[0]);
    assert_eq!(s["actors"], 1);
    let (env_steps, updates) = (s["env_steps"].as_u64().unwrap(), s["updates"].as_u64().unwrap());
    assert_eq!(updates, env_steps - 1000, "replay ratio 1 after warm-up");
    // The actor always acts with the weights of every update owed so far: no policy lag.
    assert!(s["batches_from_learned_policy"].as_u64().unwrap() > 50, "{s}");
    assert_eq!(s["mean_policy_lag"].as_f64().unwrap(), 0.0, "{s}");
    for d in &dirs {
        std::fs::remove_dir_all(d).unwrap();
    }
}
