//! What a process does when the shared memory under it runs out. /dev/shm is a tmpfs that
//! hands out pages only when they are first written, so a full /dev/shm does not show as an
//! error from iceoryx2 but as SIGBUS when a loaned sample is written. Every cocrit process
//! turns that signal into a one-line message and the exit code [`EXIT_SHM_EXHAUSTED`]; the
//! launcher recognises it, reports how full /dev/shm is, and stops the run (restarting the
//! process could not help).

use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};

/// Exit code of a process that hit SIGBUS on shared memory.
pub const EXIT_SHM_EXHAUSTED: i32 = 75;

/// Where POSIX shared memory lives on Linux.
pub const SHM_DIR: &str = "/dev/shm";

const MESSAGE: &[u8] = b"cocrit: SIGBUS while writing shared memory: /dev/shm is full (its pages are handed out only when first written)\n";

extern "C" fn on_sigbus(_: nix::libc::c_int) {
    // Only async-signal-safe calls here: write(2) and _exit(2).
    unsafe {
        nix::libc::write(2, MESSAGE.as_ptr().cast(), MESSAGE.len());
        nix::libc::_exit(EXIT_SHM_EXHAUSTED);
    }
}

/// Installs the SIGBUS handler of this process.
pub fn install() -> Result<(), String> {
    let action = SigAction::new(SigHandler::Handler(on_sigbus), SaFlags::empty(), SigSet::empty());
    unsafe { sigaction(Signal::SIGBUS, &action) }.map(|_| ()).map_err(|e| format!("installing the SIGBUS handler: {e}"))
}

/// Free and total bytes of the file system at `dir`.
pub fn space(dir: &str) -> Option<(u64, u64)> {
    let s = nix::sys::statvfs::statvfs(dir).ok()?;
    let block = s.fragment_size() as u64;
    Some((s.blocks_available() as u64 * block, s.blocks() as u64 * block))
}

/// A sentence on how full /dev/shm is and what to do about it.
pub fn exhaustion_advice() -> String {
    let mib = |b: u64| b as f64 / (1024.0 * 1024.0);
    let usage = match space(SHM_DIR) {
        Some((free, total)) => format!("{SHM_DIR} has {:.1} MiB free of {:.1} MiB", mib(free), mib(total)),
        None => format!("{SHM_DIR} could not be inspected"),
    };
    format!("{usage}; free space there (stale iox2_* files of other programs) or enlarge it (mount -o remount,size=1G {SHM_DIR}, or docker --shm-size)")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dev_shm_space_is_read() {
        let (free, total) = space(SHM_DIR).expect("statvfs of /dev/shm");
        assert!(total > 0 && free <= total);
        assert!(exhaustion_advice().contains("MiB free of"));
    }
}
