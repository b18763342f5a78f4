//! Logging set-up shared by every cocrit binary: tracing to stderr (`RUST_LOG` filters,
//! default `info`), colours only on a terminal, and iceoryx2's own logger limited to errors.

use std::io::IsTerminal;

pub fn init() {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .init();
}
