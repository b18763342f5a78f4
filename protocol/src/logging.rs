//! Logging set-up shared by every cocrit binary: tracing to stderr (`RUST_LOG` filters,
//! default `info` unless the binary gives another), colours only on a terminal, and iceoryx2's
//! own logger limited to errors.

use std::io::IsTerminal;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{Layer, Registry};

/// The stderr layer, as every binary logs.
pub type StderrLayer = Box<dyn Layer<Registry> + Send + Sync>;

pub fn init() {
    init_with("info", |stderr| stderr);
}

/// As [`init`], with `default` as the filter when `RUST_LOG` is not set and `compose` making
/// the logging layers out of the stderr layer (filtering it, or adding layers beside it).
pub fn init_with<L: Layer<Registry> + Send + Sync + 'static>(default: &str, compose: impl FnOnce(StderrLayer) -> L) {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let stderr = tracing_subscriber::fmt::layer()
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .with_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| default.into()));
    tracing_subscriber::registry().with(compose(Box::new(stderr))).init();
}
