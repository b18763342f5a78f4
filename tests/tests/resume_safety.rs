//! Nothing of a run is lost, and nothing fails silently, on real launches: a resume with no
//! checkpoint that verifies is refused and the run kept (and `--resume-from-scratch` keeps it
//! too); an emptied or edited config.toml is refused before anything starts; a full disk stops
//! the run with the path named and no partial checkpoint left; the learner's cause reaches its
//! log on a terminal too.

use cocrit_tests::{bin_dir, fresh_run_dir, launch, wait_with_limit};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

const LIMIT: Duration = Duration::from_secs(240);
/// A small swing-up run with two checkpoints (at 1000 and 2000 steps) and three evaluations.
const SMALL_RUN: [&str; 14] = ["--steps", "2500", "--actors", "1", "--warmup", "500", "--eval-every", "1000", "--eval-episodes", "1", "--checkpoint-every", "1000", "--seed", "5"];

/// Runs the launcher with `args` to its end; its exit code and stderr.
fn launcher(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(bin_dir().join("cocrit-launch")).args(args).env("RUST_BACKTRACE", "1").stdin(Stdio::null()).output().expect("starting the launcher");
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

fn finished_small_run(name: &str) -> PathBuf {
    let run_dir = fresh_run_dir(name);
    assert!(wait_with_limit(&mut launch(&run_dir, &SMALL_RUN), LIMIT).success());
    run_dir
}

fn checkpoints(run_dir: &Path) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(run_dir.join("checkpoints")).map(|d| d.map(|e| e.unwrap().path()).collect()).unwrap_or_default();
    dirs.sort();
    dirs
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

#[test]
fn a_resume_without_a_checkpoint_that_verifies_is_refused_and_the_run_kept() {
    let run_dir = finished_small_run("resume-none-valid");
    let dir = run_dir.to_str().unwrap();
    let evals = read(&run_dir.join("evals.csv"));
    let found = checkpoints(&run_dir);
    assert_eq!(found.len(), 2, "{found:?}");
    for ckpt in &found {
        let state = ckpt.join("state.bin");
        let bytes = std::fs::read(&state).unwrap();
        std::fs::write(&state, &bytes[..100]).unwrap();
    }
    let log_before = read(&run_dir.join("logs/learner.log"));

    let (code, stderr) = launcher(&["--resume", dir]);
    assert_eq!(code, Some(2), "{stderr}");
    for ckpt in &found {
        assert!(stderr.contains(&format!("{}: ", ckpt.display())), "each checkpoint is named: {stderr}");
    }
    assert!(stderr.contains("no checkpoint verifies") && stderr.contains("truncated") && stderr.contains("--resume-from-scratch"), "{stderr}");
    assert!(!stderr.contains("backtrace"), "{stderr}");
    assert_eq!(read(&run_dir.join("evals.csv")), evals, "the run's evaluations are untouched");
    assert_eq!(checkpoints(&run_dir), found, "the damaged checkpoints stay for a repair");
    assert_eq!(read(&run_dir.join("logs/learner.log")), log_before, "no learner was started");

    std::fs::remove_dir_all(run_dir.join("checkpoints")).unwrap();
    let (code, stderr) = launcher(&["--resume", dir]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("there is no checkpoint in"), "{stderr}");
    assert_eq!(read(&run_dir.join("evals.csv")), evals);

    // Starting over keeps the run dir as it was beside the new run.
    let (code, stderr) = launcher(&["--resume-from-scratch", dir]);
    assert_eq!(code, Some(0), "{stderr}");
    let parent = run_dir.parent().unwrap();
    let name = run_dir.file_name().unwrap().to_str().unwrap();
    let kept: Vec<PathBuf> = std::fs::read_dir(parent).unwrap().map(|e| e.unwrap().path()).filter(|p| p.file_name().unwrap().to_str().unwrap().starts_with(&format!("{name}.before-"))).collect();
    assert_eq!(kept.len(), 1, "{kept:?}");
    assert!(stderr.contains(&kept[0].display().to_string()), "the kept dir is named: {stderr}");
    assert_eq!(read(&kept[0].join("evals.csv")), evals, "the former run is kept whole");
    assert_eq!(cocrit_tests::summary(&run_dir)["completed"], true);
    assert_eq!(checkpoints(&run_dir).len(), 2);
    std::fs::remove_dir_all(&run_dir).unwrap();
    std::fs::remove_dir_all(&kept[0]).unwrap();
}

#[test]
fn a_run_dirs_config_emptied_or_changed_is_refused_before_anything_starts() {
    let run_dir = finished_small_run("resume-config");
    let dir = run_dir.to_str().unwrap();
    let config = run_dir.join("config.toml");
    let original = read(&config);
    let log_before = read(&run_dir.join("logs/learner.log"));

    std::fs::write(&config, "").unwrap();
    let (code, stderr) = launcher(&["--resume", dir]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains(&config.display().to_string()) && stderr.contains("lacks acting.") && stderr.contains("of the settings the launcher wrote"), "{stderr}");
    std::fs::write(&config, &original[..original.len() / 2]).unwrap();
    let (code, stderr) = launcher(&["--resume", dir]);
    assert_eq!(code, Some(2), "a truncated config is refused: {stderr}");

    let hopper = original.replace("env = \"inverted_pendulum_swingup\"", "env = \"hopper\"");
    assert_ne!(hopper, original);
    std::fs::write(&config, hopper).unwrap();
    let (code, stderr) = launcher(&["--resume", dir]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("run.env: inverted_pendulum_swingup in the checkpoint, hopper in config.toml"), "{stderr}");
    assert!(stderr.contains("the env's observation size: 5 in the checkpoint, 15 in config.toml"), "{stderr}");
    let wider = original.replace("hidden = 256", "hidden = 64");
    assert_ne!(wider, original);
    std::fs::write(&config, wider).unwrap();
    let (code, stderr) = launcher(&["--resume", dir]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("learner.hidden: 256 in the checkpoint, 64 in config.toml"), "{stderr}");
    assert_eq!(read(&run_dir.join("logs/learner.log")), log_before, "no learner was started");
    assert_eq!(checkpoints(&run_dir).len(), 2);
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn a_full_disk_stops_the_run_with_the_path_named_and_leaves_no_partial_checkpoint() {
    // A private mount namespace with an 8 MiB tmpfs for the run dir: the first checkpoint
    // (5.0 MiB of networks, optimizer moments and rows) fits, the second does not.
    let probe = Command::new("unshare").args(["--mount", "--propagation", "private", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"]).output();
    if !probe.is_ok_and(|o| o.status.success()) {
        assert!(std::env::var_os("CI").is_none(), "CI must run this test: it needs `unshare --mount` and tmpfs mounts (root)");
        eprintln!("skipped: this test needs `unshare --mount` and tmpfs mounts (root)");
        return;
    }
    let disk = fresh_run_dir("full-disk");
    std::fs::create_dir_all(&disk).unwrap();
    let run = disk.join("run");
    let launcher = bin_dir().join("cocrit-launch");
    let args = SMALL_RUN.join(" ");
    // After the refusal: what is left, then the same run resumed once the disk is larger.
    let script = format!(
        "mount -t tmpfs -o size=8m tmpfs {disk} && {{ RUST_BACKTRACE=1 {launcher} {args} --run-dir {run}; echo \"first exit $?\"; \
         echo left: $(ls -a {run}/checkpoints); mount -o remount,size=64m {disk}; {launcher} --resume {run}; echo \"resume exit $?\"; \
         cp {run}/summary.json {run}/evals.csv {out}/ 2>/dev/null; }}",
        disk = disk.display(),
        launcher = launcher.display(),
        run = run.display(),
        out = std::env::temp_dir().display(),
    );
    let out = Command::new("unshare").args(["--mount", "--propagation", "private", "sh", "-c", &script]).stdin(Stdio::null()).output().unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("first exit 2"), "a full disk is not restarted into: {stdout}\n{stderr}");
    assert!(stderr.contains("No space left on device") && stderr.contains(&format!("{}/checkpoints/.tmp-ckpt-", run.display())), "the path and the operation are named: {stderr}");
    assert!(!stderr.contains("died 5 times") && !stderr.contains("backtrace"), "{stderr}");
    let left = stdout.lines().find(|l| l.starts_with("left:")).unwrap();
    assert!(left.contains("ckpt-000000001") && !left.contains(".tmp-"), "the good checkpoint stays and no partial one: {left}");
    assert!(stdout.contains("resume exit 0"), "with room again the run resumes: {stdout}\n{stderr}");
    std::fs::remove_dir_all(&disk).unwrap();
}

#[test]
fn the_learners_cause_reaches_its_log_when_the_launch_is_on_a_terminal() {
    if Path::new("/dev/nvidia0").exists() {
        eprintln!("skipped: this machine has a GPU, and the test's learner fails for want of one");
        return;
    }
    // `script` gives the launcher a terminal; the learner then keeps the terminal as its
    // stderr (for its progress bar) and refuses `learner.device = "cuda"` without a GPU.
    let run_dir = fresh_run_dir("terminal-log");
    let command = format!("{} --steps 2000 --warmup 500 --device cuda --run-dir {}", bin_dir().join("cocrit-launch").display(), run_dir.display());
    let out = Command::new("script").args(["-qec", &command, "/dev/null"]).stdin(Stdio::null()).output().expect("starting script (util-linux)");
    let terminal = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(2), "{terminal}");
    assert!(terminal.contains("no restart mends") && terminal.contains("cuda"), "{terminal}");
    assert!(!terminal.contains("died 5 times"), "the learner is not started five times: {terminal}");
    let log = read(&run_dir.join("logs/learner.log"));
    assert!(log.lines().any(|l| l.starts_with("Error: ") && l.contains("cuda")), "the cause is in the log too:\n{log}");
    std::fs::remove_dir_all(&run_dir).unwrap();
}
