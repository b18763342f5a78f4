//! Whether the admitted hosts are there: each host's heartbeats, a host silent for longer than
//! [`HOST_SILENCE`] counted as gone once, and a gone host that is heard again counted as back.
//! Our own signal, since Zenoh's transport does not always close while a link is down.

use crate::session::HOST_SILENCE;
use std::collections::HashMap;
use std::time::{Duration, Instant};

/// Each host's last heartbeat, and whether it was counted as gone since.
#[derive(Debug, Default)]
pub struct HostLiveness {
    heard: HashMap<String, (Instant, bool)>,
}

impl HostLiveness {
    /// Notes `host`'s heartbeat at `now`; true if the host had been counted as gone (it is back).
    pub fn heard(&mut self, host: String, now: Instant) -> bool {
        matches!(self.heard.insert(host, (now, false)), Some((_, true)))
    }

    /// The hosts silent for longer than [`HOST_SILENCE`] at `now` and not counted as gone yet,
    /// with how long each was silent; from now on they count as gone.
    pub fn newly_gone(&mut self, now: Instant) -> Vec<(String, Duration)> {
        let mut gone = Vec::new();
        for (host, (last, counted)) in self.heard.iter_mut() {
            let silent = now.saturating_duration_since(*last);
            if !*counted && silent > HOST_SILENCE {
                *counted = true;
                gone.push((host.clone(), silent));
            }
        }
        gone
    }
}

/// The host a heartbeat came from: the last segment of its key (`cocrit/RUN/hosts/HOST`).
pub fn heartbeat_host(key: &str) -> String {
    key.rsplit('/').next().unwrap_or_default().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_silent_host_is_gone_once_and_back_when_heard_again() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let silence = HOST_SILENCE.as_millis() as u64;
        let mut hosts = HostLiveness::default();
        assert!(!hosts.heard("a".into(), t0), "a first heartbeat is no return");
        assert!(!hosts.heard("b".into(), at(500)));
        assert_eq!(hosts.newly_gone(at(silence)), [], "silent for exactly HOST_SILENCE is not gone yet");
        assert_eq!(hosts.newly_gone(at(silence + 1)), [("a".to_string(), Duration::from_millis(silence + 1))]);
        assert_eq!(hosts.newly_gone(at(silence + 400)), [], "a gone host is counted once");
        assert!(!hosts.heard("b".into(), at(silence + 400)), "b was never gone");
        assert!(hosts.heard("a".into(), at(silence + 450)), "a is back");
        assert!(!hosts.heard("a".into(), at(silence + 900)), "and back only once");
        assert_eq!(hosts.newly_gone(at(2 * silence + 400)), [], "both heard within HOST_SILENCE");
        let mut gone = hosts.newly_gone(at(2 * silence + 901));
        gone.sort();
        assert_eq!(gone, [("a".to_string(), Duration::from_millis(silence + 1)), ("b".to_string(), Duration::from_millis(silence + 501))]);
    }

    #[test]
    fn the_host_of_a_heartbeat_is_its_keys_last_segment() {
        assert_eq!(heartbeat_host("cocrit/run-1/hosts/host-a"), "host-a");
        assert_eq!(heartbeat_host(""), "");
    }
}
