//! The learner's weights on their way to the remote hosts: the newest envelope kept (what a
//! host that asks is given), and a broadcast at most every [`WEIGHTS_EVERY`], of the newest
//! weights each time. A broadcast per update would be the whole network (~0.3 MB for
//! half_cheetah's actor, hundreds a second).

use std::time::{Duration, Instant};

/// Weights go to remote hosts at most this often.
pub const WEIGHTS_EVERY: Duration = Duration::from_millis(50);

/// The newest weights and when they last went out.
#[derive(Debug, Default)]
pub struct WeightsDownstream {
    newest: Option<Vec<u8>>,
    /// Weights newer than the last broadcast are waiting.
    due: bool,
    /// When the last broadcast went; None before the first.
    sent_at: Option<Instant>,
}

impl WeightsDownstream {
    /// Takes the learner's newest weights (an envelope) to be broadcast.
    pub fn offer(&mut self, envelope: Vec<u8>) {
        self.newest = Some(envelope);
        self.due = true;
    }

    /// The weights to broadcast at `now`, if any are waiting and the last broadcast was at
    /// least [`WEIGHTS_EVERY`] ago; they count as sent.
    pub fn take_due(&mut self, now: Instant) -> Option<&[u8]> {
        let rested = self.sent_at.is_none_or(|sent| now.saturating_duration_since(sent) >= WEIGHTS_EVERY);
        if !(self.due && rested) {
            return None;
        }
        (self.due, self.sent_at) = (false, Some(now));
        self.newest.as_deref()
    }

    /// The newest weights, for a host that asks.
    pub fn newest(&self) -> Option<&[u8]> {
        self.newest.as_deref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_newest_weights_go_at_most_every_period() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let mut weights = WeightsDownstream::default();
        assert_eq!(weights.take_due(t0), None, "nothing before the learner's first weights");
        assert_eq!(weights.newest(), None);
        weights.offer(vec![1]);
        assert_eq!(weights.take_due(t0), Some(&[1u8][..]), "the first go at once");
        assert_eq!(weights.take_due(at(100)), None, "sent already, nothing newer");
        weights.offer(vec![2]);
        weights.offer(vec![3]);
        assert_eq!(weights.take_due(at(120)), Some(&[3u8][..]), "only the newest, 120 ms after the last");
        weights.offer(vec![4]);
        assert_eq!(weights.take_due(at(169)), None, "49 ms after the last broadcast");
        assert_eq!(weights.newest(), Some(&[4u8][..]), "a host that asks gets them before the broadcast");
        assert_eq!(weights.take_due(at(170)), Some(&[4u8][..]), "50 ms after");
        assert_eq!(weights.newest(), Some(&[4u8][..]), "kept after the broadcast");
    }
}
