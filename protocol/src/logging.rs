//! Logging set-up shared by every cocrit binary: tracing to stderr (`RUST_LOG` filters,
//! default `info`), colours only on a terminal, and iceoryx2's own logger limited to errors.
//! A process whose stderr is a terminal (the learner of a launch in one, which keeps it for its
//! progress bar) can write the same lines, without colours, to its log file as well.

use std::io::IsTerminal;
use std::path::Path;
use std::sync::Mutex;
use tracing_subscriber::prelude::*;

pub fn init() {
    init_with_copy(None);
}

/// [`init`], and where `copy` names a file, every line appended to it too (uncoloured). A file
/// that cannot be opened is said on stderr, and the lines go to stderr only.
pub fn init_with_copy(copy: Option<&Path>) {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let filter = || tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let to_stderr = tracing_subscriber::fmt::layer().with_ansi(std::io::stderr().is_terminal()).with_writer(std::io::stderr).with_filter(filter());
    let file = copy.and_then(|path| match std::fs::OpenOptions::new().create(true).append(true).open(path) {
        Ok(file) => Some(file),
        Err(e) => {
            eprintln!("logging: cannot append to {}: {e} (logging to stderr only)", path.display());
            None
        }
    });
    let to_file = file.map(|file| tracing_subscriber::fmt::layer().with_ansi(false).with_writer(Mutex::new(file)).with_filter(filter()));
    tracing_subscriber::registry().with(to_stderr).with(to_file).init();
}
