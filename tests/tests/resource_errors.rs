//! Shared-memory resources a run cannot get: a full /dev/shm and a service it cannot create
//! each stop the run with an error that names the cause, instead of a crash loop.

use cocrit_protocol::RunNamespace;
use cocrit_tests::{bin_dir, fresh_run_dir};
use iceoryx2::prelude::*;
use std::process::{Command, Stdio};

/// Runs the launcher on a small swingup run; returns its exit success and its stderr.
fn launch_capturing(shell_prefix: Option<&str>, run_dir: &std::path::Path) -> (bool, String) {
    let (code, stderr) = launch_with_code(shell_prefix, run_dir);
    (code == Some(0), stderr)
}

/// [`launch_capturing`] with the exit code, and `RUST_BACKTRACE=1` as a user debugging it has.
fn launch_with_code(shell_prefix: Option<&str>, run_dir: &std::path::Path) -> (Option<i32>, String) {
    let launcher = bin_dir().join("cocrit-launch");
    let args = format!("{} --steps 2000 --warmup 500 --run-dir {}", launcher.display(), run_dir.display());
    let mut cmd = match shell_prefix {
        Some(prefix) => {
            let mut c = Command::new("unshare");
            c.args(["--mount", "--propagation", "private", "sh", "-c", &format!("{prefix} && exec {args}")]);
            c
        }
        None => {
            let mut c = Command::new(&launcher);
            c.args(["--steps", "2000", "--warmup", "500", "--run-dir", run_dir.to_str().unwrap()]);
            c
        }
    };
    let out = cmd.env("RUST_BACKTRACE", "1").stdin(Stdio::null()).output().expect("starting the launcher");
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

/// Whether this machine lets a test mount a private tmpfs over /dev/shm (root, `unshare`).
fn private_dev_shm_possible() -> bool {
    let probe = Command::new("unshare").args(["--mount", "--propagation", "private", "sh", "-c", "mount -t tmpfs -o size=256k tmpfs /dev/shm"]).output();
    let possible = probe.is_ok_and(|o| o.status.success());
    if !possible {
        eprintln!("skipped: this test needs `unshare --mount` and tmpfs mounts (root)");
    }
    possible
}

#[test]
fn a_dev_shm_too_small_for_the_run_is_refused_before_it_starts() {
    if !private_dev_shm_possible() {
        return;
    }
    // A private mount namespace with a 256 KiB /dev/shm: the swing-up run needs ~28 MiB.
    let run_dir = fresh_run_dir("shm-small");
    let (code, stderr) = launch_with_code(Some("mount -t tmpfs -o size=256k tmpfs /dev/shm"), &run_dir);
    assert_eq!(code, Some(2), "a refusal before the start: {stderr}");
    assert!(stderr.contains("the run needs 2") && stderr.contains("MiB of shared memory but /dev/shm has 0.2 MiB free"), "{stderr}");
    assert!(stderr.contains("mount -o remount,size=1G /dev/shm"), "the advice names the path: {stderr}");
    assert!(!stderr.contains("restarting it") && !stderr.to_lowercase().contains("backtrace"), "nothing is started, and one line says why: {stderr}");
    assert!(!run_dir.exists(), "a refused run leaves no run dir behind");
}

#[test]
fn a_dev_shm_that_fills_up_during_the_run_stops_it_with_the_cause_named() {
    if !private_dev_shm_possible() {
        return;
    }
    // Room for the run's segments (~28 MiB, checked before the start), then, two seconds in,
    // another program fills the rest: tmpfs hands out pages only when first written, so the
    // run's next new page is a SIGBUS.
    let run_dir = fresh_run_dir("shm-full");
    // (Its first evaluation result, written at the end, needs fresh pages at the latest.)
    let prefix = "mount -t tmpfs -o size=30m tmpfs /dev/shm && { (sleep 2; dd if=/dev/zero of=/dev/shm/filler bs=1M 2>/dev/null) & }";
    let (ok, stderr) = launch_capturing(Some(prefix), &run_dir);
    assert!(!ok, "the run cannot succeed: {stderr}");
    assert!(stderr.contains("ran out of shared memory") && stderr.contains("/dev/shm has") && stderr.contains("MiB free"), "{stderr}");
    assert!(!stderr.contains("restarting it"), "no restart loop on a full /dev/shm: {stderr}");
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn a_service_that_cannot_be_created_stops_the_run_with_its_name() {
    let run_dir = fresh_run_dir("foreign-service");
    std::fs::create_dir_all(&run_dir).unwrap();
    let namespace = RunNamespace::for_run_dir(&run_dir).unwrap();
    std::fs::remove_dir_all(&run_dir).unwrap();
    set_log_level(LogLevel::Error);
    // A foreign process holds the run's transitions service with another payload type.
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name = ServiceName::new(&namespace.service("transitions")).unwrap();
    let _foreign = node.service_builder(&name).publish_subscribe::<u64>().create().unwrap();

    let (ok, stderr) = launch_capturing(None, &run_dir);
    assert!(!ok, "{stderr}");
    assert!(stderr.contains("died 5 times right after starting: ") && stderr.contains(&namespace.service("transitions")), "{stderr}");
    assert!(stderr.contains("another protocol"), "the cause is named: {stderr}");
    std::fs::remove_dir_all(&run_dir).unwrap();
}

#[test]
fn a_learner_that_panics_at_its_start_is_reported_with_its_panic_message() {
    // The launcher starts the learner found next to itself: a copy of the launcher beside a
    // stand-in learner that panics as a Rust program does (message on stderr, exit 101).
    let bin = std::env::temp_dir().join(format!("cocrit-it-panicking-bin-{}", std::process::id()));
    std::fs::create_dir_all(&bin).unwrap();
    std::fs::copy(bin_dir().join("cocrit-launch"), bin.join("cocrit-launch")).unwrap();
    std::fs::copy(bin_dir().join("cocrit-actor"), bin.join("cocrit-actor")).unwrap();
    let learner = bin.join("cocrit-learner");
    std::fs::write(&learner, "#!/bin/sh\necho \"thread 'main' (1) panicked at learner/src/replay.rs:40:9:\" >&2\necho 'index out of bounds: the len is 3 but the index is 7' >&2\nexit 101\n").unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&learner, std::fs::Permissions::from_mode(0o755)).unwrap();

    let run_dir = fresh_run_dir("learner-panics");
    let out = Command::new(bin.join("cocrit-launch")).args(["--steps", "2000", "--warmup", "500", "--run-dir", run_dir.to_str().unwrap()]).stdin(Stdio::null()).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("learner died 5 times right after starting: panicked at learner/src/replay.rs:40:9: index out of bounds: the len is 3 but the index is 7"), "{stderr}");
    std::fs::remove_dir_all(&run_dir).unwrap();
    std::fs::remove_dir_all(&bin).unwrap();
}
