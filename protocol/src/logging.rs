//! Logging set-up shared by every cocrit binary: tracing to stderr (`RUST_LOG` filters,
//! default `info` unless the binary gives another), colours only on a terminal, and iceoryx2's
//! own logger limited to errors. A process whose stderr is a terminal (the learner of a launch
//! in one, which keeps it for its progress bar) can write the same lines, without colours, to
//! its log file as well.

use std::io::IsTerminal;
use std::path::Path;
use std::sync::Mutex;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer, Registry};

/// The stderr layer, as every binary logs.
pub type StderrLayer = Box<dyn Layer<Registry> + Send + Sync>;

pub fn init() {
    init_with("info", |stderr| stderr);
}

/// As [`init`], with `default` as the filter when `RUST_LOG` is not set and `compose` making
/// the logging layers out of the stderr layer (filtering it, or adding layers beside it).
pub fn init_with<L: Layer<Registry> + Send + Sync + 'static>(default: &str, compose: impl FnOnce(StderrLayer) -> L) {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let stderr = tracing_subscriber::fmt::layer().with_ansi(std::io::stderr().is_terminal()).with_writer(std::io::stderr).with_filter(filter(default));
    tracing_subscriber::registry().with(compose(Box::new(stderr))).init();
}

/// As [`init`], and where `copy` names a file, every line appended to it too (uncoloured). A
/// file that cannot be opened is said on stderr, and the lines go to stderr only.
pub fn init_with_copy(copy: Option<&Path>) {
    let file = copy.and_then(|path| match std::fs::OpenOptions::new().create(true).append(true).open(path) {
        Ok(file) => Some(file),
        Err(e) => {
            eprintln!("logging: cannot append to {}: {e} (logging to stderr only)", path.display());
            None
        }
    });
    // Two calls, not an optional layer: tracing-subscriber disables every event of a
    // subscriber holding a per-layer-filtered `Option` layer that is `None`.
    match file {
        Some(file) => init_with("info", move |stderr| stderr.and_then(tracing_subscriber::fmt::layer().with_ansi(false).with_writer(Mutex::new(file)).with_filter(filter("info")))),
        None => init(),
    }
}

/// `RUST_LOG`'s filter, or `default` where it is not set.
fn filter(default: &str) -> EnvFilter {
    EnvFilter::try_from_default_env().unwrap_or_else(|_| default.into())
}

/// A span of time as people read it: "42 s", "17 min", "3 h 10 min".
pub fn human_duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min", s / 60),
        _ => format!("{} h {} min", s / 3600, (s % 3600) / 60),
    }
}

/// A count with thousands separators: "2,000,000".
pub fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_and_counts_read_as_people_write_them() {
        assert_eq!((human_duration(59.4), human_duration(61.0), human_duration(11_400.0)), ("59 s".to_string(), "1 min".to_string(), "3 h 10 min".to_string()));
        assert_eq!((thousands(7), thousands(1000), thousands(2_000_000)), ("7".to_string(), "1,000".to_string(), "2,000,000".to_string()));
    }
}
