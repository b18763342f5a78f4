//! Helpers for the multi-process integration tests: where the release binaries are, temporary
//! run dirs, reading what a run left behind, and network namespaces as hosts ([`netns`]).

pub mod netns;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The folder of the built binaries (`target/release`), found from the test executable.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(Path::parent).expect("target/<profile>/deps").to_path_buf();
    assert!(dir.join("cocrit-launch").exists(), "build the binaries first: cargo build --release --bins (deploy/test.sh does)");
    dir
}

/// A fresh, not yet existing run dir path unique to this test.
pub fn fresh_run_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cocrit-it-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Starts the launcher with `args` (plus `--run-dir`).
pub fn launch(run_dir: &Path, args: &[&str]) -> Child {
    launch_raw(&[args, &["--run-dir", run_dir.to_str().expect("utf-8 path")]].concat())
}

/// Starts the launcher with exactly `args` (the processes' logs are in the run's `logs/`).
pub fn launch_raw(args: &[&str]) -> Child {
    Command::new(bin_dir().join("cocrit-launch")).args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("starting the launcher")
}

/// Waits until `path` exists, at most `limit`.
pub fn wait_for_path(path: &Path, limit: Duration) {
    let start = Instant::now();
    while !path.exists() {
        assert!(start.elapsed() < limit, "{} did not appear within {limit:?}", path.display());
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Waits for `child` at most `limit`; kills it and panics past that.
pub fn wait_with_limit(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("waiting for the launcher") {
            return status;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("the run did not finish within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Waits until each run has written a checkpoint (at most `limit` in all), then SIGKILLs its
/// learner (the one process of the run's learner; the supervisor restarts it, resuming the
/// checkpoint). The runs are watched together, so a run that checkpoints while another is
/// still waited for is not left to finish before its learner is killed.
pub fn kill_learners_after_first_checkpoint<P: AsRef<Path>>(run_dirs: &[P], limit: Duration) {
    let start = Instant::now();
    let mut waiting: Vec<&Path> = run_dirs.iter().map(AsRef::as_ref).collect();
    while !waiting.is_empty() {
        waiting.retain(|run_dir| {
            let checkpointed = std::fs::read_dir(run_dir.join("checkpoints")).is_ok_and(|d| d.filter_map(|e| e.ok()).any(|e| e.file_name().to_string_lossy().starts_with("ckpt-")));
            if checkpointed {
                let learner = pids_matching(&["cocrit-learner", run_dir.to_str().expect("utf-8 path")]);
                assert_eq!(learner.len(), 1, "one learner of {}", run_dir.display());
                nix::sys::signal::kill(nix::unistd::Pid::from_raw(learner[0]), nix::sys::signal::Signal::SIGKILL).expect("killing the learner");
            }
            !checkpointed
        });
        assert!(start.elapsed() < limit, "no checkpoint within {limit:?} in {waiting:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `summary.json` of a finished run.
pub fn summary(run_dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(run_dir.join("summary.json")).expect("summary.json exists");
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// The rows of a CSV file of the run as header-keyed maps.
pub fn csv_rows(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let mut reader = csv::Reader::from_path(path).expect("csv file exists");
    reader.deserialize().map(|r| r.expect("csv row")).collect()
}

/// Pids of live processes whose command line contains every one of `needles`.
pub fn pids_matching(needles: &[&str]) -> Vec<i32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").expect("/proc") {
        let Ok(entry) = entry else { continue };
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        if needles.iter().all(|n| cmdline.contains(n)) {
            out.push(pid);
        }
    }
    out
}

/// Runs the Python unittest files in `dir` (relative to the repository root) with the set-up's
/// interpreter (`COCRIT_PYTHON`, or `python3` from PATH, which the scripts make `.venv`'s);
/// fails the test, with Python's output, unless they pass and at least `min_tests` ran, none
/// skipped.
pub fn python_tests_pass(dir: &str, min_tests: usize) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(std::env::var_os("COCRIT_PYTHON").unwrap_or_else(|| "python3".into()))
        .args(["-m", "unittest", "discover", "-v", "-s", dir])
        .current_dir(&root)
        .output()
        .expect("starting python (deploy/setup.sh installs the Python packages into .venv)");
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the Python tests in {dir} failed:\n{text}");
    let ran: usize = text.lines().find_map(|l| l.strip_prefix("Ran ")).and_then(|l| l.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(ran >= min_tests && !text.contains("skipped"), "too few tests ran in {dir}, or some were skipped:\n{text}");
}
