//! The evaluation side of a learner: the requests in flight with the critic (or value
//! network) snapshot each was sent with, and what the answers add up to (evals.csv rows, the
//! overestimation figures). It sends nothing itself: the shell sends the requests.

use super::ports::Ports;
use crate::evaluation::Evaluations;
use crate::metrics::RunLog;
use crate::overestimation::{Estimator, Overestimation, Probe};
use anyhow::Result;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How long the learner waits at the end for the final evaluation before giving up on it.
const FINAL_EVAL_TIMEOUT: Duration = Duration::from_secs(600);

/// Pending evaluations, the snapshots they are probed with, and the answers' figures.
pub struct EvalBook {
    pub evals: Evaluations,
    pub critics: BTreeMap<u64, Estimator>,
    pub overestimation: Overestimation,
    obs_dim: usize,
    act_dim: usize,
}

impl EvalBook {
    pub fn new(eval_every: u64, obs_dim: usize, act_dim: usize) -> Self {
        Self { evals: Evaluations::new(eval_every), critics: BTreeMap::new(), overestimation: Overestimation::default(), obs_dim, act_dim }
    }

    /// At the end of a run: waits for the answers to the evaluations in flight, at most
    /// [`FINAL_EVAL_TIMEOUT`] (or until a stop is requested); returns whether all came.
    pub fn await_answers(&mut self, ports: &mut impl Ports, log: &mut RunLog) -> Result<bool> {
        let deadline = Instant::now() + FINAL_EVAL_TIMEOUT;
        while self.evals.pending() > 0 && Instant::now() < deadline && !ports.stop_requested() {
            self.collect(ports, log)?;
            ports.update_eval_connections();
            ports.wait(Duration::from_millis(20))?;
        }
        if self.evals.pending() > 0 {
            tracing::warn!(pending = self.evals.pending(), "evaluations left unanswered at the end of the run");
        }
        Ok(self.evals.pending() == 0)
    }

    /// Records every answer that has arrived; writes its evals.csv row.
    pub fn collect(&mut self, ports: &mut impl Ports, log: &mut RunLog) -> Result<()> {
        let (obs_dim, act_dim) = (self.obs_dim, self.act_dim);
        while let Some((header, probe)) = ports.receive_eval_result(|header, payload| {
            let probe = match header.probe(payload, obs_dim, act_dim) {
                Ok(rows) => self.critics.get(&header.request_id).and_then(|c| Probe::measure(c, rows, obs_dim, act_dim)),
                Err(e) => {
                    tracing::warn!(error = %e, "rejected an evaluation result's probe");
                    None
                }
            };
            (header, probe)
        })? {
            let Some(row) = self.evals.answer(&header, probe) else { continue };
            self.critics.remove(&header.request_id);
            if let Some(p) = probe {
                self.overestimation.record(p, header.updates);
            }
            log.eval(&row)?;
        }
        Ok(())
    }
}
