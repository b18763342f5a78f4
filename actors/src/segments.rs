//! The on-policy actor's segments (A2C, PPO): consecutive env steps acted by one policy
//! version, each with what the update needs (`cocrit_protocol::messages::SegmentStep`): the
//! Gaussian's unclipped sample and its log-density, V(s) and V(s') by the policy's value
//! network. V(s') is the bootstrap at a truncation and at the segment's end, and 0 at a
//! terminal state.
//!
//! A physics blow-up is no terminal state: the step into it is dropped, as in the off-policy
//! actor, and the step before it becomes the episode's truncated last step, which bootstraps
//! from the last sound state (its stored V(s')).

use crate::policy::Policy;
use crate::returns::EpisodeRewards;
use crate::training::{EpisodeEnd, RecordedStep};
use anyhow::Result;
use cocrit_envs::Env;
use cocrit_protocol::messages::SegmentStep;
use rand::Rng;

/// One segment being collected, and the value of the state it goes on from.
#[derive(Debug, Default)]
pub struct SegmentRecorder {
    /// The steps so far, [`SegmentStep::width`] floats each.
    pub rows: Vec<f32>,
    width: usize,
    /// V(obs) of the state the next step starts from, where the last step computed it (the
    /// same state within an episode); None after a reset.
    value_of_next: Option<f32>,
    action: Vec<f32>,
    env_action: Vec<f32>,
}

impl SegmentRecorder {
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self { rows: Vec::new(), width: SegmentStep::width(obs_dim, act_dim), value_of_next: None, action: vec![0.0; act_dim], env_action: vec![0.0; act_dim] }
    }

    /// Steps recorded in the current segment.
    pub fn len(&self) -> usize {
        self.rows.len() / self.width
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Hands the segment's steps over and starts the next segment (from the same state, whose
    /// V(s) the next step computes afresh: the next segment acts with new weights).
    pub fn take(&mut self) -> Vec<f32> {
        self.value_of_next = None;
        std::mem::take(&mut self.rows)
    }

    /// Acts in `env` from `obs` with a sample of `policy`, stepping into `next_obs`, and
    /// records the step (its reward into `rewards` too), unless the physics blew up.
    pub fn step<R: Rng>(&mut self, env: &mut dyn Env, policy: &mut Policy, obs: &[f32], next_obs: &mut [f32], rewards: &mut EpisodeRewards, rng: &mut R) -> Result<RecordedStep> {
        let value = match self.value_of_next.take() {
            Some(v) => v,
            None => policy.value(obs),
        };
        let log_prob = policy.sample_gaussian(obs, &mut self.action, rng);
        for (e, a) in self.env_action.iter_mut().zip(&self.action) {
            *e = a.clamp(-1.0, 1.0);
        }
        let outcome = env.step(&self.env_action, next_obs)?;
        if env.blew_up() {
            self.truncate_last();
            return Ok(RecordedStep { stored: false, end: Some(EpisodeEnd { terminated: false, truncated: true, blew_up: true }) });
        }
        rewards.push(outcome.reward);
        let truncated = outcome.truncated && !outcome.terminated;
        let next_value = if outcome.terminated { 0.0 } else { policy.value(next_obs) };
        if !(outcome.terminated || truncated) {
            self.value_of_next = Some(next_value);
        }
        SegmentStep { obs, action: &self.action, reward: outcome.reward, terminated: outcome.terminated, truncated, log_prob, value, next_value }.append_to(&mut self.rows);
        let end = (outcome.terminated || truncated).then_some(EpisodeEnd { terminated: outcome.terminated, truncated, blew_up: false });
        Ok(RecordedStep { stored: true, end })
    }

    /// Marks the segment's last step, if any, as the end of a truncated episode: its stored
    /// V(s') already is the value of the last sound state.
    fn truncate_last(&mut self) {
        // A step ends in [reward, terminated, truncated, log_prob, value, next_value].
        let (terminated, truncated) = (self.width - 5, self.width - 4);
        if let Some(row) = self.rows.rchunks_exact_mut(self.width).next()
            && row[terminated] == 0.0
        {
            row[truncated] = 1.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_envs::{EnvError, EnvSpec, StepOutcome};
    use cocrit_protocol::layout::{ActorLayout, PolicyHead};
    use rand::SeedableRng;

    /// obs = the step count; blows up at `blow_up_at`, terminates at `goal_at`, truncates at
    /// `limit`.
    struct Walk {
        steps: usize,
        blow_up_at: usize,
        goal_at: usize,
        limit: usize,
        blew_up: bool,
    }

    impl Env for Walk {
        fn spec(&self) -> EnvSpec {
            EnvSpec { name: "walk", obs_dim: 1, act_dim: 1, max_episode_steps: self.limit }
        }
        fn reset(&mut self, _seed: u64, obs: &mut [f32]) -> Result<(), EnvError> {
            (self.steps, self.blew_up) = (0, false);
            obs[0] = 0.0;
            Ok(())
        }
        fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
            assert!(action[0].abs() <= 1.0, "the env gets the clipped action");
            self.steps += 1;
            if self.steps == self.blow_up_at {
                self.blew_up = true;
                return Ok(StepOutcome { reward: 0.0, terminated: true, truncated: false });
            }
            obs[0] = self.steps as f32;
            Ok(StepOutcome { reward: 1.0, terminated: self.steps == self.goal_at, truncated: self.steps == self.limit })
        }
        fn blew_up(&self) -> bool {
            self.blew_up
        }
    }

    /// A Gaussian policy of mean 0 and log std 1 (wide samples), with V(s) = 2 tanh(relu(s)) + 1
    /// (obs 1, hidden 1).
    fn policy() -> Policy {
        let layout = ActorLayout::new(1, 1, 1).with_head(PolicyHead::Gaussian);
        let mut p = Policy::new(layout);
        p.load_params(&[1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0, 2.0, 1.0]);
        p
    }

    fn run(env: &mut Walk, steps: usize) -> (Vec<f32>, Vec<Option<EpisodeEnd>>) {
        let (mut p, mut rng) = (policy(), rand_chacha::ChaCha8Rng::seed_from_u64(2));
        let (mut obs, mut next, mut rewards) = ([0.0f32], [0.0f32], EpisodeRewards::default());
        let mut rec = SegmentRecorder::new(1, 1);
        env.reset(0, &mut obs).unwrap();
        let mut ends = Vec::new();
        for _ in 0..steps {
            let r = rec.step(env, &mut p, &obs, &mut next, &mut rewards, &mut rng).unwrap();
            ends.push(r.end);
            obs = next;
            if r.end.is_some() {
                env.reset(0, &mut obs).unwrap();
            }
        }
        (rec.take(), ends)
    }

    fn parse(rows: &[f32]) -> Vec<SegmentStep<'_>> {
        rows.chunks_exact(SegmentStep::width(1, 1)).map(|r| SegmentStep::parse(r, 1, 1)).collect()
    }

    #[test]
    fn steps_carry_log_densities_values_and_the_right_bootstraps() {
        let mut v = policy();
        // Episodes of 3 steps, ended by the goal (terminal) or by the time limit (truncated).
        for (goal_at, limit, terminal) in [(3, 1000, true), (100, 3, false)] {
            let (rows, ends) = run(&mut Walk { steps: 0, blow_up_at: 100, goal_at, limit, blew_up: false }, 8);
            let steps = parse(&rows);
            assert_eq!(steps.len(), 8);
            let flags: Vec<(bool, bool)> = steps.iter().map(|s| (s.terminated, s.truncated)).collect();
            let end = (terminal, !terminal);
            assert_eq!(flags, [(false, false), (false, false), end, (false, false), (false, false), end, (false, false), (false, false)]);
            assert_eq!(ends.iter().filter(|e| e.is_some()).count(), 2);
            for (t, s) in steps.iter().enumerate() {
                assert_eq!(s.value, v.value(s.obs), "step {t}: V(s)");
                let next_state = [s.obs[0] + 1.0];
                let expected_next = if s.terminated { 0.0 } else { v.value(&next_state) };
                assert_eq!(s.next_value, expected_next, "step {t}: V(s') is 0 only at a terminal state");
                // log N(a; 0, e^2) with the policy's mean 0 and log std 1.
                let density = -0.5 * (s.action[0] / 1f32.exp()).powi(2) - 1.0 - 0.918_938_5;
                assert!((s.log_prob - density).abs() < 1e-5, "step {t}");
            }
            assert!(steps.iter().any(|s| s.action[0].abs() > 1.0), "the stored action is the unclipped sample");
        }
    }

    #[test]
    fn a_blow_up_drops_its_step_and_truncates_the_one_before() {
        let (rows, ends) = run(&mut Walk { steps: 0, blow_up_at: 4, goal_at: 100, limit: 1000, blew_up: false }, 4);
        let steps = parse(&rows);
        assert_eq!(steps.len(), 3, "the step into the blown-up state is not recorded");
        assert_eq!(ends[3], Some(EpisodeEnd { terminated: false, truncated: true, blew_up: true }));
        assert!(steps[2].truncated && !steps[2].terminated, "the last sound step ends the episode, truncated");
        assert!(steps.iter().all(|s| !s.terminated));
        assert_eq!(steps[2].next_value, policy().value(&[3.0]), "bootstrapped from the last sound state");
    }
}
