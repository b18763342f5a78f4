//! What crosses the network: the run's Zenoh key expressions and the envelope that carries one
//! iceoryx2 sample (its `#[repr(C)]` header and its `[f32]` payload, little-endian, as in
//! shared memory) with the protocol version and the time it was sent. Decoding validates a sample exactly as a local
//! receiver does, so nothing malformed from another host is ever published locally.

use cocrit_protocol::PROTOCOL_VERSION;
use cocrit_protocol::messages::{EpisodeSummary, MessageError, TransitionHeader, WeightsHeader};

/// The prefix of every key of every run.
const ROOT: &str = "cocrit";

/// The Zenoh key expressions of one run: everything lives under `cocrit/<run>/`.
#[derive(Debug, Clone)]
pub struct Keys {
    run: String,
}

impl Keys {
    /// Keys of the run named `run` (letters, digits, `-`, `_` and `.`, as a run dir's name).
    pub fn new(run: &str) -> anyhow::Result<Self> {
        let plain = !run.is_empty() && run.len() <= 128 && run.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
        anyhow::ensure!(plain, "run name '{run}' cannot name Zenoh keys: use 1 to 128 letters, digits, '-', '_' or '.' (a run dir's last path component)");
        Ok(Self { run: run.to_string() })
    }

    fn key(&self, tail: &str) -> String {
        format!("{ROOT}/{}/{tail}", self.run)
    }

    /// The run's name.
    pub fn run(&self) -> &str {
        &self.run
    }

    /// Every key of the run (what access control allows).
    pub fn all(&self) -> String {
        self.key("**")
    }

    /// Queried by a joining host: the run's config and the host's actor ids.
    pub fn join(&self) -> String {
        self.key("join")
    }

    /// The join key of every run: the learner's host answers them all, so that a host that
    /// names another run is told so instead of hearing nothing.
    pub fn joins_of_any_run() -> String {
        format!("{ROOT}/*/join")
    }

    /// The run a join key names (`cocrit/<run>/join`), or None for a key that is not one.
    pub fn run_of_join(key: &str) -> Option<&str> {
        key.strip_prefix(ROOT)?.strip_prefix('/')?.strip_suffix("/join").filter(|run| !run.is_empty() && !run.contains('/'))
    }

    /// Queried with every transition batch and episode summary of a remote actor; the reply
    /// acknowledges it once it is in the learner's shared memory (the backpressure).
    pub fn upstream(&self) -> String {
        self.key("upstream")
    }

    /// The actor's weights, put by the learner's host at every broadcast.
    pub fn weights(&self) -> String {
        self.key("weights")
    }

    /// Queried for the newest weights (a host that joins or comes back).
    pub fn newest_weights(&self) -> String {
        self.key("weights/newest")
    }

    /// A remote host's heartbeat.
    pub fn host(&self, host: &str) -> String {
        self.key(&format!("hosts/{host}"))
    }

    /// Every remote host's heartbeat.
    pub fn hosts(&self) -> String {
        self.key("hosts/*")
    }

    /// Put by the learner's host when the run ends.
    pub fn ended(&self) -> String {
        self.key("ended")
    }
}

/// The envelope's first bytes.
const MAGIC: [u8; 4] = *b"CCRT";
/// Magic, protocol version, kind, padding, and the send time (ns since the Unix epoch).
const PREAMBLE: usize = 20;

/// Which sample an envelope carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    Transitions = 1,
    Episode = 2,
    Weights = 3,
}

/// A decoded, validated sample.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    Transitions(TransitionHeader, Vec<f32>),
    Episode(EpisodeSummary),
    Weights(WeightsHeader, Vec<f32>),
}

/// Why an envelope was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("not a cocrit envelope ({0})")]
    Malformed(&'static str),
    #[error("sent by cocrit protocol version {0}; this host speaks {PROTOCOL_VERSION}: build both hosts from the same source")]
    Protocol(u32),
    #[error("{0}")]
    Invalid(#[from] MessageError),
}

/// What a receiver checks samples against: the run's sizes and policy layout.
#[derive(Debug, Clone, Copy)]
pub struct Expected {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub layout_hash: u64,
    pub param_count: usize,
}

/// The envelope of a sample: `header` then `payload`.
pub fn encode<H: bytemuck::Pod>(kind: Kind, header: &H, payload: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(PREAMBLE + size_of::<H>() + 4 * payload.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    out.extend_from_slice(&[kind as u8, 0, 0, 0]);
    out.extend_from_slice(&unix_ns().to_le_bytes());
    out.extend_from_slice(bytemuck::bytes_of(header));
    out.extend_from_slice(bytemuck::cast_slice(payload));
    out
}

/// Now, in ns since the Unix epoch.
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// When a (decodable) envelope was sent, by its sender's clock.
pub fn sent_at_ns(bytes: &[u8]) -> Option<u64> {
    bytes.get(12..20).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
}

/// Decodes and validates an envelope as the receiver of `expected` would a local sample.
pub fn decode(bytes: &[u8], expected: &Expected) -> Result<Message, WireError> {
    if bytes.len() < PREAMBLE || bytes[..4] != MAGIC {
        return Err(WireError::Malformed("no cocrit preamble"));
    }
    let version = u32::from_le_bytes(bytes[4..8].try_into().expect("4 bytes"));
    if version != PROTOCOL_VERSION {
        return Err(WireError::Protocol(version));
    }
    let body = &bytes[PREAMBLE..];
    match bytes[8] {
        k if k == Kind::Transitions as u8 => {
            let (header, payload) = split::<TransitionHeader>(body)?;
            header.validate(&payload, expected.obs_dim, expected.act_dim)?;
            Ok(Message::Transitions(header, payload))
        }
        k if k == Kind::Episode as u8 => {
            let (summary, rest) = split::<EpisodeSummary>(body)?;
            if !rest.is_empty() {
                return Err(WireError::Malformed("an episode summary with a payload"));
            }
            summary.validate()?;
            Ok(Message::Episode(summary))
        }
        k if k == Kind::Weights as u8 => {
            let (header, payload) = split::<WeightsHeader>(body)?;
            header.validate(&payload, expected.layout_hash, expected.param_count)?;
            Ok(Message::Weights(header, payload))
        }
        _ => Err(WireError::Malformed("an unknown kind of sample")),
    }
}

/// The header `H` at the start of `body` and the floats after it.
fn split<H: bytemuck::Pod>(body: &[u8]) -> Result<(H, Vec<f32>), WireError> {
    let n = size_of::<H>();
    if body.len() < n || !(body.len() - n).is_multiple_of(4) {
        return Err(WireError::Malformed("a header or payload cut short"));
    }
    let header = bytemuck::pod_read_unaligned::<H>(&body[..n]);
    let payload = body[n..].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect();
    Ok((header, payload))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cocrit_protocol::messages::TransitionRow;

    const EXPECTED: Expected = Expected { obs_dim: 2, act_dim: 1, layout_hash: 0xfeed, param_count: 3 };

    fn batch(rows: usize) -> (TransitionHeader, Vec<f32>) {
        let mut payload = Vec::new();
        for i in 0..rows {
            let x = i as f32;
            TransitionRow { obs: &[x, 1.0], action: &[0.5], reward: -x, next_obs: &[x + 1.0, 1.0], terminated: i == rows - 1, from_warmup: false, steps: 1 }.append_to(&mut payload);
        }
        let header = TransitionHeader { policy_version: 7, learner_epoch: 1, actor_id: 3, rows: rows as u32, obs_dim: 2, act_dim: 1, sequence: 9 };
        (header, payload)
    }

    #[test]
    fn every_kind_round_trips_exactly() {
        let (header, payload) = batch(4);
        assert_eq!(decode(&encode(Kind::Transitions, &header, &payload), &EXPECTED), Ok(Message::Transitions(header, payload)));
        let episode = EpisodeSummary { episode_return: 12.5, max_discounted_return: 3.0, policy_version: 2, actor_id: 3, length: 40, truncated: 1, ..Default::default() };
        assert_eq!(decode(&encode(Kind::Episode, &episode, &[]), &EXPECTED), Ok(Message::Episode(episode)));
        let weights = WeightsHeader { version: 5, layout_hash: 0xfeed, learner_epoch: 2, param_count: 3, ..Default::default() };
        let bytes = encode(Kind::Weights, &weights, &[0.1, -0.2, 0.3]);
        assert_eq!(decode(&bytes, &EXPECTED), Ok(Message::Weights(weights, vec![0.1, -0.2, 0.3])));
        let sent = sent_at_ns(&bytes).unwrap();
        assert!(sent <= unix_ns() && unix_ns() - sent < 1_000_000_000, "the send time is now");
    }

    #[test]
    fn malformed_foreign_and_invalid_samples_are_refused_with_the_reason() {
        let (header, payload) = batch(2);
        let good = encode(Kind::Transitions, &header, &payload);
        assert_eq!(decode(&good[..good.len() - 2], &EXPECTED), Err(WireError::Malformed("a header or payload cut short")));
        assert_eq!(decode(b"HTTP/1.1 200 OK", &EXPECTED), Err(WireError::Malformed("no cocrit preamble")));
        let mut other_version = good.clone();
        other_version[4..8].copy_from_slice(&(PROTOCOL_VERSION + 1).to_le_bytes());
        assert_eq!(decode(&other_version, &EXPECTED), Err(WireError::Protocol(PROTOCOL_VERSION + 1)));
        let mut unknown = good.clone();
        unknown[8] = 99;
        assert_eq!(decode(&unknown, &EXPECTED), Err(WireError::Malformed("an unknown kind of sample")));

        // Validated as a local receiver does: sizes, row count, finiteness.
        let wrong_sizes = TransitionHeader { obs_dim: 3, ..header };
        assert!(matches!(decode(&encode(Kind::Transitions, &wrong_sizes, &payload), &EXPECTED), Err(WireError::Invalid(MessageError::Dimensions { .. }))));
        let more_rows = TransitionHeader { rows: 3, ..header };
        assert!(matches!(decode(&encode(Kind::Transitions, &more_rows, &payload), &EXPECTED), Err(WireError::Invalid(MessageError::RowCount { .. }))));
        let mut nan = payload.clone();
        nan[1] = f32::NAN;
        assert!(matches!(decode(&encode(Kind::Transitions, &header, &nan), &EXPECTED), Err(WireError::Invalid(MessageError::NonFinite { .. }))));
        let foreign_layout = WeightsHeader { layout_hash: 1, param_count: 3, ..Default::default() };
        assert!(matches!(decode(&encode(Kind::Weights, &foreign_layout, &[0.0; 3]), &EXPECTED), Err(WireError::Invalid(MessageError::Layout { .. }))));
        let both = EpisodeSummary { length: 5, terminated: 1, truncated: 1, ..Default::default() };
        assert!(matches!(decode(&encode(Kind::Episode, &both, &[]), &EXPECTED), Err(WireError::Invalid(MessageError::Episode { what: "both terminated and truncated", .. }))));
        let infinite = EpisodeSummary { length: 5, episode_return: f64::INFINITY, ..Default::default() };
        assert!(matches!(decode(&encode(Kind::Episode, &infinite, &[]), &EXPECTED), Err(WireError::Invalid(MessageError::Episode { .. }))));
    }

    #[test]
    fn run_names_that_cannot_be_keys_are_refused() {
        assert_eq!(Keys::new("idp-s0_2.1").unwrap().upstream(), "cocrit/idp-s0_2.1/upstream");
        assert_eq!(Keys::run_of_join(&Keys::new("idp-s0").unwrap().join()), Some("idp-s0"));
        for not_a_join in ["cocrit/a/b/join", "cocrit/a/upstream", "other/a/join", "cocrit//join"] {
            assert_eq!(Keys::run_of_join(not_a_join), None, "{not_a_join}");
        }
        for bad in ["", "a/b", "a*", "run name", "x$"] {
            let e = Keys::new(bad).unwrap_err().to_string();
            assert!(e.contains("letters, digits"), "{bad}: {e}");
        }
    }
}
