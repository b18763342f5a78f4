//! The single definition of every service of a run and of its ports' settings.
//!
//! Every process opens its services through these functions, so the settings (capacities,
//! buffers, overflow behaviour) always agree, and every service carries the protocol version
//! as an attribute: a process built from another protocol version is refused at open time
//! with a message that says so.

use crate::messages::{EpisodeSummary, EvalRequestHeader, EvalResultHeader, SegmentHeader, TransitionHeader, WeightsHeader};
use crate::{MAX_ACTORS, PROTOCOL_VERSION, RunNamespace};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use std::time::Duration;

/// The iceoryx2 service flavour of every cocrit service: inter-process shared memory.
pub type Ipc = ipc::Service;
/// Factory of a publish-subscribe service carrying `[f32]` rows behind a header `H`.
pub type SliceService<H> = publish_subscribe::PortFactory<Ipc, [f32], H>;
pub type SlicePublisher<H> = Publisher<Ipc, [f32], H>;
pub type SliceSubscriber<H> = Subscriber<Ipc, [f32], H>;
pub type EpisodeService = publish_subscribe::PortFactory<Ipc, EpisodeSummary, ()>;
pub type EventService = event::PortFactory<Ipc>;

/// Transition batches an actor may have queued at the learner before it has to wait: the
/// backpressure that enforces the replay ratio without dropping data.
pub const TRANSITION_QUEUE_DEPTH: usize = 2;
/// Episode summaries queued per actor before it waits.
const EPISODE_QUEUE_DEPTH: usize = 16;
/// Evaluation requests the evaluator can be behind by; also kept as history so that a
/// (re)started evaluator receives the requests it missed.
const EVAL_QUEUE_DEPTH: usize = 4;
/// Publishers per service: every actor, the evaluator, and one spare for tests and tools.
const MAX_PUBLISHERS: usize = MAX_ACTORS + 2;
/// Nodes per service: every process of a run plus tools, with room for restarts.
pub const MAX_NODES: usize = 2 * MAX_ACTORS + 8;
/// How a publish-subscribe service queues samples: what iceoryx2 sizes each publisher's
/// shared-memory segment by (`shm_budget`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueueShape {
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub history: usize,
    pub subscriber_buffer: usize,
    pub subscriber_borrowed: usize,
}

/// Samples each of our publishers may hold loaned at once.
pub const PUBLISHER_LOANS: usize = 1;

impl QueueShape {
    /// Samples in one publisher's data segment, as iceoryx2 0.10 counts them: every
    /// subscriber's buffer and borrowed samples, the history and the publisher's loans.
    pub const fn samples_per_publisher(&self) -> usize {
        self.max_subscribers * (self.subscriber_buffer + self.subscriber_borrowed) + self.history + PUBLISHER_LOANS
    }
}

pub const TRANSITIONS: QueueShape = QueueShape { max_publishers: MAX_PUBLISHERS, max_subscribers: 2, history: 0, subscriber_buffer: TRANSITION_QUEUE_DEPTH, subscriber_borrowed: 1 };
pub const SEGMENTS: QueueShape = QueueShape { max_publishers: MAX_PUBLISHERS, max_subscribers: 2, history: 0, subscriber_buffer: 1, subscriber_borrowed: 1 };
pub const EPISODES: QueueShape = QueueShape { max_publishers: MAX_PUBLISHERS, max_subscribers: 2, history: 0, subscriber_buffer: EPISODE_QUEUE_DEPTH, subscriber_borrowed: 1 };
pub const WEIGHTS: QueueShape = QueueShape { max_publishers: 2, max_subscribers: MAX_PUBLISHERS, history: 1, subscriber_buffer: 1, subscriber_borrowed: 1 };
pub const EVAL_REQUESTS: QueueShape = QueueShape { max_publishers: 2, max_subscribers: 4, history: EVAL_QUEUE_DEPTH, subscriber_buffer: EVAL_QUEUE_DEPTH, subscriber_borrowed: 1 };
pub const EVAL_RESULTS: QueueShape = QueueShape { max_publishers: 4, max_subscribers: 2, history: 0, subscriber_buffer: EVAL_QUEUE_DEPTH, subscriber_borrowed: 1 };

/// How long a blocked publisher retries before its `send` returns, so that it can look at
/// signals and the learner's liveness and then try again with the same data.
pub const SEND_RETRY_WINDOW: Duration = Duration::from_millis(250);

/// Why a service or port could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(
        "service {service} speaks another protocol (this process speaks cocrit protocol version {PROTOCOL_VERSION}); \
         stop the other run or rebuild both sides from the same source"
    )]
    ProtocolMismatch { service: String },
    #[error("cannot open service {service}: {cause}")]
    Open { service: String, cause: String },
    #[error("cannot create a {port} port on {service}: {cause}")]
    Port { service: String, port: &'static str, cause: String },
    #[error("cannot create the iceoryx2 node '{name}': {cause} (is /dev/shm full or not writable?)")]
    Node { name: String, cause: String },
}

/// The services of one run, opened from one node.
pub struct RunServices {
    pub node: Node<Ipc>,
    pub namespace: RunNamespace,
    /// The process that started this one: the launcher named by [`LAUNCHER_PID_ENV`] or, for a
    /// process started otherwise, its parent when it opened its services.
    parent: nix::unistd::Pid,
}

/// The environment variable in which the launcher gives its children its pid, so that a child
/// whose launcher died even before the child started notices.
pub const LAUNCHER_PID_ENV: &str = "COCRIT_LAUNCHER_PID";

/// The process that started this one (see [`RunServices::termination_requested`]).
fn starting_process() -> nix::unistd::Pid {
    std::env::var(LAUNCHER_PID_ENV).ok().and_then(|v| v.parse().ok()).map_or_else(nix::unistd::getppid, nix::unistd::Pid::from_raw)
}

/// Prefix of the iceoryx2 node names of one run.
fn node_prefix(namespace: &RunNamespace) -> String {
    format!("{}-", namespace.as_str().replace('/', "-"))
}

/// Finds this run's dead nodes with iceoryx2's dead-node detection (processes that died
/// without cleaning up, e.g. by SIGKILL) and removes their stale resources; nodes of other
/// runs are left alone. Returns the roles (`actor-0`, `learner`, ...) of the nodes removed.
pub fn clean_dead_nodes(namespace: &RunNamespace) -> Result<Vec<String>, ServiceError> {
    let prefix = node_prefix(namespace);
    let mut dead = Vec::new();
    Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state
            && let Some(role) = view.details().as_ref().and_then(|d| d.name().as_str().strip_prefix(&prefix).map(str::to_string))
        {
            dead.push((role, view));
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ServiceError::Node { name: prefix.clone(), cause: format!("listing nodes: {e:?}") })?;
    Ok(dead.into_iter().filter_map(|(role, view)| view.try_remove_stale_resources().is_ok().then_some(role)).collect())
}

impl RunServices {
    /// Creates this process's node (`role` names it in iceoryx2's node list).
    pub fn new(namespace: RunNamespace, role: &str) -> Result<Self, ServiceError> {
        let name = format!("{}{role}", node_prefix(&namespace));
        let node_name = NodeName::new(&name).map_err(|e| ServiceError::Node { name: name.clone(), cause: format!("{e:?}") })?;
        // iceoryx2 by default cleans every dead node of the machine whenever a node is created
        // or dropped, other runs' included; a run cleans only its own (`clean_dead_nodes`).
        let mut config = Config::global_config().clone();
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        let node = NodeBuilder::new()
            .config(&config)
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<Ipc>()
            .map_err(|e| ServiceError::Node { name, cause: format!("{e:?}") })?;
        Ok(Self { node, namespace, parent: starting_process() })
    }

    /// True once SIGTERM or SIGINT reached this process, or once the process that started it
    /// has died (its parent changed: the second line behind the launcher's parent-death
    /// signal, so that no process of a run outlives its launcher).
    pub fn termination_requested(&self) -> bool {
        self.node.wait(Duration::ZERO).is_err() || nix::unistd::getppid() != self.parent
    }

    fn name(&self, service: &str) -> Result<ServiceName, ServiceError> {
        let full = self.namespace.service(service);
        ServiceName::new(&full).map_err(|e| ServiceError::Open { service: full, cause: format!("{e:?}") })
    }

    /// A publish-subscribe service of `[f32]` slices behind a header `H`, queued as `shape`
    /// says; `safe_overflow` replaces the oldest sample of a full queue (latest-value
    /// services) instead of making the publisher wait (no loss).
    fn slice_service<H: std::fmt::Debug + ZeroCopySend + Default>(&self, service: &str, shape: QueueShape, safe_overflow: bool) -> Result<SliceService<H>, ServiceError> {
        let name = self.name(service)?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<[f32]>()
            .user_header::<H>()
            .max_publishers(shape.max_publishers)
            .max_subscribers(shape.max_subscribers)
            .max_nodes(MAX_NODES)
            .history_size(shape.history)
            .subscriber_max_buffer_size(shape.subscriber_buffer)
            .subscriber_max_borrowed_samples(shape.subscriber_borrowed)
            .enable_safe_overflow(safe_overflow)
            .open_or_create_with_attributes(&verifier())
            .map_err(|e| pubsub_error(&name, e))
    }

    /// Transition batches, actors to learner, with backpressure (no overflow, no loss).
    pub fn transitions(&self) -> Result<SliceService<TransitionHeader>, ServiceError> {
        self.slice_service("transitions", TRANSITIONS, false)
    }

    /// The on-policy actors' segments, actors to learner, with backpressure: one queued per
    /// actor (an actor waits for new weights after each).
    pub fn segments(&self) -> Result<SliceService<SegmentHeader>, ServiceError> {
        self.slice_service("segments", SEGMENTS, false)
    }

    /// Episode summaries, actors to learner, with backpressure.
    pub fn episodes(&self) -> Result<EpisodeService, ServiceError> {
        let name = self.name("episodes")?;
        self.node
            .service_builder(&name)
            .publish_subscribe::<EpisodeSummary>()
            .max_publishers(EPISODES.max_publishers)
            .max_subscribers(EPISODES.max_subscribers)
            .max_nodes(MAX_NODES)
            .history_size(EPISODES.history)
            .subscriber_max_buffer_size(EPISODES.subscriber_buffer)
            .subscriber_max_borrowed_samples(EPISODES.subscriber_borrowed)
            .enable_safe_overflow(false)
            .open_or_create_with_attributes(&verifier())
            .map_err(|e| pubsub_error(&name, e))
    }

    /// The actor's weights, learner to actors: latest value only (history 1, buffer 1,
    /// overflow replaces the older sample).
    pub fn weights(&self) -> Result<SliceService<WeightsHeader>, ServiceError> {
        self.slice_service("weights", WEIGHTS, true)
    }

    /// Evaluation requests (a weights snapshot each), learner to evaluator.
    pub fn eval_requests(&self) -> Result<SliceService<EvalRequestHeader>, ServiceError> {
        self.slice_service("eval_requests", EVAL_REQUESTS, true)
    }

    /// Evaluation results, evaluator to learner.
    pub fn eval_results(&self) -> Result<SliceService<EvalResultHeader>, ServiceError> {
        self.slice_service("eval_results", EVAL_RESULTS, true)
    }

    /// Wake-up events for the learner: an actor notifies after every batch and summary, so an
    /// idle learner sleeps instead of spinning.
    pub fn learner_wakeup(&self) -> Result<EventService, ServiceError> {
        self.event("learner_wakeup", MAX_PUBLISHERS, 2)
    }

    /// Wake-up events for the actors: the learner notifies after the weights that a waiting
    /// actor waits for (a lockstep acknowledgement, an on-policy iteration's weights), so it
    /// sleeps until they are there instead of looking again and again.
    pub fn actor_wakeup(&self) -> Result<EventService, ServiceError> {
        self.event("actor_wakeup", 4, MAX_ACTORS + 2)
    }

    fn event(&self, service: &str, max_notifiers: usize, max_listeners: usize) -> Result<EventService, ServiceError> {
        let name = self.name(service)?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(max_notifiers)
            .max_listeners(max_listeners)
            .max_nodes(MAX_NODES)
            .open_or_create_with_attributes(&verifier())
            .map_err(|e| {
                let service = name.to_string();
                match e {
                    iceoryx2::service::builder::event::EventOpenOrCreateError::EventOpenError(
                        EventOpenError::IncompatibleAttributes,
                    ) => ServiceError::ProtocolMismatch { service },
                    other => ServiceError::Open { service, cause: format!("{other:?}") },
                }
            })
    }
}

/// A publisher of `[f32]` slices of at most `max_len` floats that blocks while the receiver's
/// queue is full, for at most [`SEND_RETRY_WINDOW`] per `send` (then `send` fails and the
/// caller keeps its data and retries).
pub fn blocking_slice_publisher<H: std::fmt::Debug + ZeroCopySend + Default>(
    service: &SliceService<H>,
    max_len: usize,
) -> Result<SlicePublisher<H>, ServiceError> {
    backpressured_slice_publisher(service, max_len, give_up_after_window)
}

/// Like [`blocking_slice_publisher`], but a `send` to a full queue fails at once (the caller
/// keeps its data): for a forwarder that must not stall its other inputs while one waits.
pub fn forwarding_slice_publisher<H: std::fmt::Debug + ZeroCopySend + Default>(
    service: &SliceService<H>,
    max_len: usize,
) -> Result<SlicePublisher<H>, ServiceError> {
    backpressured_slice_publisher(service, max_len, give_up_at_once)
}

fn backpressured_slice_publisher<H: std::fmt::Debug + ZeroCopySend + Default>(
    service: &SliceService<H>,
    max_len: usize,
    handler: fn(&BackpressureInfo) -> BackpressureAction,
) -> Result<SlicePublisher<H>, ServiceError> {
    service
        .publisher_builder()
        .initial_max_slice_len(max_len)
        .max_loaned_samples(PUBLISHER_LOANS)
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .set_backpressure_handler(handler)
        .create()
        .map_err(|e| port_error(service.name(), "publisher", e))
}

/// A publisher of `[f32]` slices of at most `max_len` floats that never blocks (latest-value
/// services: weights, eval requests and results).
pub fn latest_slice_publisher<H: std::fmt::Debug + ZeroCopySend + Default>(
    service: &SliceService<H>,
    max_len: usize,
) -> Result<SlicePublisher<H>, ServiceError> {
    service
        .publisher_builder()
        .initial_max_slice_len(max_len)
        .max_loaned_samples(PUBLISHER_LOANS)
        .create()
        .map_err(|e| port_error(service.name(), "publisher", e))
}

/// A subscriber of any slice service.
pub fn slice_subscriber<H: std::fmt::Debug + ZeroCopySend + Default>(
    service: &SliceService<H>,
) -> Result<SliceSubscriber<H>, ServiceError> {
    service.subscriber_builder().create().map_err(|e| port_error(service.name(), "subscriber", e))
}

/// The episode-summary publisher: blocking like the transitions.
pub fn episode_publisher(service: &EpisodeService) -> Result<Publisher<Ipc, EpisodeSummary, ()>, ServiceError> {
    backpressured_episode_publisher(service, give_up_after_window)
}

/// The episode-summary publisher of a forwarder: a `send` to a full queue fails at once.
pub fn forwarding_episode_publisher(service: &EpisodeService) -> Result<Publisher<Ipc, EpisodeSummary, ()>, ServiceError> {
    backpressured_episode_publisher(service, give_up_at_once)
}

fn backpressured_episode_publisher(service: &EpisodeService, handler: fn(&BackpressureInfo) -> BackpressureAction) -> Result<Publisher<Ipc, EpisodeSummary, ()>, ServiceError> {
    service
        .publisher_builder()
        .max_loaned_samples(PUBLISHER_LOANS)
        .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
        .set_backpressure_handler(handler)
        .create()
        .map_err(|e| port_error(service.name(), "publisher", e))
}

fn give_up_at_once(_: &BackpressureInfo) -> BackpressureAction {
    BackpressureAction::DiscardDataAndFail
}

fn give_up_after_window(info: &BackpressureInfo) -> BackpressureAction {
    if info.elapsed_time < SEND_RETRY_WINDOW {
        BackpressureAction::Retry
    } else {
        BackpressureAction::DiscardDataAndFail
    }
}

/// The service attribute that carries [`PROTOCOL_VERSION`] (as decimal text).
pub const PROTOCOL_VERSION_KEY: &str = "cocrit.protocol_version";

fn verifier() -> AttributeVerifier {
    let key = AttributeKey::new(PROTOCOL_VERSION_KEY.as_bytes()).expect("a valid attribute key");
    let value = AttributeValue::new(PROTOCOL_VERSION.to_string().as_bytes()).expect("a valid attribute value");
    AttributeVerifier::new().require(&key, &value).expect("one attribute fits")
}

fn pubsub_error(name: &ServiceName, e: iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError) -> ServiceError {
    use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError as E;
    let service = name.to_string();
    match e {
        E::PublishSubscribeOpenError(PublishSubscribeOpenError::IncompatibleAttributes)
        | E::PublishSubscribeOpenError(PublishSubscribeOpenError::IncompatibleTypes) => ServiceError::ProtocolMismatch { service },
        other => ServiceError::Open { service, cause: format!("{other:?}") },
    }
}

fn port_error(name: &ServiceName, port: &'static str, e: impl std::fmt::Debug) -> ServiceError {
    ServiceError::Port { service: name.to_string(), port, cause: format!("{e:?}") }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::TransitionRow;

    fn namespace(test: &str) -> RunNamespace {
        RunNamespace::named(&format!("unit-{test}-{}", std::process::id()))
    }

    fn send_rows(tx: &SlicePublisher<TransitionHeader>, header: TransitionHeader, rows: &[f32]) -> Result<usize, iceoryx2::port::SendError> {
        let mut sample = tx.loan_slice_uninit(rows.len()).unwrap();
        *sample.user_header_mut() = header;
        sample.write_from_slice(rows).send()
    }

    #[test]
    fn transition_batches_round_trip_through_shared_memory_and_block_when_full() {
        let ns = namespace("transitions");
        let learner = RunServices::new(ns.clone(), "learner").unwrap();
        let actor = RunServices::new(ns, "actor-0").unwrap();
        let rx = slice_subscriber(&learner.transitions().unwrap()).unwrap();
        let (o, a) = (3, 1);
        let width = TransitionRow::width(o, a);
        let tx = blocking_slice_publisher(&actor.transitions().unwrap(), 2 * width).unwrap();

        // The subscriber attaches to the connection at its first receive; before that a full
        // queue reads as "no receiver" and the send returns Ok(0) (the actor retries those too).
        assert!(rx.receive().unwrap().is_none());
        let header = |k: u64| TransitionHeader { policy_version: k, learner_epoch: 4, actor_id: 7, rows: 2, obs_dim: 3, act_dim: 1, sequence: 0 };
        // Distinct values everywhere but the steps column (1: 1-step rows).
        let rows = |k: u64| (0..2 * width).map(|i| if i % width == width - 1 { 1.0 } else { (k * 100 + i as u64) as f32 }).collect::<Vec<f32>>();
        for k in 0..TRANSITION_QUEUE_DEPTH as u64 {
            assert_eq!(send_rows(&tx, header(k), &rows(k)).unwrap(), 1);
        }
        // The queue is full: the next send waits for the window and fails, dropping nothing.
        let t0 = std::time::Instant::now();
        let full = send_rows(&tx, header(99), &rows(99));
        assert!(matches!(full, Err(iceoryx2::port::SendError::UnableToDeliver)), "{full:?}");
        assert!(t0.elapsed() >= SEND_RETRY_WINDOW);
        for k in 0..TRANSITION_QUEUE_DEPTH as u64 {
            let sample = rx.receive().unwrap().expect("a queued batch");
            assert_eq!(*sample.user_header(), header(k));
            assert_eq!(sample.payload(), rows(k).as_slice());
            assert_eq!(sample.user_header().validate(sample.payload(), o, a), Ok(2));
        }
        assert!(rx.receive().unwrap().is_none(), "the refused batch was not delivered");
    }

    #[test]
    fn segments_round_trip_through_shared_memory_one_queued_per_actor() {
        use crate::messages::SegmentStep;
        let ns = namespace("segments");
        let learner = RunServices::new(ns.clone(), "learner").unwrap();
        let actor = RunServices::new(ns, "actor-0").unwrap();
        let rx = slice_subscriber(&learner.segments().unwrap()).unwrap();
        let (o, a, steps) = (2, 1, 3);
        let width = SegmentStep::width(o, a);
        let tx = blocking_slice_publisher(&actor.segments().unwrap(), steps * width).unwrap();
        assert!(rx.receive().unwrap().is_none());
        let header = |k: u64| SegmentHeader { policy_version: k, learner_epoch: 1, actor_id: 3, steps: steps as u32, obs_dim: o as u32, act_dim: a as u32, sequence: k as u32, waited_us: 10 * k };
        // Flags 0 (mid-episode steps), every other value distinct.
        let rows = |k: u64| (0..steps * width).map(|i| if matches!(i % width, 4 | 5) { 0.0 } else { (k * 100 + i as u64) as f32 }).collect::<Vec<f32>>();
        let send = |k: u64| {
            let mut sample = tx.loan_slice_uninit(steps * width).unwrap();
            *sample.user_header_mut() = header(k);
            sample.write_from_slice(&rows(k)).send()
        };
        assert_eq!(send(1).unwrap(), 1);
        // One segment queued: the second waits for the window and is refused, not dropped.
        let full = send(2);
        assert!(matches!(full, Err(iceoryx2::port::SendError::UnableToDeliver)), "{full:?}");
        let sample = rx.receive().unwrap().expect("the queued segment");
        assert_eq!((*sample.user_header(), sample.payload()), (header(1), rows(1).as_slice()));
        assert_eq!(sample.user_header().validate(sample.payload(), o, a, steps), Ok(steps));
        drop(sample);
        assert_eq!(send(2).unwrap(), 1, "room again once the learner took it");
        assert_eq!(rx.receive().unwrap().unwrap().user_header().policy_version, 2);
    }

    #[test]
    fn weights_keep_only_the_latest_value_for_late_subscribers() {
        let ns = namespace("weights");
        let learner = RunServices::new(ns.clone(), "learner").unwrap();
        let actor = RunServices::new(ns, "actor-0").unwrap();
        let tx = latest_slice_publisher(&learner.weights().unwrap(), 4).unwrap();
        for version in 1..=3u64 {
            let mut s = tx.loan_slice_uninit(4).unwrap();
            *s.user_header_mut() = WeightsHeader { version, layout_hash: 5, learner_epoch: 1, param_count: 4, ..Default::default() };
            s.write_from_slice(&[version as f32; 4]).send().unwrap();
        }
        let rx = slice_subscriber(&actor.weights().unwrap()).unwrap();
        use iceoryx2::port::update_connections::UpdateConnections;
        tx.update_connections().unwrap();
        let sample = rx.receive().unwrap().expect("history delivers the latest weights");
        assert_eq!(sample.user_header().version, 3);
        assert_eq!(sample.payload(), &[3.0; 4]);
        drop(sample);
        assert!(rx.receive().unwrap().is_none());
    }

    #[test]
    fn a_service_of_another_protocol_version_is_refused_with_a_clear_message() {
        let ns = namespace("version");
        let foreign = RunServices::new(ns.clone(), "foreign").unwrap();
        let key = AttributeKey::new(PROTOCOL_VERSION_KEY.as_bytes()).unwrap();
        let value = AttributeValue::new(b"0").unwrap();
        let name = ServiceName::new(&ns.service("episodes")).unwrap();
        let _old = foreign
            .node
            .service_builder(&name)
            .publish_subscribe::<EpisodeSummary>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(2)
            .max_nodes(MAX_NODES)
            .history_size(0)
            .subscriber_max_buffer_size(EPISODE_QUEUE_DEPTH)
            .subscriber_max_borrowed_samples(1)
            .enable_safe_overflow(false)
            .create_with_attributes(&AttributeSpecifier::new().define(&key, &value).unwrap())
            .unwrap();
        let ours = RunServices::new(ns, "learner").unwrap();
        let Err(err) = ours.episodes() else { panic!("a foreign protocol version must be refused") };
        assert!(matches!(err, ServiceError::ProtocolMismatch { .. }), "{err:?}");
        let text = err.to_string();
        assert!(text.contains(&format!("protocol version {PROTOCOL_VERSION}")) && text.contains("episodes"), "{text}");
    }

    #[test]
    fn cleaning_dead_nodes_of_a_fresh_namespace_removes_nothing() {
        assert!(clean_dead_nodes(&namespace("clean")).unwrap().is_empty());
    }
}
