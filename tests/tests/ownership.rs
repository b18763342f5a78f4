//! One run, one owner: the run's processes do not outlive their launcher.

use cocrit_tests::{fresh_run_dir, launch, pids_matching};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::time::{Duration, Instant};

#[test]
fn a_launcher_killed_with_sigkill_leaves_no_process_of_its_run() {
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

    kill(Pid::from_raw(launcher.id() as i32), Signal::SIGKILL).unwrap();
    launcher.wait().unwrap();
    let start = Instant::now();
    while !of_the_run().is_empty() {
        assert!(start.elapsed() < Duration::from_secs(10), "still running 10 s after the launcher died: {:?}", of_the_run());
        std::thread::sleep(Duration::from_millis(100));
    }
    eprintln!("every process of the run ended {:?} after the launcher", start.elapsed());
    std::fs::remove_dir_all(&run_dir).unwrap();
}
