//! Message layouts that cross shared memory, and their validation.
//!
//! Transitions and weights travel as a `#[repr(C)]` header plus an `[f32]` slice, so one
//! sample carries many rows and nothing is serialized on the hot path. Every header is
//! validated against the receiver's expectations before its payload is read: a malformed
//! message from a buggy or foreign process is rejected, never trusted.
//!
//! Each type travels under an explicit iceoryx2 type name (`cocrit::TransitionHeader`, ...),
//! not Rust's module path, so that a process in another language (the Python actors in
//! `actors/python/`) declares the same layout under the same name.

use iceoryx2::prelude::ZeroCopySend;

/// Why a received message was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MessageError {
    #[error("transition batch from actor {actor_id} has obs/action sizes {obs_dim}/{act_dim}, expected {expected_obs}/{expected_act}")]
    Dimensions { actor_id: u32, obs_dim: u32, act_dim: u32, expected_obs: usize, expected_act: usize },
    #[error("transition batch from actor {actor_id} announces {rows} rows of {width} floats but carries {len} floats")]
    RowCount { actor_id: u32, rows: u32, width: usize, len: usize },
    #[error("transition row {row} from actor {actor_id} holds a non-finite value")]
    NonFinite { actor_id: u32, row: usize },
    #[error("transition row {row} from actor {actor_id} spans {steps} env steps; allowed: a whole number in 1..={max}", max = TransitionRow::MAX_STEPS)]
    Steps { actor_id: u32, row: usize, steps: f32 },
    #[error("segment from actor {actor_id} has obs/action sizes {obs_dim}/{act_dim}, expected {expected_obs}/{expected_act}")]
    SegmentDimensions { actor_id: u32, obs_dim: u32, act_dim: u32, expected_obs: usize, expected_act: usize },
    #[error("segment from actor {actor_id} announces {steps} steps of {width} floats but carries {len} floats (allowed: 1..={max} steps)")]
    SegmentLength { actor_id: u32, steps: u32, width: usize, len: usize, max: usize },
    #[error("segment step {step} from actor {actor_id} holds a non-finite value")]
    SegmentNonFinite { actor_id: u32, step: usize },
    #[error("segment step {step} from actor {actor_id} has terminated {terminated} and truncated {truncated}; allowed: each 0 or 1, not both 1")]
    SegmentFlags { actor_id: u32, step: usize, terminated: f32, truncated: f32 },
    #[error("weights with layout hash {got:#x} do not fit this policy (layout hash {expected:#x})")]
    Layout { got: u64, expected: u64 },
    #[error("weights announce {announced} parameters but carry {len}, expected {expected}")]
    ParamCount { announced: u32, len: usize, expected: usize },
    #[error("weights parameter {index} is not finite")]
    NonFiniteWeights { index: usize },
    #[error("evaluation result {request_id} announces {episodes} episodes and {probe_rows} probe rows of {width} floats but carries {len} floats")]
    ProbeLength { request_id: u64, episodes: u32, probe_rows: u32, width: usize, len: usize },
    #[error("evaluation result {request_id} holds a non-finite value at float {index}")]
    NonFiniteProbe { request_id: u64, index: usize },
    #[error("episode summary from actor {actor_id} is malformed: {what}")]
    Episode { actor_id: u32, what: &'static str },
}

/// Header of one batch of transitions; the payload is `rows` rows of
/// [`TransitionRow::width`] floats each.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("cocrit::TransitionHeader")]
pub struct TransitionHeader {
    /// Policy version (learner update count of its weights) that chose these actions; 0 =
    /// uniform random warm-up actions.
    pub policy_version: u64,
    /// Learner epoch of those weights (0 before any weights arrived).
    pub learner_epoch: u32,
    pub actor_id: u32,
    pub rows: u32,
    pub obs_dim: u32,
    pub act_dim: u32,
    /// The batch's number in its actor process (1, 2, ...): what a lockstep learner
    /// acknowledges in [`WeightsHeader::acked_sequence`].
    pub sequence: u32,
}

impl TransitionHeader {
    /// Checks the header against the run's sizes and the payload's length, and every value
    /// for finiteness. Returns the number of rows on success.
    pub fn validate(&self, payload: &[f32], obs_dim: usize, act_dim: usize) -> Result<usize, MessageError> {
        if self.obs_dim as usize != obs_dim || self.act_dim as usize != act_dim {
            return Err(MessageError::Dimensions {
                actor_id: self.actor_id,
                obs_dim: self.obs_dim,
                act_dim: self.act_dim,
                expected_obs: obs_dim,
                expected_act: act_dim,
            });
        }
        let width = TransitionRow::width(obs_dim, act_dim);
        let rows = self.rows as usize;
        if rows == 0 || rows.checked_mul(width) != Some(payload.len()) {
            return Err(MessageError::RowCount { actor_id: self.actor_id, rows: self.rows, width, len: payload.len() });
        }
        if let Some(i) = payload.iter().position(|v| !v.is_finite()) {
            return Err(MessageError::NonFinite { actor_id: self.actor_id, row: i / width });
        }
        let whole_steps = |s: f32| s.fract() == 0.0 && (1.0..=TransitionRow::MAX_STEPS as f32).contains(&s);
        if let Some((row, &steps)) = payload.chunks_exact(width).map(|r| &r[width - 1]).enumerate().find(|(_, s)| !whole_steps(**s)) {
            return Err(MessageError::Steps { actor_id: self.actor_id, row, steps });
        }
        Ok(rows)
    }
}

/// One transition (s, a, r, s', terminated) and where its action came from, as a view into a
/// row of floats: `[obs (obs_dim), action (act_dim), reward, next_obs (obs_dim), terminated
/// (0 or 1), from_warmup (0 or 1), steps]`. Truncation is not stored: a time-limit cut is
/// bootstrapped like any other step. An N-step row (D4PG's, assembled by the actors' adder)
/// spans `steps` env steps: its reward is the discounted sum sum_k gamma^k r_{t+k} over them and
/// its next_obs the state after the last, to be bootstrapped with gamma^steps; every other row
/// spans 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransitionRow<'a> {
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: f32,
    pub next_obs: &'a [f32],
    pub terminated: bool,
    /// The action was drawn uniformly at random before the actor had any learner weights
    /// (the warm-up), not chosen by a policy.
    pub from_warmup: bool,
    /// Env steps the row spans: 1, or up to N for an N-step row.
    pub steps: u32,
}

impl<'a> TransitionRow<'a> {
    /// Most env steps a row may span.
    pub const MAX_STEPS: u32 = 100;

    /// Floats per row.
    pub const fn width(obs_dim: usize, act_dim: usize) -> usize {
        2 * obs_dim + act_dim + 4
    }

    /// Reads a row of exactly [`Self::width`] floats.
    pub fn parse(row: &'a [f32], obs_dim: usize, act_dim: usize) -> Self {
        debug_assert_eq!(row.len(), Self::width(obs_dim, act_dim));
        let (obs, rest) = row.split_at(obs_dim);
        let (action, rest) = rest.split_at(act_dim);
        let (reward, rest) = rest.split_at(1);
        let (next_obs, flags) = rest.split_at(obs_dim);
        Self { obs, action, reward: reward[0], next_obs, terminated: flags[0] != 0.0, from_warmup: flags[1] != 0.0, steps: flags[2] as u32 }
    }

    /// Appends this transition's floats to `out`.
    pub fn append_to(&self, out: &mut Vec<f32>) {
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        out.extend_from_slice(self.obs);
        out.extend_from_slice(self.action);
        out.push(self.reward);
        out.extend_from_slice(self.next_obs);
        out.push(flag(self.terminated));
        out.push(flag(self.from_warmup));
        out.push(self.steps as f32);
    }
}

/// Header of one on-policy segment (A2C, PPO): `steps` consecutive env steps of one actor,
/// all acted by the policy of `policy_version`; the payload is a [`SegmentStep`] per step.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("cocrit::SegmentHeader")]
pub struct SegmentHeader {
    /// Policy version (the weights' [`WeightsHeader::version`]) that acted every step.
    pub policy_version: u64,
    /// Learner epoch of those weights.
    pub learner_epoch: u32,
    pub actor_id: u32,
    pub steps: u32,
    pub obs_dim: u32,
    pub act_dim: u32,
    /// The segment's number in its actor process (1, 2, ...).
    pub sequence: u32,
    /// Microseconds the actor waited, before the segment's first step, for the weights that
    /// acted it (the freshness rule's cost).
    pub waited_us: u64,
}

impl SegmentHeader {
    /// Checks the header against the run's sizes, the payload's length (at most `max_steps`
    /// steps), every value for finiteness and the end flags. Returns the number of steps.
    pub fn validate(&self, payload: &[f32], obs_dim: usize, act_dim: usize, max_steps: usize) -> Result<usize, MessageError> {
        if self.obs_dim as usize != obs_dim || self.act_dim as usize != act_dim {
            return Err(MessageError::SegmentDimensions { actor_id: self.actor_id, obs_dim: self.obs_dim, act_dim: self.act_dim, expected_obs: obs_dim, expected_act: act_dim });
        }
        let width = SegmentStep::width(obs_dim, act_dim);
        let steps = self.steps as usize;
        if steps == 0 || steps > max_steps || steps.checked_mul(width) != Some(payload.len()) {
            return Err(MessageError::SegmentLength { actor_id: self.actor_id, steps: self.steps, width, len: payload.len(), max: max_steps });
        }
        if let Some(i) = payload.iter().position(|v| !v.is_finite()) {
            return Err(MessageError::SegmentNonFinite { actor_id: self.actor_id, step: i / width });
        }
        let flag = |v: f32| v == 0.0 || v == 1.0;
        for (step, row) in payload.chunks_exact(width).enumerate() {
            let (terminated, truncated) = (row[obs_dim + act_dim + 1], row[obs_dim + act_dim + 2]);
            if !flag(terminated) || !flag(truncated) || terminated + truncated > 1.0 {
                return Err(MessageError::SegmentFlags { actor_id: self.actor_id, step, terminated, truncated });
            }
        }
        Ok(steps)
    }
}

/// One step of an on-policy segment, as a view into a row of floats: `[obs (obs_dim), action
/// (act_dim), reward, terminated (0 or 1), truncated (0 or 1), log_prob, value, next_value]`.
/// `action` is the Gaussian's sample before the env's clip to [-1, 1] and `log_prob` its
/// log-density under the acting policy; `value` is V(obs) and `next_value` V(next state) by the
/// acting policy's value network: the bootstrap at a truncation (time limit or blow-up) and at
/// the segment's last step. At a terminal state `next_value` is 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentStep<'a> {
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub log_prob: f32,
    pub value: f32,
    pub next_value: f32,
}

impl<'a> SegmentStep<'a> {
    /// Floats per step.
    pub const fn width(obs_dim: usize, act_dim: usize) -> usize {
        obs_dim + act_dim + 6
    }

    /// Reads a step of exactly [`Self::width`] floats.
    pub fn parse(row: &'a [f32], obs_dim: usize, act_dim: usize) -> Self {
        debug_assert_eq!(row.len(), Self::width(obs_dim, act_dim));
        let (obs, rest) = row.split_at(obs_dim);
        let (action, rest) = rest.split_at(act_dim);
        Self { obs, action, reward: rest[0], terminated: rest[1] != 0.0, truncated: rest[2] != 0.0, log_prob: rest[3], value: rest[4], next_value: rest[5] }
    }

    /// Appends this step's floats to `out`.
    pub fn append_to(&self, out: &mut Vec<f32>) {
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        out.extend_from_slice(self.obs);
        out.extend_from_slice(self.action);
        out.extend_from_slice(&[self.reward, flag(self.terminated), flag(self.truncated), self.log_prob, self.value, self.next_value]);
    }
}

/// Summary of one finished episode, published by the actor that ran it.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("cocrit::EpisodeSummary")]
pub struct EpisodeSummary {
    /// Undiscounted sum of rewards.
    pub episode_return: f64,
    /// max over t of the discounted return-to-go R_t = sum_{i>=t} gamma^(i-t) r_i (training gamma).
    pub max_discounted_return: f64,
    pub policy_version: u64,
    pub actor_id: u32,
    pub length: u32,
    /// 1 if the episode ended in a terminal state.
    pub terminated: u8,
    /// 1 if the time limit or a blow-up cut it.
    pub truncated: u8,
    /// 1 if the physics blew up (non-finite state, a body far outside the arena): the step
    /// into the blown-up state was dropped and the episode counts as truncated, never as
    /// terminated.
    pub blew_up: u8,
    /// 1 if any of its steps was acted before the actor had learner weights (the warm-up's
    /// uniform random actions): such an episode says nothing about what a policy can reach.
    pub from_warmup: u8,
    pub _reserved: [u8; 4],
}

impl EpisodeSummary {
    /// Checks what a receiver relies on: finite returns, at least one step, flags 0 or 1, and
    /// never terminated and truncated at once.
    pub fn validate(&self) -> Result<(), MessageError> {
        let bad = |what| Err(MessageError::Episode { actor_id: self.actor_id, what });
        if !self.episode_return.is_finite() || !self.max_discounted_return.is_finite() {
            return bad("a non-finite return");
        }
        if self.length == 0 {
            return bad("a length of 0 steps");
        }
        if [self.terminated, self.truncated, self.blew_up, self.from_warmup].iter().any(|&f| f > 1) {
            return bad("a flag other than 0 or 1");
        }
        if self.terminated == 1 && self.truncated == 1 {
            return bad("both terminated and truncated");
        }
        Ok(())
    }
}

/// Header of the actor weights; the payload is the flat parameter vector.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend, bytemuck::Pod, bytemuck::Zeroable)]
#[type_name("cocrit::WeightsHeader")]
pub struct WeightsHeader {
    /// Number of learner updates these weights have seen (starts again at a learner restart,
    /// which is why the epoch travels with it).
    pub version: u64,
    /// Hash of the network layout (layer sizes and parameter order).
    pub layout_hash: u64,
    pub learner_epoch: u32,
    pub param_count: u32,
    /// In a lockstep run, the [`TransitionHeader::sequence`] of the batch whose updates these
    /// weights include (0 otherwise). Version 0 means no update yet: an acknowledgement during
    /// the warm-up, not weights to act with.
    pub acked_sequence: u32,
    pub _reserved: u32,
}

impl WeightsHeader {
    /// Checks that the weights fit a policy of `layout_hash` with `param_count` parameters.
    pub fn validate(&self, payload: &[f32], layout_hash: u64, param_count: usize) -> Result<(), MessageError> {
        if self.layout_hash != layout_hash {
            return Err(MessageError::Layout { got: self.layout_hash, expected: layout_hash });
        }
        if self.param_count as usize != param_count || payload.len() != param_count {
            return Err(MessageError::ParamCount { announced: self.param_count, len: payload.len(), expected: param_count });
        }
        if let Some(index) = payload.iter().position(|v| !v.is_finite()) {
            return Err(MessageError::NonFiniteWeights { index });
        }
        Ok(())
    }
}

/// A request to the evaluator: run `episodes` deterministic test episodes with the weights
/// in the payload (a snapshot of the actor at `env_steps`).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("cocrit::EvalRequestHeader")]
pub struct EvalRequestHeader {
    pub request_id: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub weights: WeightsHeader,
    pub episodes: u32,
    pub _reserved: u32,
}

/// The evaluator's answer. The payload holds `[return, length]` per episode, then one probe
/// row `[obs, action, discounted return-to-go]` per state the test episodes visited (the
/// overestimation probe of Fig. 6-8: the learner compares its critic's Q(s, a) with them).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("cocrit::EvalResultHeader")]
pub struct EvalResultHeader {
    pub request_id: u64,
    pub env_steps: u64,
    pub updates: u64,
    pub mean_return: f64,
    pub std_return: f64,
    pub mean_length: f64,
    pub learner_epoch: u32,
    pub episodes: u32,
    pub probe_rows: u32,
    pub _reserved: u32,
}

impl EvalResultHeader {
    /// Floats per probe row.
    pub const fn probe_width(obs_dim: usize, act_dim: usize) -> usize {
        obs_dim + act_dim + 1
    }

    /// The longest result payload of an evaluation of `episodes` episodes of at most
    /// `max_episode_steps` steps: each episode's return and length, then a probe row per step.
    pub const fn max_payload(episodes: usize, max_episode_steps: usize, obs_dim: usize, act_dim: usize) -> usize {
        episodes * (2 + max_episode_steps * Self::probe_width(obs_dim, act_dim))
    }

    /// Checks the payload's length and values; returns the probe rows' part of it.
    pub fn probe<'a>(&self, payload: &'a [f32], obs_dim: usize, act_dim: usize) -> Result<&'a [f32], MessageError> {
        let width = Self::probe_width(obs_dim, act_dim);
        let episodes = 2 * self.episodes as usize;
        let expected = (self.probe_rows as usize).checked_mul(width).and_then(|n| n.checked_add(episodes));
        if expected != Some(payload.len()) {
            return Err(MessageError::ProbeLength { request_id: self.request_id, episodes: self.episodes, probe_rows: self.probe_rows, width, len: payload.len() });
        }
        if let Some(index) = payload.iter().position(|v| !v.is_finite()) {
            return Err(MessageError::NonFiniteProbe { request_id: self.request_id, index });
        }
        Ok(&payload[episodes..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(obs_dim: usize, act_dim: usize, rows: usize) -> Vec<f32> {
        let mut out = Vec::new();
        for r in 0..rows {
            let obs: Vec<f32> = (0..obs_dim).map(|i| (r * 10 + i) as f32).collect();
            let next: Vec<f32> = obs.iter().map(|v| v + 0.5).collect();
            let action: Vec<f32> = (0..act_dim).map(|i| -(i as f32) / 10.0).collect();
            TransitionRow { obs: &obs, action: &action, reward: r as f32, next_obs: &next, terminated: r % 2 == 1, from_warmup: r == 0, steps: 1 }
                .append_to(&mut out);
        }
        out
    }

    #[test]
    fn row_round_trip() {
        let (o, a) = (5, 2);
        let data = batch(o, a, 3);
        let width = TransitionRow::width(o, a);
        assert_eq!(width, 16);
        assert_eq!(data.len(), 3 * width);
        let row = TransitionRow::parse(&data[width..2 * width], o, a);
        assert_eq!(row.obs, &[10.0, 11.0, 12.0, 13.0, 14.0]);
        assert_eq!(row.action, &[-0.0, -0.1]);
        assert_eq!(row.reward, 1.0);
        assert_eq!(row.next_obs, &[10.5, 11.5, 12.5, 13.5, 14.5]);
        assert!(row.terminated && !row.from_warmup);
        let first = TransitionRow::parse(&data[..width], o, a);
        assert!(!first.terminated && first.from_warmup);
    }

    #[test]
    fn transition_header_validation() {
        let (o, a) = (5, 1);
        let mut data = batch(o, a, 4);
        let header = TransitionHeader { rows: 4, obs_dim: 5, act_dim: 1, actor_id: 3, ..Default::default() };
        assert_eq!(header.validate(&data, o, a), Ok(4));
        assert!(matches!(header.validate(&data, 6, a), Err(MessageError::Dimensions { .. })));
        let short = TransitionHeader { rows: 5, ..header };
        assert!(matches!(short.validate(&data, o, a), Err(MessageError::RowCount { .. })));
        let empty = TransitionHeader { rows: 0, ..header };
        assert!(matches!(empty.validate(&[], o, a), Err(MessageError::RowCount { .. })));
        let huge = TransitionHeader { rows: u32::MAX, ..header };
        assert!(matches!(huge.validate(&data, o, a), Err(MessageError::RowCount { .. })));
        data[2 * TransitionRow::width(o, a) + 3] = f32::NAN;
        assert_eq!(header.validate(&data, o, a), Err(MessageError::NonFinite { actor_id: 3, row: 2 }));
        data[2 * TransitionRow::width(o, a) + 3] = f32::INFINITY;
        assert!(header.validate(&data, o, a).is_err());
        // The steps column: a whole number in 1..=100.
        let mut data = batch(o, a, 4);
        let width = TransitionRow::width(o, a);
        data[2 * width - 1] = 5.0;
        assert_eq!(header.validate(&data, o, a), Ok(4), "an N-step row");
        assert_eq!(TransitionRow::parse(&data[width..2 * width], o, a).steps, 5);
        for bad in [0.0, 2.5, 101.0, -1.0] {
            data[3 * width - 1] = bad;
            let e = header.validate(&data, o, a).unwrap_err();
            assert_eq!(e, MessageError::Steps { actor_id: 3, row: 2, steps: bad });
            assert!(e.to_string().contains("a whole number in 1..=100"), "{e}");
        }
    }

    fn segment(obs_dim: usize, act_dim: usize, steps: usize) -> Vec<f32> {
        let mut out = Vec::new();
        for t in 0..steps {
            let obs: Vec<f32> = (0..obs_dim).map(|i| (t * 10 + i) as f32).collect();
            let action: Vec<f32> = (0..act_dim).map(|i| 1.5 - i as f32).collect();
            SegmentStep { obs: &obs, action: &action, reward: t as f32, terminated: t == 1, truncated: t == 2, log_prob: -1.25, value: 0.5, next_value: if t == 1 { 0.0 } else { 0.75 } }.append_to(&mut out);
        }
        out
    }

    #[test]
    fn segment_step_round_trip() {
        let (o, a) = (3, 2);
        let data = segment(o, a, 3);
        let width = SegmentStep::width(o, a);
        assert_eq!(width, 11);
        assert_eq!(data.len(), 3 * width);
        let step = SegmentStep::parse(&data[width..2 * width], o, a);
        assert_eq!(step.obs, &[10.0, 11.0, 12.0]);
        assert_eq!(step.action, &[1.5, 0.5], "the unclipped sample");
        assert_eq!((step.reward, step.terminated, step.truncated), (1.0, true, false));
        assert_eq!((step.log_prob, step.value, step.next_value), (-1.25, 0.5, 0.0));
        let truncated = SegmentStep::parse(&data[2 * width..], o, a);
        assert!(truncated.truncated && !truncated.terminated);
        assert_eq!(truncated.next_value, 0.75);
    }

    #[test]
    fn segment_header_validation() {
        let (o, a) = (3, 2);
        let width = SegmentStep::width(o, a);
        let data = segment(o, a, 4);
        let header = SegmentHeader { steps: 4, obs_dim: 3, act_dim: 2, actor_id: 5, policy_version: 9, ..Default::default() };
        assert_eq!(header.validate(&data, o, a, 2048), Ok(4));
        assert!(matches!(header.validate(&data, o, 1, 2048), Err(MessageError::SegmentDimensions { .. })));
        assert!(matches!(header.validate(&data, o, a, 3), Err(MessageError::SegmentLength { .. })), "longer than allowed");
        assert!(matches!(SegmentHeader { steps: 5, ..header }.validate(&data, o, a, 2048), Err(MessageError::SegmentLength { .. })));
        assert!(matches!(SegmentHeader { steps: 0, ..header }.validate(&[], o, a, 2048), Err(MessageError::SegmentLength { .. })));
        assert!(SegmentHeader { steps: u32::MAX, ..header }.validate(&data, o, a, usize::MAX).is_err());
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut d = data.clone();
            d[3 * width - 1] = bad;
            assert_eq!(header.validate(&d, o, a, 2048), Err(MessageError::SegmentNonFinite { actor_id: 5, step: 2 }));
        }
        // The end flags: each 0 or 1, never both.
        for (terminated, truncated) in [(1.0, 1.0), (0.5, 0.0), (0.0, 2.0), (-1.0, 0.0)] {
            let mut d = data.clone();
            d[3 * width + o + a + 1] = terminated;
            d[3 * width + o + a + 2] = truncated;
            let e = header.validate(&d, o, a, 2048).unwrap_err();
            assert_eq!(e, MessageError::SegmentFlags { actor_id: 5, step: 3, terminated, truncated });
            assert!(e.to_string().contains("not both 1"), "{e}");
        }
    }

    #[test]
    fn weights_header_validation() {
        let w = vec![0.0f32; 10];
        let h = WeightsHeader { version: 7, layout_hash: 42, learner_epoch: 1, param_count: 10, ..Default::default() };
        assert!(h.validate(&w, 42, 10).is_ok());
        assert!(matches!(h.validate(&w, 43, 10), Err(MessageError::Layout { .. })));
        assert!(matches!(h.validate(&w[..9], 42, 10), Err(MessageError::ParamCount { .. })));
        assert!(matches!(h.validate(&w, 42, 11), Err(MessageError::ParamCount { .. })));
        let mut nan = w.clone();
        nan[4] = f32::NAN;
        assert_eq!(h.validate(&nan, 42, 10), Err(MessageError::NonFiniteWeights { index: 4 }));
    }

    #[test]
    fn eval_result_probe_validation() {
        let h = EvalResultHeader { episodes: 2, probe_rows: 3, ..Default::default() };
        let payload: Vec<f32> = (0..4 + 3 * 4).map(|i| i as f32).collect();
        let probe = h.probe(&payload, 2, 1).unwrap();
        assert_eq!(probe.len(), 12);
        assert_eq!(probe[0], 4.0);
        assert!(h.probe(&payload[1..], 2, 1).is_err());
        assert!(h.probe(&payload, 3, 1).is_err());
        let huge = EvalResultHeader { probe_rows: u32::MAX, ..h };
        assert!(huge.probe(&payload, 2, 1).is_err());
        let mut bad = payload.clone();
        bad[7] = f32::NAN;
        assert!(h.probe(&bad, 2, 1).is_err());
    }

    #[test]
    fn headers_have_no_implicit_padding() {
        // repr(C) layouts: sizes equal the sum of the fields, so both sides read the same bytes.
        assert_eq!(std::mem::size_of::<TransitionHeader>(), 8 + 5 * 4 + 4);
        assert_eq!(std::mem::size_of::<EpisodeSummary>(), 3 * 8 + 2 * 4 + 8);
        assert_eq!(std::mem::size_of::<SegmentHeader>(), 2 * 8 + 6 * 4);
        assert_eq!(std::mem::size_of::<WeightsHeader>(), 2 * 8 + 4 * 4);
        assert_eq!(std::mem::size_of::<EvalRequestHeader>(), 3 * 8 + 32 + 8);
        assert_eq!(std::mem::size_of::<EvalResultHeader>(), 6 * 8 + 4 * 4);
    }
}
