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
    // With its owners gone the kernel has released the lock.
    let lock = std::fs::File::open(run_dir.join("run.lock")).unwrap();
    assert!(Flock::lock(lock, FlockArg::LockExclusiveNonblock).is_ok(), "the run dir is free again");
    std::fs::remove_dir_all(&run_dir).unwrap();
}
