//! `deploy/setup.sh` from two terminals at once (seeds started side by side, a grid's cells):
//! the second waits for the first, says so, and goes on when the first is done, instead of
//! installing into the same .venv and building the same wheel at the same time.

use nix::sys::signal::{Signal, kill, killpg};
use nix::unistd::Pid;
use std::io::{BufRead, BufReader, Read};
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn a_second_set_up_waits_for_the_first_and_says_so() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let lock = root.join(".setup.lock");
    // A first set-up, as far as the lock goes: `flock -F` holds it in the very process it runs.
    let mut first = Command::new("flock")
        .arg("-F")
        .arg(&lock)
        .args(["sh", "-c", "echo held; exec sleep 120"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("starting flock (util-linux)");
    let mut line = String::new();
    BufReader::new(first.stdout.take().unwrap()).read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "held");

    let mut second = Command::new("bash")
        .args(["-c", "source deploy/setup.sh"])
        .current_dir(&root)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    assert!(second.try_wait().unwrap().is_none(), "the second set-up waits while the first runs");
    kill(Pid::from_raw(first.id() as i32), Signal::SIGKILL).unwrap();
    first.wait().unwrap();

    // Once the first is gone, the second takes the lock (and holds it while it works) or is done.
    let start = Instant::now();
    let went_on = loop {
        if second.try_wait().unwrap().is_some() {
            break true;
        }
        let free = Command::new("flock").args(["-n"]).arg(&lock).arg("true").status().unwrap().success();
        if !free {
            break true;
        }
        if start.elapsed() > Duration::from_secs(20) {
            break false;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let pgid = Pid::from_raw(second.id() as i32);
    if second.try_wait().unwrap().is_none() {
        let _ = killpg(pgid, Signal::SIGTERM);
    }
    second.wait().unwrap();
    let mut stderr = String::new();
    second.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
    assert!(stderr.contains("another set-up of") && stderr.contains(".setup.lock") && stderr.contains("waiting for it to finish"), "the second says why it waits: {stderr}");
    assert!(went_on, "the second set-up went on once the first was done: {stderr}");
}
