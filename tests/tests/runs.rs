//! End-to-end runs on real processes and real shared memory: the launch path with two actors
//! finishes with a complete summary, and a run survives an actor killed with SIGKILL.

use cocrit_tests::{csv_rows, fresh_run_dir, launch, pids_matching, summary, wait_with_limit};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::time::{Duration, Instant};

const SMALL_RUN: &[&str] = &["--steps", "3000", "--actors", "2", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "2", "--seed", "1"];

#[test]
fn two_actor_run_finishes_with_complete_outputs() {
    let run_dir = fresh_run_dir("smoke");
    let mut launcher = launch(&run_dir, SMALL_RUN);
    let status = wait_with_limit(&mut launcher, Duration::from_secs(180));
    assert!(status.success(), "launcher failed: {status:?}; logs in {}", run_dir.display());

    let s = summary(&run_dir);
    for key in [
        "env", "algo", "seed", "obs_dim", "act_dim", "actors", "env_steps", "updates", "wall_s", "best_mean_test_return",
        "final_mean_test_return", "env_steps_per_s", "updates_per_s", "mean_policy_lag", "rejected_transitions", "actor_restarts",
    ] {
        assert!(s.get(key).is_some(), "summary.json lacks {key}: {s}");
    }
    assert_eq!(s["env"], "inverted_pendulum_swingup");
    assert_eq!(s["algo"], "ddpg-cos", "DDPG-COS is the default algorithm");
    assert_eq!((s["obs_dim"].as_u64(), s["act_dim"].as_u64(), s["actors"].as_u64()), (Some(5), Some(1), Some(2)));
    assert_eq!(s["completed"], true);
    let env_steps = s["env_steps"].as_u64().unwrap();
    let updates = s["updates"].as_u64().unwrap();
    assert!((3000..3300).contains(&env_steps), "{env_steps}");
    // One update per env step after the warm-up (Algorithm 1), enforced by backpressure.
    assert_eq!(updates, env_steps - 500, "replay ratio 1 after warm-up");
    assert_eq!(s["rejected_transitions"], 0);
    // Weights reached the actors: batches acted with policy version > 0 arrived.
    assert!(s["batches_from_learned_policy"].as_u64().unwrap() > 10, "{s}");
    assert!(s["mean_policy_lag"].as_f64().unwrap() > 0.0);

    let evals = csv_rows(&run_dir.join("evals.csv"));
    let steps: Vec<u64> = evals.iter().map(|r| r["env_steps"].parse().unwrap()).collect();
    assert!(steps.len() >= 3, "periodic evaluations plus the final one: {steps:?}");
    assert_eq!(*steps.last().unwrap(), env_steps, "an evaluation runs at the end");
    assert!(evals.iter().all(|r| r["episodes"] == "2" && r["mean_return"].parse::<f64>().unwrap().is_finite()));
    let best = s["best_mean_test_return"].as_f64().unwrap();
    let best_in_csv = evals.iter().map(|r| r["mean_return"].parse::<f64>().unwrap()).fold(f64::MIN, f64::max);
    assert!((best - best_in_csv).abs() <= 1e-9 * best.abs().max(1.0), "{best} vs {best_in_csv}");
    // Swingup's reward is cos(theta) per step: a 1000-step test episode lies in [-1000, 1000].
    assert!((-1000.0..=1000.0).contains(&best));

    // The overestimation probe: the critic's mean Q against the test episodes' returns.
    for r in &evals {
        let (q, ret, ratio): (f64, f64, f64) = (r["mean_q"].parse().unwrap(), r["mean_discounted_return"].parse().unwrap(), r["overestimation_ratio"].parse().unwrap());
        assert!(q.is_finite() && ret.is_finite());
        assert!((ratio - (q - ret) / ret.abs()).abs() < 1e-9 * ratio.abs().max(1.0));
    }
    assert!(s["overestimation_share_above_max"].as_f64().is_some_and(|v| (0.0..=1.0).contains(&v)));
    assert!(s["overestimation_peak_excess_pct"].as_f64().is_some());

    let train = csv_rows(&run_dir.join("train.csv"));
    assert!(train.len() >= 3);
    assert!(train.iter().any(|r| r["updates_per_s"].parse::<f64>().unwrap() > 0.0));
    // The compatible critic's figures once training runs: rates within [1 - 0.7, 1 + 0.7].
    let trained: Vec<_> = train.iter().filter(|r| r["updates"] != "0").collect();
    assert!(!trained.is_empty());
    for r in &trained {
        let (lo, hi, mean): (f64, f64, f64) = (r["rate_min"].parse().unwrap(), r["rate_max"].parse().unwrap(), r["rate_mean"].parse().unwrap());
        assert!(0.3 - 1e-6 <= lo && lo <= mean && mean <= hi && hi <= 1.7 + 1e-6, "{r:?}");
        assert!(r["baseline"].parse::<f64>().unwrap() >= 2.0 - 1e-6, "energies are at least 2");
    }
    // Q_max counts only episodes a learned policy acted from their first step to their last
    // (README, "Q_max"): each actor's first 1000-step episode began before weights reached it,
    // so unless one actor ran a second whole episode (2000 of the 3000 steps), Q_max is still
    // +infinity (null in summary.json) and no target was clipped.
    match s["q_max"].as_f64() {
        None => {
            assert!(s["q_max"].is_null(), "{}", s["q_max"]);
            for r in &trained {
                assert_eq!(r["target_clipped_share"].parse::<f64>().unwrap(), 0.0, "{r:?}");
            }
        }
        Some(q_max) => assert!(q_max <= 1.0 / (1.0 - 0.95) + 1e-6, "swingup rewards are at most 1: {q_max}"),
    }
    assert!(s["baseline_recomputations"].as_u64().unwrap() >= 1);

    // Compatibility scores at every evaluation, summed over 3 x 3 layer pairs of [0, 1] each.
    let compat = csv_rows(&run_dir.join("compat.csv"));
    assert_eq!(compat.len(), evals.len(), "one compatibility row per evaluation");
    for r in &compat {
        for index in ["cka", "nbs"] {
            let v: f64 = r[index].parse().unwrap();
            assert!((0.0..=9.0 + 1e-6).contains(&v), "{index} = {v}");
            let pairs: f64 = (1..=3).flat_map(|a| (1..=3).map(move |c| (a, c))).map(|(a, c)| r[&format!("{index}_actor{a}_critic{c}")].parse::<f64>().unwrap()).sum();
            assert!((pairs - v).abs() < 1e-9, "the score is the sum of the pairs");
        }
    }
    let last_cka: f64 = compat.last().unwrap()["cka"].parse().unwrap();
    // serde_json's default float parser may be one ulp off: compare with a tolerance.
    let summary_cka = s["cka"].as_f64().expect("a finite cka in summary.json");
    assert!((summary_cka - last_cka).abs() <= 1e-12 * last_cka.abs(), "summary {summary_cka} vs compat.csv {last_cka}");

    // The final networks are saved, and the offline tool scores them: an actor against itself
    // has 1 on the diagonal of its per-pair matrix.
    for net in ["actor", "critic", "actor_target", "critic_target", "replay"] {
        assert!(run_dir.join("networks").join(format!("{net}.safetensors")).exists(), "{net}");
    }
    // The end-of-run checkpoint holds the same actor as networks/, so scoring one against the
    // other compares a network with itself.
    let checkpoint = std::fs::read_dir(run_dir.join("checkpoints")).unwrap().map(|e| e.unwrap().path()).max().expect("a final checkpoint");
    let out = std::process::Command::new(cocrit_tests::bin_dir().join("cocrit-compat"))
        .args(["--first", &format!("{}:actor", checkpoint.display()), "--second", &format!("{}:actor", run_dir.display())])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let offline: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for i in 0..3 {
        assert!((offline["cka_pairs"][i][i].as_f64().unwrap() - 1.0).abs() < 1e-6, "{offline}");
    }
    let config = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    assert!(config.contains("actors = 2") && config.contains("steps = 3000"), "{config}");

    // The same run dir is refused, and nothing in it is touched.
    let before = std::fs::read(run_dir.join("summary.json")).unwrap();
    let mut again = launch(&run_dir, SMALL_RUN);
    assert!(!wait_with_limit(&mut again, Duration::from_secs(30)).success());
    assert_eq!(std::fs::read(run_dir.join("summary.json")).unwrap(), before);
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn run_survives_an_actor_killed_repeatedly_with_sigkill() {
    let run_dir = fresh_run_dir("crash");
    let args = ["--algo", "ddpg", "--steps", "6000", "--actors", "2", "--warmup", "500", "--eval-every", "2500", "--eval-episodes", "1", "--seed", "2"];
    let mut launcher = launch(&run_dir, &args);
    let run_dir_text = run_dir.to_str().unwrap().to_string();

    // Once training is under way, kill actor 0 three times over (each restart gets a new pid).
    let start = Instant::now();
    let mut killed = Vec::new();
    while killed.len() < 3 {
        assert!(start.elapsed() < Duration::from_secs(90), "actor 0 was not (re)started in time: killed {killed:?}");
        let updating = std::fs::read_to_string(run_dir.join("train.csv")).map(|t| t.lines().count() >= 3).unwrap_or(false);
        let pids = pids_matching(&["cocrit-actor", &run_dir_text, "--actor-id 0"]);
        if let Some(&pid) = pids.iter().find(|p| !killed.contains(*p))
            && updating
        {
            // Let the new incarnation live long enough not to count as an early death.
            std::thread::sleep(Duration::from_millis(500));
            kill(Pid::from_raw(pid), Signal::SIGKILL).unwrap();
            killed.push(pid);
        }
        std::thread::sleep(Duration::from_millis(100));
    }

    let status = wait_with_limit(&mut launcher, Duration::from_secs(180));
    assert!(status.success(), "launcher failed after the kill: {status:?}");
    let s = summary(&run_dir);
    assert_eq!(s["actor_restarts"].as_u64().unwrap(), 3, "{s}");
    // Each killed actor left a dead iceoryx2 node, found by dead-node detection and removed.
    assert!(s["dead_nodes_cleaned"].as_u64().unwrap() >= 3, "{s}");
    assert_eq!(s["completed"], true);
    assert!(s["env_steps"].as_u64().unwrap() >= 5000);
    assert!(pids_matching(&["cocrit-actor", &run_dir_text]).is_empty(), "no process of the run outlives it");
    std::fs::remove_dir_all(&run_dir).unwrap();
}
