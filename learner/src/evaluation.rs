//! Evaluation bookkeeping on the learner's side: when to ask, which requests are pending,
//! and what the answers add up to (best and final mean test return).

use crate::metrics::EvalRow;
use crate::overestimation::Probe;
use cocrit_protocol::messages::EvalResultHeader;
use std::collections::BTreeMap;

/// A request sent and not yet answered.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Pending {
    env_steps: u64,
    updates: u64,
}

/// Evaluation cadence, pending requests and the history of answers.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Evaluations {
    every: u64,
    next_at: u64,
    next_id: u64,
    pending: BTreeMap<u64, Pending>,
    last_requested_env_steps: Option<u64>,
    pub rows: Vec<EvalRow>,
}

impl Evaluations {
    pub fn new(every: u64) -> Self {
        Self { every, next_at: every, next_id: 1, pending: BTreeMap::new(), last_requested_env_steps: None, rows: Vec::new() }
    }

    /// True when `env_steps` has reached the next evaluation point.
    pub fn due(&self, env_steps: u64) -> bool {
        env_steps >= self.next_at
    }

    /// True if the weights at `env_steps` were already sent for evaluation.
    pub fn requested_at(&self, env_steps: u64) -> bool {
        self.last_requested_env_steps == Some(env_steps)
    }

    /// Registers a request for the weights at `env_steps`; returns its id.
    pub fn request(&mut self, env_steps: u64, updates: u64) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        self.pending.insert(id, Pending { env_steps, updates });
        self.last_requested_env_steps = Some(env_steps);
        self.next_at = (env_steps / self.every + 1) * self.every;
        id
    }

    /// Records an answer (with its overestimation probe, if one was measured); returns its row,
    /// or None for an unknown or repeated request id.
    pub fn answer(&mut self, result: &EvalResultHeader, probe: Option<Probe>) -> Option<EvalRow> {
        let pending = self.pending.remove(&result.request_id)?;
        let row = EvalRow {
            env_steps: pending.env_steps,
            updates: pending.updates,
            mean_return: result.mean_return,
            std_return: result.std_return,
            episodes: result.episodes,
            mean_q: probe.map_or(f64::NAN, |p| p.mean_q),
            mean_discounted_return: probe.map_or(f64::NAN, |p| p.mean_discounted_return),
            overestimation_ratio: probe.map_or(f64::NAN, |p| p.overestimation_ratio),
        };
        self.rows.push(row.clone());
        Some(row)
    }

    /// Forgets the requests not answered yet (a stop: their evaluator is stopping too) and
    /// makes the earliest of them due again, so that a resumed run evaluates at its first
    /// step instead of leaving a gap. Returns how many were forgotten.
    pub fn cancel_pending(&mut self) -> usize {
        let cancelled = self.pending.len();
        if let Some(earliest) = self.pending.values().map(|p| p.env_steps).min() {
            self.next_at = self.next_at.min(earliest);
            self.last_requested_env_steps = None;
        }
        self.pending.clear();
        cancelled
    }

    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Highest mean test return so far (what Table I reports).
    pub fn best(&self) -> Option<f64> {
        self.rows.iter().map(|r| r.mean_return).reduce(f64::max)
    }

    /// Mean test return of the latest evaluation by env steps.
    pub fn last(&self) -> Option<f64> {
        self.rows.iter().max_by_key(|r| r.env_steps).map(|r| r.mean_return)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cancelled_requests_are_due_again_and_their_late_answers_are_ignored() {
        let mut e = Evaluations::new(1000);
        let id = e.request(1000, 500);
        assert!(!e.due(1500) && e.requested_at(1000));
        assert_eq!(e.cancel_pending(), 1);
        assert_eq!(e.pending(), 0);
        assert!(e.due(1500) && !e.requested_at(1000), "the stopped evaluation is made good at the next step");
        assert!(e.answer(&result(id, 1.0), None).is_none(), "an answer to a cancelled request is dropped");
        e.request(1500, 1000);
        assert!(!e.due(1999) && e.due(2000), "the cadence goes on");
        assert_eq!(Evaluations::new(1000).cancel_pending(), 0);
    }

    fn result(id: u64, mean: f64) -> EvalResultHeader {
        EvalResultHeader { request_id: id, mean_return: mean, episodes: 10, ..Default::default() }
    }

    #[test]
    fn cadence_pending_and_duplicates() {
        let mut e = Evaluations::new(100);
        assert!(!e.due(99));
        assert!(e.due(100));
        let a = e.request(112, 50);
        assert!(!e.due(199) && e.due(200));
        let b = e.request(230, 120);
        assert_eq!(e.pending(), 2);
        assert!(e.answer(&result(a, 5.0), None).is_some());
        assert!(e.answer(&result(a, 5.0), None).is_none(), "a repeated answer is ignored");
        assert!(e.answer(&result(99, 1.0), None).is_none(), "an unknown answer is ignored");
        let row = e.answer(&result(b, 3.0), Some(Probe::new(4.0, 2.0))).unwrap();
        assert_eq!((row.env_steps, row.updates), (230, 120));
        assert_eq!((row.mean_q, row.overestimation_ratio), (4.0, 1.0));
        assert_eq!(e.rows[1].mean_q, 4.0, "the stored history keeps the probe");
        assert_eq!(e.best(), Some(5.0));
        assert_eq!(e.last(), Some(3.0));
        assert!(e.requested_at(230));
        assert_eq!(e.pending(), 0);
    }
}
