//! Packs of runs in one learner (`deploy/launch.sh --seeds/--sweep`), end to end on real
//! processes: each run's files as a run alone, a run gone non-finite stopped with its summary
//! saying why while the other completes, a killed actor restarted in its own run only, a pack
//! stopped mid-run resumed run by run (one alone, the rest as the pack), and a lockstep pack whose
//! runs update each with the kernels of a run alone writing the seeds' evals.csv byte for byte.

use cocrit_tests::{bin_dir, fresh_run_dir, launch, pids_matching, summary, wait_for_path, wait_with_limit};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const COMMON: [&str; 10] = ["--steps", "4000", "--actors", "1", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1"];

fn eval_steps(run_dir: &Path) -> Vec<u64> {
    cocrit_tests::csv_rows(&run_dir.join("evals.csv")).iter().map(|r| r["env_steps"].parse().unwrap()).collect()
}

fn has_checkpoint(run_dir: &Path) -> bool {
    std::fs::read_dir(run_dir.join("checkpoints")).is_ok_and(|d| d.filter_map(|e| e.ok()).any(|e| e.file_name().to_string_lossy().starts_with("ckpt-")))
}

#[test]
fn a_sweeps_run_gone_non_finite_is_stopped_and_says_why_while_the_other_completes_and_a_killed_actor_restarts_in_its_run_only() {
    let parent = fresh_run_dir("pack-sweep");
    let mut child = launch(&parent, &[&COMMON[..], &["--sweep", "learner.critic_lr=0.0003,1e30", "--seed", "2"]].concat());
    let (good, bad) = (parent.join("critic_lr-0.0003"), parent.join("critic_lr-1e30"));
    wait_for_path(&good.join("train.csv"), Duration::from_secs(60));
    let actor = pids_matching(&["cocrit-actor", good.to_str().unwrap(), "--actor-id"]);
    assert_eq!(actor.len(), 1, "one actor in {}", good.display());
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(actor[0]), nix::sys::signal::Signal::SIGKILL).unwrap();
    let status = wait_with_limit(&mut child, Duration::from_secs(240));
    assert_eq!(status.code(), Some(1), "a pack with a run that did not complete exits 1");
    let pack: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(parent.join("pack.json")).unwrap()).unwrap();
    assert_eq!(pack["runs"], serde_json::json!(["critic_lr-0.0003", "critic_lr-1e30"]));
    let (ok, stopped) = (summary(&good), summary(&bad));
    assert_eq!((ok["completed"].as_bool(), ok["env_steps"].as_u64() >= Some(4000), ok["stopped_because"].is_null()), (Some(true), true, true));
    assert_eq!(stopped["completed"], false);
    let why = stopped["stopped_because"].as_str().unwrap_or_default();
    assert!(why.contains("non-finite"), "{stopped}");
    assert!(stopped["env_steps"].as_u64().unwrap() < 4000, "stopped before its budget: {stopped}");
    assert_eq!((ok["actor_restarts"].as_u64(), stopped["actor_restarts"].as_u64()), (Some(1), Some(0)), "the killed actor's run alone restarted one");
    assert_eq!(ok["learner_epoch"], 1, "the learner of both never restarted");
    for run in [&good, &bad] {
        for file in ["config.toml", "evals.csv", "train.csv", "compat.csv", "summary.json", "logs/actor-0.log", "logs/evaluator.log"] {
            assert!(run.join(file).exists(), "{} has {file}", run.display());
        }
    }
    assert_eq!(eval_steps(&good).len(), 4, "an evaluation every 1000 steps and the last");
    assert!(parent.join("logs/learner.log").exists(), "the one learner's log is the pack's");
    let lr: toml::Table = toml::from_str(&std::fs::read_to_string(bad.join("config.toml")).unwrap()).unwrap();
    assert_eq!(lr["learner"]["critic_lr"].as_float(), Some(1e30), "each run's config.toml holds its own value");
    std::fs::remove_dir_all(&parent).unwrap();
}

#[test]
fn a_pack_stopped_mid_run_resumes_run_by_run_one_alone_and_the_rest_as_the_pack() {
    let parent = fresh_run_dir("pack-resume");
    let mut child = launch(&parent, &[&COMMON[..], &["--seeds", "0-1", "--checkpoint-every", "1000"]].concat());
    let (s0, s1) = (parent.join("s0"), parent.join("s1"));
    let start = std::time::Instant::now();
    while !(has_checkpoint(&s0) && has_checkpoint(&s1)) {
        assert!(start.elapsed() < Duration::from_secs(120), "no checkpoint in both runs within 120 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(child.id() as i32), nix::sys::signal::Signal::SIGTERM).unwrap();
    assert_eq!(wait_with_limit(&mut child, Duration::from_secs(90)).code(), Some(143));
    for run in [&s0, &s1] {
        assert_eq!(summary(run)["completed"], false, "stopped mid-run, with a checkpoint where it stood");
    }
    let resume = |dir: &Path| Command::new(bin_dir().join("cocrit-launch")).arg("--resume").arg(dir).output().unwrap();
    // One run of the pack alone: a run dir like any other.
    let alone = resume(&s1);
    assert!(alone.status.success(), "{}", String::from_utf8_lossy(&alone.stderr));
    assert_eq!(summary(&s1)["completed"], true);
    // The pack: the finished run is left out, the other continues from its own checkpoint.
    let pack = resume(&parent);
    let said = String::from_utf8_lossy(&pack.stderr);
    assert!(pack.status.success(), "{said}");
    assert!(said.contains("s1: finished"), "{said}");
    let s0_summary = summary(&s0);
    assert_eq!((s0_summary["completed"].as_bool(), s0_summary["env_steps"].as_u64() >= Some(4000), s0_summary["learner_epoch"].as_u64()), (Some(true), true, Some(2)));
    for run in [&s0, &s1] {
        let steps = eval_steps(run);
        assert!(steps.len() == 4 && steps.windows(2).all(|w| w[0] < w[1]), "{}: every evaluation once: {steps:?}", run.display());
        let resumes = std::fs::read_to_string(run.join("resumes.jsonl")).unwrap();
        assert_eq!(resumes.lines().count(), 1, "{}: {resumes}", run.display());
    }
    let again = resume(&parent);
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("nothing to resume"));
    std::fs::remove_dir_all(&parent).unwrap();
}

#[test]
fn a_lockstep_pack_updating_each_run_as_alone_writes_each_seeds_evaluations_byte_for_byte() {
    let parent = fresh_run_dir("pack-each");
    std::fs::create_dir_all(&parent).unwrap();
    let config = parent.join("each.toml");
    std::fs::write(&config, "[learner]\npack_update = \"each\"\n").unwrap();
    let flags = ["--lockstep", "--steps", "3000", "--warmup", "1000", "--eval-every", "1000", "--eval-episodes", "1", "--config", config.to_str().unwrap()];
    let pack = parent.join("pack");
    let mut child = launch(&pack, &[&flags[..], &["--seeds", "0-2"]].concat());
    assert!(wait_with_limit(&mut child, Duration::from_secs(240)).success());
    for seed in 0..3 {
        let alone = parent.join(format!("alone-s{seed}"));
        let mut child = launch(&alone, &[&flags[..], &["--seed", &seed.to_string()]].concat());
        assert!(wait_with_limit(&mut child, Duration::from_secs(240)).success());
        let (ours, theirs) = (std::fs::read(pack.join(format!("s{seed}/evals.csv"))).unwrap(), std::fs::read(alone.join("evals.csv")).unwrap());
        assert!(ours == theirs, "seed {seed}: the packed run's evals.csv differs from the seed alone's:\n{}\n---\n{}", String::from_utf8_lossy(&ours), String::from_utf8_lossy(&theirs));
        assert_eq!(eval_steps(&alone).len(), 3, "an evaluation every 1000 steps and the last");
    }
    std::fs::remove_dir_all(&parent).unwrap();
}
