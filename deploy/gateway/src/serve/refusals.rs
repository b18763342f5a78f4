//! What the listening gateway refuses, counted and logged at most once per reason per
//! [`LOG_EVERY`]: TLS handshakes, joins and samples. Zenoh's TLS listener refuses handshakes
//! itself and only logs a warning for each, so [`HandshakeRefusals`] is a logging layer that
//! takes those warnings out of the log and counts them by reason for the gateway to pick up.

use std::collections::BTreeMap;
use std::fmt::Debug;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::filter::Targets;
use tracing_subscriber::layer::{Context, Filter, Layer};
use tracing_subscriber::registry::LookupSpan;

/// A reason is logged at most once in this interval; the refusals after it are summed up in
/// its next line.
pub const LOG_EVERY: Duration = Duration::from_secs(60);

/// Where Zenoh's TLS listener logs, and how its warning of a refused handshake ends.
const ZENOH_TLS: &str = "zenoh_link_tls";
const HANDSHAKE_WARNING_END: &str = ". Hint: increase the system open file limit.";

/// The TLS handshakes Zenoh's listener refused, by reason, since they were last taken.
#[derive(Debug, Clone, Default)]
pub struct HandshakeRefusals {
    refused: Arc<Mutex<BTreeMap<String, u64>>>,
}

impl HandshakeRefusals {
    /// The logging layer that counts the refusals, beside the stderr layer.
    pub fn counter<S: Subscriber + for<'a> LookupSpan<'a>>(&self) -> impl Layer<S> + Send + Sync + 'static {
        Counter(self.clone()).with_filter(Targets::new().with_target(ZENOH_TLS, Level::WARN))
    }

    /// The filter that keeps the counted warnings out of the stderr log.
    pub fn quiet() -> NotARefusedHandshake {
        NotARefusedHandshake
    }

    /// The refusals counted since the last call, by reason.
    pub fn take(&self) -> BTreeMap<String, u64> {
        std::mem::take(&mut *self.refused.lock().unwrap_or_else(|poisoned| poisoned.into_inner()))
    }
}

struct Counter(HandshakeRefusals);

impl<S: Subscriber> Layer<S> for Counter {
    fn on_event(&self, event: &Event<'_>, _: Context<'_, S>) {
        if let Some(error) = refused_handshake(event) {
            let mut refused = self.0.refused.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
            *refused.entry(handshake_reason(&error)).or_default() += 1;
        }
    }
}

/// Lets through every event but Zenoh's warnings of refused TLS handshakes.
pub struct NotARefusedHandshake;

impl<S: Subscriber> Filter<S> for NotARefusedHandshake {
    fn enabled(&self, _: &tracing::Metadata<'_>, _: &Context<'_, S>) -> bool {
        true
    }

    fn event_enabled(&self, event: &Event<'_>, _: &Context<'_, S>) -> bool {
        refused_handshake(event).is_none()
    }
}

/// The error of a warning by Zenoh's TLS listener that it refused a handshake (its accept loop
/// logs every failed accept with the same hint; an error of the operating system, e.g. too
/// many open files, is the listener's own trouble and no refusal).
fn refused_handshake(event: &Event<'_>) -> Option<String> {
    let meta = event.metadata();
    if *meta.level() != Level::WARN || !meta.target().starts_with(ZENOH_TLS) {
        return None;
    }
    let mut message = Message(String::new());
    event.record(&mut message);
    let error = message.0.strip_suffix(HANDSHAKE_WARNING_END)?;
    (!error.contains("(os error")).then(|| error.to_string())
}

struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

/// A refused handshake's error (rustls's words) in plain words, one per kind of refusal.
fn handshake_reason(error: &str) -> String {
    const KNOWN: [(&str, &str); 9] = [
        ("UnknownIssuer", "the host's certificate is not signed by the run's CA"),
        // An issuer of the run's CA's name whose signature is not the run's CA's.
        ("BadSignature", "the host's certificate is not signed by the run's CA"),
        ("peer sent no certificates", "the host sent no certificate"),
        ("xpired", "the host's certificate has expired"),
        ("received fatal alert", "the host refused the learner's host's certificate (another CA in its ca.pem, or not valid for the address it connects to)"),
        ("corrupt message", "not a TLS hello (a plain tcp/ endpoint, or not a cocrit host)"),
        ("unexpected", "not a TLS hello (a plain tcp/ endpoint, or not a cocrit host)"),
        ("eof", "the connection closed during the handshake"),
        ("Timeout", "the handshake timed out"),
    ];
    KNOWN.iter().find(|(word, _)| error.contains(word)).map_or_else(|| error.to_string(), |(_, reason)| reason.to_string())
}

/// What was refused, for the log's words.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Refused {
    Handshake,
    Join,
    Sample,
}

impl Refused {
    fn one(self) -> &'static str {
        match self {
            Refused::Handshake => "a TLS handshake",
            Refused::Join => "a join",
            Refused::Sample => "a remote sample",
        }
    }

    fn many(self) -> &'static str {
        match self {
            Refused::Handshake => "TLS handshakes",
            Refused::Join => "joins",
            Refused::Sample => "remote samples",
        }
    }
}

/// Per kind and reason: when its last line went, and how many refusals came since.
#[derive(Debug, Default)]
pub struct RefusalLog {
    reasons: BTreeMap<(Refused, String), (Instant, u64)>,
}

impl RefusalLog {
    /// Notes `n` refusals of `what` for `reason` at `now`; the line to log, if one is due (the
    /// reason's first, or its first after [`LOG_EVERY`] without one).
    pub fn note(&mut self, what: Refused, reason: &str, n: u64, now: Instant) -> Option<String> {
        match self.reasons.get_mut(&(what, reason.to_string())) {
            Some((logged, unlogged)) if now.saturating_duration_since(*logged) < LOG_EVERY => {
                *unlogged += n;
                None
            }
            Some((logged, unlogged)) => {
                let line = summary(what, reason, *unlogged + n, now.saturating_duration_since(*logged));
                (*logged, *unlogged) = (now, 0);
                Some(line)
            }
            None => {
                self.reasons.insert((what, reason.to_string()), (now, n.saturating_sub(1)));
                let more = if n > 1 { format!(" ({n} at once)") } else { String::new() };
                Some(format!("refused {}: {reason}{more}; more of these are counted in gateway.json and logged at most once a minute", what.one()))
            }
        }
    }

    /// The lines of the reasons whose refusals since their last line are [`LOG_EVERY`] old.
    pub fn due(&mut self, now: Instant) -> Vec<String> {
        let mut lines = Vec::new();
        for ((what, reason), (logged, unlogged)) in self.reasons.iter_mut() {
            let since = now.saturating_duration_since(*logged);
            if *unlogged > 0 && since >= LOG_EVERY {
                lines.push(summary(*what, reason, *unlogged, since));
                (*logged, *unlogged) = (now, 0);
            }
        }
        lines
    }
}

fn summary(what: Refused, reason: &str, n: u64, since: Duration) -> String {
    format!("refused {n} {} in the last {} s: {reason}", if n == 1 { what.one().trim_start_matches("a ") } else { what.many() }, since.as_secs())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reason_is_logged_once_per_interval_and_nothing_is_left_out() {
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        let mut log = RefusalLog::default();
        let first = log.note(Refused::Handshake, "noise", 1, t0).unwrap();
        assert!(first.starts_with("refused a TLS handshake: noise;"), "{first}");
        for s in 1..=59 {
            assert_eq!(log.note(Refused::Handshake, "noise", 5, at(s)), None, "second {s}");
        }
        assert!(log.note(Refused::Join, "noise", 1, at(10)).is_some(), "another kind is another reason");
        assert!(log.note(Refused::Handshake, "another CA", 3, at(10)).unwrap().contains("(3 at once)"));
        assert_eq!(log.due(at(59)), Vec::<String>::new(), "not a minute yet");
        assert_eq!(log.due(at(60)), ["refused 295 TLS handshakes in the last 60 s: noise"]);
        assert_eq!(log.due(at(70)), ["refused 2 TLS handshakes in the last 60 s: another CA"]);
        assert_eq!(log.due(at(200)), Vec::<String>::new(), "all of them told");
        assert_eq!(log.note(Refused::Handshake, "noise", 1, at(200)).unwrap(), "refused 1 TLS handshake in the last 140 s: noise");
        assert_eq!(log.note(Refused::Handshake, "another CA", 1, at(100)), None, "30 s after its last line");
        assert_eq!(log.due(at(130)), ["refused 1 TLS handshake in the last 60 s: another CA"]);
    }

    #[test]
    fn handshake_errors_are_put_in_plain_words() {
        assert_eq!(handshake_reason("invalid peer certificate: UnknownIssuer"), "the host's certificate is not signed by the run's CA");
        assert_eq!(handshake_reason("invalid peer certificate: BadSignature"), handshake_reason("invalid peer certificate: UnknownIssuer"));
        assert_eq!(handshake_reason("received corrupt message of type InvalidContentType"), handshake_reason("received unexpected message: got ChangeCipherSpec when expecting Handshake"));
        assert!(handshake_reason("received fatal alert: UnknownCA").starts_with("the host refused the learner's host's certificate"));
        assert_eq!(handshake_reason("something new"), "something new", "an unknown error is kept as it is");
    }
}
