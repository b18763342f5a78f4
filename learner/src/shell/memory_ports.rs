//! In-memory ports for the loop's tests: queues the test fills (the actors' input, episode
//! summaries), a record of what the loop sent, and an evaluator that answers every request at
//! once with a return equal to its request id.

use super::ports::Ports;
use anyhow::Result;
use cocrit_protocol::messages::{EpisodeSummary, EvalRequestHeader, EvalResultHeader, WeightsHeader};
use std::collections::VecDeque;
use std::time::Duration;

/// Queues in, records out.
pub struct MemoryPorts<H> {
    pub input: VecDeque<(H, Vec<f32>)>,
    pub episodes: VecDeque<EpisodeSummary>,
    answers: VecDeque<(EvalResultHeader, Vec<f32>)>,
    /// Every broadcast's header, in order.
    pub weights: Vec<WeightsHeader>,
    /// Every evaluation request's header, in order.
    pub eval_requests: Vec<EvalRequestHeader>,
    /// A stop is requested once the loop waits with nothing queued.
    pub stop_when_idle: bool,
    stop: bool,
    pub wake_ups: u64,
}

impl<H> Default for MemoryPorts<H> {
    fn default() -> Self {
        Self {
            input: VecDeque::new(),
            episodes: VecDeque::new(),
            answers: VecDeque::new(),
            weights: Vec::new(),
            eval_requests: Vec::new(),
            stop_when_idle: false,
            stop: false,
            wake_ups: 0,
        }
    }
}

impl<H: Copy> Ports for MemoryPorts<H> {
    type Input = H;

    fn receive_input<R>(&mut self, take: impl FnOnce(H, &[f32]) -> R) -> Result<Option<R>> {
        Ok(self.input.pop_front().map(|(header, rows)| take(header, &rows)))
    }

    fn receive_episode(&mut self) -> Result<Option<EpisodeSummary>> {
        Ok(self.episodes.pop_front())
    }

    fn receive_eval_result<R>(&mut self, take: impl FnOnce(EvalResultHeader, &[f32]) -> R) -> Result<Option<R>> {
        Ok(self.answers.pop_front().map(|(header, payload)| take(header, &payload)))
    }

    fn publish_weights(&mut self, header: WeightsHeader, _params: &[f32]) -> Result<()> {
        self.weights.push(header);
        Ok(())
    }

    /// Answers with `request_id` as the mean return of one episode, without probe rows.
    fn publish_eval_request(&mut self, header: EvalRequestHeader, _params: &[f32]) -> Result<()> {
        self.eval_requests.push(header);
        let answer = EvalResultHeader { request_id: header.request_id, env_steps: header.env_steps, updates: header.updates, mean_return: header.request_id as f64, episodes: 1, ..Default::default() };
        self.answers.push_back((answer, vec![answer.mean_return as f32, 1.0]));
        Ok(())
    }

    fn wait(&mut self, _limit: Duration) -> Result<()> {
        if self.stop_when_idle && self.input.is_empty() {
            self.stop = true;
        }
        Ok(())
    }

    fn wake_actors(&mut self) {
        self.wake_ups += 1;
    }

    fn stop_requested(&self) -> bool {
        self.stop
    }

    fn update_connections(&mut self) {}

    fn update_eval_connections(&mut self) {}
}
