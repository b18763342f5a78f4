//! The run dir's owner: an exclusive OS file lock (flock) on `RUN_DIR/run.lock`, taken by the
//! launcher for the run's life and inherited by its learner, so that the lock is held while
//! either of them can write into the run dir and is released by the kernel when both are gone
//! (a crash needs no clean-up). A second launcher on the same dir, new or `--resume`, is
//! refused with the holder's pid.

use anyhow::{Result, bail};
use nix::errno::Errno;
use nix::fcntl::{Flock, FlockArg};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::fd::{AsRawFd, RawFd};
use std::path::{Path, PathBuf};

const LOCK_FILE: &str = "run.lock";

/// The held lock of one run dir (released when dropped, or when the process and the learner
/// it passed the lock to have ended).
#[derive(Debug)]
pub struct RunLock {
    lock: Flock<File>,
}

impl RunLock {
    /// Takes the run dir's lock, or says who holds it.
    pub fn acquire(run_dir: &Path) -> Result<Self> {
        let path = run_dir.join(LOCK_FILE);
        let file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(|e| anyhow::anyhow!("opening the run's lock file {}: {e}", path.display()))?;
        match Flock::lock(file, FlockArg::LockExclusiveNonblock) {
            Ok(mut lock) => {
                lock.set_len(0)?;
                writeln!(lock, "{}", std::process::id())?;
                Ok(Self { lock })
            }
            Err((_, Errno::EWOULDBLOCK)) => bail!("{}", in_use(run_dir)),
            Err((_, e)) => bail!("locking the run dir {}: {e}", path.display()),
        }
    }

    /// The lock's file descriptor, for a child that is to hold the lock too.
    pub fn raw_fd(&self) -> RawFd {
        self.lock.as_raw_fd()
    }
}

/// Whether another process holds the run dir's lock now.
pub fn is_held(run_dir: &Path) -> bool {
    let Ok(file) = File::open(run_dir.join(LOCK_FILE)) else { return false };
    matches!(Flock::lock(file, FlockArg::LockSharedNonblock), Err((_, Errno::EWOULDBLOCK)))
}

/// The refusal for a run dir whose lock is held.
pub fn in_use(run_dir: &Path) -> String {
    let path: PathBuf = run_dir.join(LOCK_FILE);
    let holder = std::fs::read_to_string(&path).map(|s| s.trim().to_string()).unwrap_or_default();
    let holder = if holder.is_empty() { "another process".to_string() } else { format!("launcher pid {holder}") };
    format!(
        "run dir {} is in use: {holder} (or the learner it started) holds {} (a run has one owner). Wait for that run to end or stop it (Ctrl-C in its terminal, or kill the launcher), then `deploy/launch.sh --resume {}` continues it",
        run_dir.display(),
        path.display(),
        run_dir.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_lock_refuses_a_second_owner_with_the_holders_pid_until_it_is_released() {
        let dir = std::env::temp_dir().join(format!("cocrit-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert!(!is_held(&dir));
        let first = RunLock::acquire(&dir).unwrap();
        assert!(is_held(&dir), "a second open file description sees the lock");
        let e = RunLock::acquire(&dir).unwrap_err().to_string();
        assert!(e.contains("is in use") && e.contains(&format!("launcher pid {}", std::process::id())) && e.contains("--resume"), "{e}");
        drop(first);
        assert!(!is_held(&dir));
        let again = RunLock::acquire(&dir).unwrap();
        assert!(again.raw_fd() >= 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
