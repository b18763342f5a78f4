//! The N-step adder (D4PG's): turns an episode's steps into transition rows that span up to N
//! of them. The row of step t is (s_t, a_t, sum_{k<m} gamma^k r_{t+k}, s_{t+m}, terminated,
//! steps = m), with m = N in the middle of an episode. At the episode's end every pending step
//! gets its row at once, spanning what is left of the episode (m < N): terminated where the
//! episode reached a terminal state (nothing to bootstrap from), else (a time-limit cut, or a
//! blow-up whose step was dropped) bootstrapped from the last stored state with gamma^m. Each
//! step is in exactly one row's first place; with N = 1 the rows are the 1-step transitions.

use cocrit_protocol::messages::TransitionRow;
use std::collections::VecDeque;

/// A step waiting for its N-step row.
#[derive(Debug, Clone)]
struct Pending {
    obs: Vec<f32>,
    action: Vec<f32>,
    reward: f32,
    next_obs: Vec<f32>,
    from_warmup: bool,
}

/// Steps of the current episode whose rows are not written yet.
#[derive(Debug)]
pub struct NStepAdder {
    n: usize,
    gamma: f32,
    pending: VecDeque<Pending>,
    /// Buffers of rows already written, for the next steps.
    spare: Vec<Pending>,
}

impl NStepAdder {
    /// An adder of rows spanning up to `n` (>= 1) steps, discounted by `gamma`.
    pub fn new(n: usize, gamma: f64) -> Self {
        assert!(n >= 1, "an N-step adder spans at least one step");
        Self { n, gamma: gamma as f32, pending: VecDeque::with_capacity(n), spare: Vec::new() }
    }

    /// Steps waiting for their rows.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Adds one stored step; appends to `out` the rows it completes (the oldest pending step's
    /// once N are pending; every pending one when `ended`, with `terminated` saying whether
    /// the episode reached a terminal state).
    #[allow(clippy::too_many_arguments)]
    pub fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], from_warmup: bool, ended: bool, terminated: bool, out: &mut Vec<f32>) {
        if self.n == 1 {
            TransitionRow { obs, action, reward, next_obs, terminated, from_warmup, steps: 1 }.append_to(out);
            return;
        }
        let mut step = self.spare.pop().unwrap_or_else(|| Pending { obs: Vec::new(), action: Vec::new(), reward: 0.0, next_obs: Vec::new(), from_warmup: false });
        for (buffer, values) in [(&mut step.obs, obs), (&mut step.action, action), (&mut step.next_obs, next_obs)] {
            buffer.clear();
            buffer.extend_from_slice(values);
        }
        (step.reward, step.from_warmup) = (reward, from_warmup);
        self.pending.push_back(step);
        if ended {
            self.flush(terminated, out);
        } else if self.pending.len() == self.n {
            self.write_oldest(false, out);
        }
    }

    /// Ends the episode after its last stored step (a blow-up dropped the step after it):
    /// every pending row, bootstrapped from the last stored state.
    pub fn end_truncated(&mut self, out: &mut Vec<f32>) {
        self.flush(false, out);
    }

    fn flush(&mut self, terminated: bool, out: &mut Vec<f32>) {
        while !self.pending.is_empty() {
            self.write_oldest(terminated, out);
        }
    }

    /// Writes the oldest pending step's row over every pending step and forgets the step.
    fn write_oldest(&mut self, terminated: bool, out: &mut Vec<f32>) {
        let (mut reward, mut discount) = (0.0f32, 1.0f32);
        for step in &self.pending {
            reward += discount * step.reward;
            discount *= self.gamma;
        }
        let (first, last) = (&self.pending[0], self.pending.back().expect("a pending step"));
        let steps = self.pending.len() as u32;
        TransitionRow { obs: &first.obs, action: &first.action, reward, next_obs: &last.next_obs, terminated, from_warmup: first.from_warmup, steps }.append_to(out);
        let done = self.pending.pop_front().expect("a pending step");
        self.spare.push(done);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows of `out` parsed, for obs and actions of one float.
    fn rows(out: &[f32]) -> Vec<(f32, f32, f32, f32, bool, u32)> {
        out.chunks_exact(TransitionRow::width(1, 1)).map(|r| TransitionRow::parse(r, 1, 1)).map(|r| (r.obs[0], r.action[0], r.reward, r.next_obs[0], r.terminated, r.steps)).collect()
    }

    /// Runs an episode of `len` steps (state t, action -t, reward t + 1) through an adder.
    fn episode(n: usize, len: usize, ending: &str) -> Vec<(f32, f32, f32, f32, bool, u32)> {
        let mut adder = NStepAdder::new(n, 0.5);
        let mut out = Vec::new();
        for t in 0..len {
            let last = t + 1 == len;
            let (ended, terminated) = match ending {
                "terminated" => (last, last),
                "truncated" => (last, false),
                _ => (false, false),
            };
            let x = t as f32;
            adder.push(&[x], &[-x], x + 1.0, &[x + 1.0], false, ended, terminated, &mut out);
        }
        if ending == "blew up" {
            adder.end_truncated(&mut out);
        }
        assert_eq!(adder.pending(), 0, "every step got its row");
        rows(&out)
    }

    #[test]
    fn mid_episode_rows_span_n_steps_with_the_discounted_reward() {
        let mut adder = NStepAdder::new(3, 0.5);
        let mut out = Vec::new();
        for t in 0..5 {
            let x = t as f32;
            adder.push(&[x], &[-x], x + 1.0, &[x + 1.0], t == 0, false, false, &mut out);
        }
        // Steps 0, 1, 2 have their rows; 3 and 4 wait.
        assert_eq!(rows(&out), vec![(0.0, -0.0, 1.0 + 0.5 * 2.0 + 0.25 * 3.0, 3.0, false, 3), (1.0, -1.0, 2.0 + 1.5 + 1.0, 4.0, false, 3), (2.0, -2.0, 3.0 + 2.0 + 1.25, 5.0, false, 3)]);
        assert_eq!(adder.pending(), 2);
        assert!(TransitionRow::parse(&out[..TransitionRow::width(1, 1)], 1, 1).from_warmup, "the first step's flag");
    }

    #[test]
    fn a_terminal_state_ends_every_pending_row_there_without_bootstrap() {
        let r = episode(3, 4, "terminated");
        // Rewards 1, 2, 3, 4; the terminal state is 4.
        assert_eq!(r, vec![(0.0, -0.0, 1.0 + 1.0 + 0.75, 3.0, false, 3), (1.0, -1.0, 2.0 + 1.5 + 1.0, 4.0, true, 3), (2.0, -2.0, 3.0 + 2.0, 4.0, true, 2), (3.0, -3.0, 4.0, 4.0, true, 1)]);
    }

    #[test]
    fn a_time_limit_or_a_blow_up_ends_them_bootstrapped_from_the_last_state() {
        for ending in ["truncated", "blew up"] {
            let r = episode(3, 4, ending);
            assert_eq!(r[1..], [(1.0, -1.0, 4.5, 4.0, false, 3), (2.0, -2.0, 5.0, 4.0, false, 2), (3.0, -3.0, 4.0, 4.0, false, 1)], "{ending}");
        }
        // An episode shorter than N: every row spans what there is.
        assert_eq!(episode(5, 2, "truncated"), vec![(0.0, -0.0, 2.0, 2.0, false, 2), (1.0, -1.0, 2.0, 2.0, false, 1)]);
    }

    #[test]
    fn with_n_one_the_rows_are_the_one_step_transitions() {
        assert_eq!(episode(1, 3, "terminated"), vec![(0.0, -0.0, 1.0, 1.0, false, 1), (1.0, -1.0, 2.0, 2.0, false, 1), (2.0, -2.0, 3.0, 3.0, true, 1)]);
    }
}
