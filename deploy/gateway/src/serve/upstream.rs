//! Samples coming up from remote actors: screened (validated as a local receiver would, and
//! from an admitted actor id), queued per actor, and forwarded into the run's shared memory
//! on that actor's own ports, so an actor whose queue is full holds up only itself.

use super::Counts;
use super::admission::host_of;
use crate::wire::{self, Expected, Message};
use anyhow::Result;
use cocrit_protocol::messages::{EpisodeSummary, TransitionHeader};
use cocrit_protocol::services::{self, EpisodeService, Ipc, SlicePublisher, SliceService};
use iceoryx2::port::SendError;
use iceoryx2::port::publisher::Publisher;
use std::collections::hash_map::Entry;
use std::collections::{BTreeMap, HashMap, VecDeque};

/// What remote actors send up.
#[derive(Debug, Clone, PartialEq)]
pub enum Upstream {
    Transitions(TransitionHeader, Vec<f32>),
    Episode(EpisodeSummary),
}

/// What screening makes of a sample.
#[derive(Debug, PartialEq)]
pub enum Screened {
    /// Valid, from an admitted actor: it goes on to the learner.
    Admitted(u32, Upstream),
    /// Valid, but from an actor id no admitted host was given.
    UnknownActor(u32),
    /// Refused by validation, with the reason.
    Invalid(String),
}

/// Screens the sample `bytes`: transitions of at most the run's `batch_rows` (what the actors'
/// ports are sized for) or an episode summary, from an actor id of an admitted host.
pub fn screen(bytes: &[u8], expected: &Expected, batch_rows: usize, counts: &Counts) -> Screened {
    match validate(bytes, expected, batch_rows) {
        Ok((id, sample)) if host_of(counts, id).is_some() => Screened::Admitted(id, sample),
        Ok((id, _)) => Screened::UnknownActor(id),
        Err(reason) => Screened::Invalid(reason),
    }
}

/// A sample from a remote actor, validated, with that actor's id.
fn validate(bytes: &[u8], expected: &Expected, batch_rows: usize) -> Result<(u32, Upstream), String> {
    match wire::decode(bytes, expected).map_err(|e| e.to_string())? {
        Message::Transitions(header, _) if header.rows as usize > batch_rows => Err(format!("a batch of {} rows; this run's batches hold at most {batch_rows} (actor.batch_rows)", header.rows)),
        Message::Transitions(header, rows) => Ok((header.actor_id, Upstream::Transitions(header, rows))),
        Message::Episode(summary) => Ok((summary.actor_id, Upstream::Episode(summary))),
        Message::Weights(..) => Err("weights go from the learner's host, not to it".into()),
    }
}

/// Admitted samples not yet in shared memory, per actor in arrival order, each with what
/// acknowledges it once it is there (`T`: the query it came with).
#[derive(Debug)]
pub struct Pending<T> {
    queues: BTreeMap<u32, VecDeque<(T, Upstream)>>,
}

impl<T> Default for Pending<T> {
    fn default() -> Self {
        Self { queues: BTreeMap::new() }
    }
}

impl<T> Pending<T> {
    pub fn push(&mut self, actor: u32, ticket: T, sample: Upstream) {
        self.queues.entry(actor).or_default().push_back((ticket, sample));
    }

    /// Offers each actor's samples to `send` in order until it declines one (that actor's
    /// queue is full), and returns those it took, in the order taken.
    pub fn deliver(&mut self, mut send: impl FnMut(u32, &Upstream) -> Result<bool>) -> Result<Vec<(u32, T, Upstream)>> {
        let mut delivered = Vec::new();
        for (&actor, queue) in self.queues.iter_mut() {
            while let Some((_, sample)) = queue.front() {
                if !send(actor, sample)? {
                    break;
                }
                let (ticket, sample) = queue.pop_front().expect("looked at above");
                delivered.push((actor, ticket, sample));
            }
        }
        Ok(delivered)
    }
}

/// Each remote actor's publishers into the run's services, made on its first sample; they
/// forward as the actor's own would (a full queue declines instead of blocking).
pub struct ForwardingPorts {
    transitions: SliceService<TransitionHeader>,
    episodes: EpisodeService,
    /// A transition sample's size: the run's `batch_rows` rows.
    batch_floats: usize,
    transition_ports: HashMap<u32, SlicePublisher<TransitionHeader>>,
    episode_ports: HashMap<u32, Publisher<Ipc, EpisodeSummary, ()>>,
}

impl ForwardingPorts {
    pub fn new(transitions: SliceService<TransitionHeader>, episodes: EpisodeService, batch_floats: usize) -> Self {
        Self { transitions, episodes, batch_floats, transition_ports: HashMap::new(), episode_ports: HashMap::new() }
    }

    /// Publishes `actor`'s sample; false if the learner did not take it (see [`sent`]).
    pub fn send(&mut self, actor: u32, sample: &Upstream) -> Result<bool> {
        match sample {
            Upstream::Transitions(header, rows) => {
                let port = match self.transition_ports.entry(actor) {
                    Entry::Occupied(port) => port.into_mut(),
                    Entry::Vacant(slot) => slot.insert(services::forwarding_slice_publisher(&self.transitions, self.batch_floats)?),
                };
                let mut loaned = port.loan_slice_uninit(rows.len()).map_err(|e| anyhow::anyhow!("loaning a transition sample: {e:?}"))?;
                *loaned.user_header_mut() = *header;
                sent(loaned.write_from_slice(rows).send())
            }
            Upstream::Episode(summary) => {
                let port = match self.episode_ports.entry(actor) {
                    Entry::Occupied(port) => port.into_mut(),
                    Entry::Vacant(slot) => slot.insert(services::forwarding_episode_publisher(&self.episodes)?),
                };
                sent(port.send_copy(*summary))
            }
        }
    }
}

/// True if a forwarding send reached the learner; false if its queue is full (or no learner
/// is connected yet, during a learner restart): the sample waits and goes again.
fn sent(result: Result<usize, SendError>) -> Result<bool> {
    match result {
        Ok(0) | Err(SendError::UnableToDeliver) => Ok(false),
        Ok(_) => Ok(true),
        Err(e) => Err(anyhow::anyhow!("publishing a remote sample: {e:?}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::Kind;
    use cocrit_protocol::messages::TransitionRow;

    const EXPECTED: Expected = Expected { obs_dim: 1, act_dim: 1, layout_hash: 0xfeed, param_count: 2 };
    const BATCH_ROWS: usize = 2;

    fn batch(actor_id: u32, rows: u32) -> (TransitionHeader, Vec<f32>) {
        let mut payload = Vec::new();
        for i in 0..rows {
            TransitionRow { obs: &[i as f32], action: &[0.5], reward: 1.0, next_obs: &[i as f32 + 1.0], terminated: false, from_warmup: false, steps: 1 }.append_to(&mut payload);
        }
        (TransitionHeader { actor_id, rows, obs_dim: 1, act_dim: 1, sequence: 1, ..Default::default() }, payload)
    }

    fn counts_with_host(first: u32, n: u32) -> Counts {
        let mut counts = Counts::default();
        counts.hosts.insert("a".into(), (first, n));
        counts
    }

    #[test]
    fn samples_of_admitted_actors_pass_and_the_others_are_told_apart() {
        let counts = counts_with_host(3, 2);
        let (header, rows) = batch(4, 2);
        let bytes = wire::encode(Kind::Transitions, &header, &rows);
        assert_eq!(screen(&bytes, &EXPECTED, BATCH_ROWS, &counts), Screened::Admitted(4, Upstream::Transitions(header, rows.clone())));
        let episode = EpisodeSummary { actor_id: 3, length: 10, episode_return: 2.0, ..Default::default() };
        assert_eq!(screen(&wire::encode(Kind::Episode, &episode, &[]), &EXPECTED, BATCH_ROWS, &counts), Screened::Admitted(3, Upstream::Episode(episode)));
        let stranger = TransitionHeader { actor_id: 5, ..header };
        assert_eq!(screen(&wire::encode(Kind::Transitions, &stranger, &rows), &EXPECTED, BATCH_ROWS, &counts), Screened::UnknownActor(5), "5 is past a's 3..5");
    }

    #[test]
    fn invalid_samples_are_refused_with_the_reason() {
        let counts = counts_with_host(0, 8);
        let reason = |bytes: &[u8]| match screen(bytes, &EXPECTED, BATCH_ROWS, &counts) {
            Screened::Invalid(reason) => reason,
            other => panic!("not refused: {other:?}"),
        };
        assert!(reason(b"not an envelope").contains("not a cocrit envelope"));
        let (header, rows) = batch(1, 3);
        assert_eq!(reason(&wire::encode(Kind::Transitions, &header, &rows)), "a batch of 3 rows; this run's batches hold at most 2 (actor.batch_rows)");
        let (header, mut rows) = batch(1, 1);
        rows[0] = f32::NAN;
        assert!(reason(&wire::encode(Kind::Transitions, &header, &rows)).contains("non-finite"));
        let weights = cocrit_protocol::messages::WeightsHeader { layout_hash: 0xfeed, param_count: 2, ..Default::default() };
        assert_eq!(reason(&wire::encode(Kind::Weights, &weights, &[0.0, 1.0])), "weights go from the learner's host, not to it");
    }

    fn episode(actor_id: u32, length: u32) -> Upstream {
        Upstream::Episode(EpisodeSummary { actor_id, length, ..Default::default() })
    }

    /// A sender whose ports have `room[actor]` places left.
    fn ports_with_room(room: &mut HashMap<u32, usize>) -> impl FnMut(u32, &Upstream) -> Result<bool> + '_ {
        |actor, _| {
            let left = room.get_mut(&actor).expect("an actor of the test");
            let taken = *left > 0;
            *left = left.saturating_sub(1);
            Ok(taken)
        }
    }

    fn tickets(delivered: Vec<(u32, usize, Upstream)>) -> Vec<(u32, usize)> {
        delivered.into_iter().map(|(actor, ticket, _)| (actor, ticket)).collect()
    }

    #[test]
    fn a_full_queue_holds_up_only_its_own_actor_and_order_is_kept() {
        let mut pending = Pending::default();
        for (ticket, (actor, length)) in [(1, 10), (2, 20), (1, 11), (2, 21), (1, 12)].into_iter().enumerate() {
            pending.push(actor, ticket, episode(actor, length));
        }
        // Actor 1's queue takes one sample, actor 2's everything.
        let mut room = HashMap::from([(1, 1), (2, usize::MAX)]);
        assert_eq!(tickets(pending.deliver(ports_with_room(&mut room)).unwrap()), [(1, 0), (2, 1), (2, 3)]);
        assert_eq!(tickets(pending.deliver(ports_with_room(&mut room)).unwrap()), [], "actor 1's queue is still full");
        room.insert(1, 5);
        let delivered = pending.deliver(ports_with_room(&mut room)).unwrap();
        assert_eq!(delivered.into_iter().map(|(_, _, s)| s).collect::<Vec<_>>(), [episode(1, 11), episode(1, 12)], "in arrival order");
        assert_eq!(tickets(pending.deliver(ports_with_room(&mut room)).unwrap()), [], "nothing left");
    }

    #[test]
    fn a_failed_send_is_an_error_and_keeps_the_sample() {
        let mut pending = Pending::default();
        pending.push(1, "q", episode(1, 5));
        assert!(pending.deliver(|_, _| Err(anyhow::anyhow!("broken port"))).is_err());
        assert_eq!(pending.deliver(|_, _| Ok(true)).unwrap().len(), 1, "the sample waited");
    }
}
