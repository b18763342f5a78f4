//! One run, one owner: a second launcher on a run dir in use is refused, and the run's
//! processes do not outlive their launcher.

use cocrit_tests::{bin_dir, fresh_run_dir, launch, pids_matching};
use nix::fcntl::{Flock, FlockArg};
use std::process::{Command, Stdio};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::time::{Duration, Instant};

#[test]
fn a_run_dir_in_use_refuses_a_second_launcher_and_sigkill_of_the_launcher_leaves_no_process() {
    let run_dir = fresh_run_dir("launcher-kill");
    let args = ["--steps", "200000", "--actors", "1", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1", "--seed", "6"];
    let mut launcher = launch(&run_dir, &args);
    let dir = run_dir.to_str().unwrap();
    let of_the_run = || [pids_matching(&["cocrit-learner", dir]), pids_matching(&["cocrit-actor", dir])].concat();
    // Learner, actor and evaluator up.
    let start = Instant::now();
    while of_the_run().len() < 3 {
        assert!(start.elapsed() < Duration::from_secs(120), "the run's three processes did not start: {:?}", of_the_run());
        std::thread::sleep(Duration::from_millis(100));
    }

    // A second launcher, resuming or starting anew on the same dir, is refused with the pid.
    for second in [vec!["--resume", dir], vec!["--steps", "3000", "--warmup", "500", "--run-dir", dir]] {
        let out = Command::new(bin_dir().join("cocrit-launch")).args(&second).stdin(Stdio::null()).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{second:?}: {stderr}");
        assert!(stderr.contains("is in use") && stderr.contains(&format!("launcher pid {}", launcher.id())), "{second:?}: {stderr}");
    }

    kill(Pid::from_raw(launcher.id() as i32), Signal::SIGKILL).unwrap();
    launcher.wait().unwrap();
    let start = Instant::now();
    while !of_the_run().is_empty() {
        assert!(start.elapsed() < Duration::from_secs(10), "still running 10 s after the launcher died: {:?}", of_the_run());
        std::thread::sleep(Duration::from_millis(100));
    }
    eprintln!("every process of the run ended {:?} after the launcher", start.elapsed());
    // With its owners gone the kernel releases the lock: a process leaves /proc's command lines
    // (its memory goes) a moment before its files close, so the lock is waited for, briefly.
    let start = Instant::now();
    while Flock::lock(std::fs::File::open(run_dir.join("run.lock")).unwrap(), FlockArg::LockExclusiveNonblock).is_err() {
        assert!(start.elapsed() < Duration::from_secs(5), "the run dir is not free 5 s after its processes ended");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::fs::remove_dir_all(&run_dir).unwrap();
}

/// The env steps of the run's newest train.csv row (0 before the first).
fn logged_env_steps(run_dir: &std::path::Path) -> u64 {
    let text = std::fs::read_to_string(run_dir.join("train.csv")).unwrap_or_default();
    text.lines().skip(1).last().and_then(|l| l.split(',').next()?.parse().ok()).unwrap_or(0)
}

#[test]
fn sigint_writes_a_checkpoint_at_the_stop_and_the_resume_continues_from_its_env_step() {
    let run_dir = fresh_run_dir("graceful-stop");
    // No periodic checkpoint before the stop: the only one is the stop's.
    let args = ["--steps", "6000", "--actors", "1", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1", "--checkpoint-every", "100000", "--seed", "7"];
    let mut launcher = launch(&run_dir, &args);
    let start = Instant::now();
    while logged_env_steps(&run_dir) < 2000 {
        assert!(start.elapsed() < Duration::from_secs(120), "the run did not reach 2000 env steps");
        std::thread::sleep(Duration::from_millis(50));
    }
    kill(Pid::from_raw(launcher.id() as i32), Signal::SIGINT).unwrap();
    let status = cocrit_tests::wait_with_limit(&mut launcher, Duration::from_secs(90));
    assert_eq!(status.code(), Some(130), "an interrupted run exits 130");
    let stopped = cocrit_tests::summary(&run_dir);
    assert_eq!(stopped["completed"], false, "{stopped}");
    let stopped_at = stopped["env_steps"].as_u64().unwrap();
    assert!((2000..6000).contains(&stopped_at), "{stopped}");
    let checkpoint = run_dir.join("checkpoints").join(format!("ckpt-{stopped_at:012}"));
    assert!(checkpoint.join("state.bin").exists(), "the stop wrote its checkpoint at {stopped_at}");

    let mut resumed = cocrit_tests::launch_raw(&["--resume", run_dir.to_str().unwrap()]);
    assert!(cocrit_tests::wait_with_limit(&mut resumed, Duration::from_secs(240)).success());
    let resumes = std::fs::read_to_string(run_dir.join("resumes.jsonl")).unwrap();
    let resume: serde_json::Value = serde_json::from_str(resumes.lines().next().unwrap()).unwrap();
    assert_eq!(resume["env_steps"], stopped_at, "the resume starts where the stop was: {resume}");
    assert_eq!(resume["updates"], stopped["updates"], "{resume}");
    let done = cocrit_tests::summary(&run_dir);
    assert_eq!(done["completed"], true, "{done}");
    let steps: Vec<u64> = cocrit_tests::csv_rows(&run_dir.join("evals.csv")).iter().map(|r| r["env_steps"].parse().unwrap()).collect();
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "evaluations strictly increasing, none twice: {steps:?}");
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn an_actor_whose_parent_dies_stops_on_its_own() {
    // The second line behind the parent-death signal: an actor started by a shell that exits at
    // once (no launcher, so no parent-death signal is set up) notices its parent is gone.
    let run_dir = fresh_run_dir("orphan-actor");
    std::fs::create_dir_all(&run_dir).unwrap();
    std::fs::write(run_dir.join("config.toml"), "[run]\nsteps = 100000\nwarmup = 500\nactors = 1\n").unwrap();
    let actor = bin_dir().join("cocrit-actor");
    // The shell names itself as the actor's launcher, as the launcher does.
    let script = format!("{}=$$ '{}' --run-dir '{}' --actor-id 0 > /dev/null 2>&1 & echo $!", cocrit_protocol::services::LAUNCHER_PID_ENV, actor.display(), run_dir.display());
    let out = Command::new("sh").args(["-c", &script]).output().unwrap();
    let pid: i32 = String::from_utf8_lossy(&out.stdout).trim().parse().expect("the actor's pid");
    let alive = || std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z "));
    let start = Instant::now();
    while alive() {
        assert!(start.elapsed() < Duration::from_secs(10), "the orphaned actor {pid} still runs after 10 s");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::fs::remove_dir_all(&run_dir).unwrap();
}
