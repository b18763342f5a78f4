//! A grid on real processes (`cocrit-experiment`, `deploy/experiment.sh`): two tiny cells run
//! side by side to their summaries, scaled by `--budget`; run again, both are skipped; with
//! `--pack`, the two seeds as one pack launch. A plan
//! file's cells get their line's flags; a cell failing twice the same way is held back.

use cocrit_tests::{bin_dir, csv_rows, fresh_run_dir, summary, wait_with_limit};
use std::process::{Command, Stdio};
use std::time::Duration;

/// Runs the grid runner with `args` to its end (at most 5 minutes).
fn experiment(args: &[&str]) -> std::process::ExitStatus {
    let mut child = Command::new(bin_dir().join("cocrit-experiment")).args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    wait_with_limit(&mut child, Duration::from_secs(300))
}

#[test]
fn a_grid_runs_its_cells_in_parallel_at_the_budget_and_skips_them_once_finished() {
    let dir = fresh_run_dir("experiment");
    std::fs::create_dir_all(&dir).unwrap();
    let grid = dir.join("tiny.toml");
    // 20000 steps scaled to 2000 by --budget: evaluations every 1000, warm-up 500.
    let text = "name = \"tiny\"\nenvs = [\"inverted_pendulum_swingup\"]\nalgos = [\"ddpg\"]\nseeds = [0, 1]\n[config.run]\nsteps = 20000\neval_every = 10000\nwarmup = 5000\neval_episodes = 1\nactors = 1\n";
    std::fs::write(&grid, text).unwrap();
    let run = || experiment(&[grid.to_str().unwrap(), "--budget", "2000", "--parallel", "2", "--runs-root", dir.to_str().unwrap()]);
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

#[test]
fn a_packed_grid_trains_the_seeds_of_a_cell_in_one_launch_and_skips_it_once_finished() {
    let dir = fresh_run_dir("experiment-pack");
    std::fs::create_dir_all(&dir).unwrap();
    let grid = dir.join("packed.toml");
    let text = "name = \"packed\"\nenvs = [\"inverted_pendulum_swingup\"]\nalgos = [\"ddpg\"]\nseeds = [0, 1]\n[config.run]\nsteps = 2000\neval_every = 1000\nwarmup = 500\neval_episodes = 1\nactors = 1\n";
    std::fs::write(&grid, text).unwrap();
    let run = || experiment(&[grid.to_str().unwrap(), "--pack", "--runs-root", dir.to_str().unwrap()]);
    assert!(run().success(), "the grid failed; logs under {}", dir.display());
    let pack = dir.join("packed/inverted_pendulum_swingup-ddpg-pack");
    let start: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("packed/.cells/inverted_pendulum_swingup-ddpg-pack.start.json")).unwrap()).unwrap();
    assert!(start["args"].as_array().unwrap().windows(2).any(|w| w[0] == "--seeds" && w[1] == "0,1"), "one launch of both seeds: {start}");
    for seed in [0, 1] {
        let s = summary(&pack.join(format!("s{seed}")));
        assert_eq!((s["seed"].as_u64(), s["completed"].as_bool(), s["env_steps"].as_u64() >= Some(2000)), (Some(seed), Some(true), true), "{s}");
    }
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("packed/grid.json")).unwrap()).unwrap();
    let cells = record["cells"].as_array().unwrap();
    assert!(cells.len() == 1 && cells[0]["outcome"]["status"] == "finished", "{record}");
    assert!(run().success());
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("packed/grid.json")).unwrap()).unwrap();
    assert_eq!(record["cells"][0]["outcome"]["status"], "skipped", "a finished pack is not run again: {record}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A launcher that records its arguments: a run named `bad` fails with an error line, any other
/// writes its run dir with a summary.
fn fake_launcher(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("fake-launch.sh");
    let script = r#"#!/usr/bin/env bash
echo "$@" >> "$(dirname "$0")/calls.txt"
run="$2"
case "$run" in */bad) echo "2026-12-23T00:00:00Z ERROR cocrit_launch: learner died: out of cheese"; exit 3;; esac
mkdir -p "$run" && echo '[run]' > "$run/config.toml" && echo '{}' > "$run/summary.json"
"#;
    std::fs::write(&path, script).unwrap();
    std::fs::set_permissions(&path, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    path
}

#[test]
fn a_plan_runs_its_lines_flags_and_a_cell_failing_twice_the_same_way_is_held_back() {
    let dir = fresh_run_dir("plan");
    std::fs::create_dir_all(&dir).unwrap();
    let plan = dir.join("two.plan");
    std::fs::write(&plan, "# a frozen launcher gets the flags as they are\nok --algo td3 --steps 20000 --actors 1\nbad --steps 30000\n").unwrap();
    let launcher = fake_launcher(&dir);
    let run = |extra: &[&str]| {
        Command::new(bin_dir().join("cocrit-experiment"))
            .args([plan.to_str().unwrap(), "--runs-root", dir.join("runs").to_str().unwrap()])
            .args(extra)
            .env("COCRIT_LAUNCH", &launcher)
            .stdin(Stdio::null())
            .output()
            .unwrap()
    };
    let calls = || std::fs::read_to_string(dir.join("calls.txt")).unwrap_or_default().lines().map(str::to_string).collect::<Vec<_>>();
    let first = run(&[]);
    let said = String::from_utf8_lossy(&first.stderr).into_owned();
    assert!(!first.status.success() && said.contains("cell bad: failed: 2026-12-23T00:00:00Z ERROR cocrit_launch: learner died: out of cheese"), "{said}");
    let root = dir.join("runs/two");
    let ok_call = format!("--run-dir {} --algo td3 --steps 20000 --actors 1", root.join("ok").display());
    assert!(calls().contains(&ok_call), "the plan's flags, as they are: {:?}", calls());
    assert!(root.join("ok/summary.json").exists());

    assert!(!run(&[]).status.success());
    assert_eq!(calls().len(), 3, "the failed cell was tried again, the finished one skipped: {:?}", calls());
    let third = run(&[]);
    let said = String::from_utf8_lossy(&third.stderr).into_owned();
    assert!(!third.status.success() && said.contains("failed twice the same way, not started again") && said.contains("out of cheese") && said.contains("--retry-failed"), "{said}");
    assert_eq!(calls().len(), 3, "held back: not started");
    assert!(!run(&["--retry-failed"]).status.success());
    assert_eq!(calls().len(), 4, "--retry-failed starts it again");
    let record: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(root.join("grid.json")).unwrap()).unwrap();
    assert_eq!((record["cells"][0]["outcome"]["status"].as_str(), record["cells"][1]["outcome"]["status"].as_str()), (Some("skipped"), Some("failed")), "{record}");
    std::fs::remove_dir_all(&dir).unwrap();
}
