"""The cocrit protocol from Python: the message layouts, service settings, names and hashes
that `protocol/` defines in Rust, so that a Python process joins a run as a Rust one would.

Every constant here mirrors one of `protocol/src/` (messages.rs, services.rs, namespace.rs,
layout.rs, lib.rs); the conformance test (`tests/tests/python_actor.rs` with
`actors/python/tests/test_conformance.py`) checks them against the Rust values.
"""

import ctypes
import os
from typing import NamedTuple

import numpy as np

import iceoryx2 as iox2

PROTOCOL_VERSION = 8
VERSION_KEY = "cocrit.protocol_version"
MAX_ACTORS = 32
MAX_PUBLISHERS = MAX_ACTORS + 2
MAX_NODES = 2 * MAX_ACTORS + 8
PUBLISHER_LOANS = 1


class QueueShape(NamedTuple):
    """How a publish-subscribe service queues samples (`QueueShape` of services.rs)."""

    max_publishers: int
    max_subscribers: int
    history: int
    subscriber_buffer: int
    subscriber_borrowed: int


TRANSITIONS = QueueShape(MAX_PUBLISHERS, 2, 0, 2, 1)
EPISODES = QueueShape(MAX_PUBLISHERS, 2, 0, 16, 1)
WEIGHTS = QueueShape(2, MAX_PUBLISHERS, 1, 1, 1)
EVAL_REQUESTS = QueueShape(2, 4, 4, 4, 1)
EVAL_RESULTS = QueueShape(4, 2, 0, 4, 1)


def _named(name):
    """Gives a ctypes structure the iceoryx2 type name its Rust twin travels under."""

    def decorate(cls):
        cls.type_name = staticmethod(lambda: name)
        return cls

    return decorate


@_named("cocrit::TransitionHeader")
class TransitionHeader(ctypes.Structure):
    _fields_ = [
        ("policy_version", ctypes.c_uint64),
        ("learner_epoch", ctypes.c_uint32),
        ("actor_id", ctypes.c_uint32),
        ("rows", ctypes.c_uint32),
        ("obs_dim", ctypes.c_uint32),
        ("act_dim", ctypes.c_uint32),
        ("sequence", ctypes.c_uint32),
    ]


@_named("cocrit::EpisodeSummary")
class EpisodeSummary(ctypes.Structure):
    _fields_ = [
        ("episode_return", ctypes.c_double),
        ("max_discounted_return", ctypes.c_double),
        ("policy_version", ctypes.c_uint64),
        ("actor_id", ctypes.c_uint32),
        ("length", ctypes.c_uint32),
        ("terminated", ctypes.c_uint8),
        ("truncated", ctypes.c_uint8),
        ("blew_up", ctypes.c_uint8),
        ("from_warmup", ctypes.c_uint8),
        ("_reserved", ctypes.c_uint8 * 4),
    ]


@_named("cocrit::WeightsHeader")
class WeightsHeader(ctypes.Structure):
    _fields_ = [
        ("version", ctypes.c_uint64),
        ("layout_hash", ctypes.c_uint64),
        ("learner_epoch", ctypes.c_uint32),
        ("param_count", ctypes.c_uint32),
        ("acked_sequence", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
    ]


@_named("cocrit::EvalRequestHeader")
class EvalRequestHeader(ctypes.Structure):
    _fields_ = [
        ("request_id", ctypes.c_uint64),
        ("env_steps", ctypes.c_uint64),
        ("updates", ctypes.c_uint64),
        ("weights", WeightsHeader),
        ("episodes", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
    ]


@_named("cocrit::EvalResultHeader")
class EvalResultHeader(ctypes.Structure):
    _fields_ = [
        ("request_id", ctypes.c_uint64),
        ("env_steps", ctypes.c_uint64),
        ("updates", ctypes.c_uint64),
        ("mean_return", ctypes.c_double),
        ("std_return", ctypes.c_double),
        ("mean_length", ctypes.c_double),
        ("learner_epoch", ctypes.c_uint32),
        ("episodes", ctypes.c_uint32),
        ("probe_rows", ctypes.c_uint32),
        ("_reserved", ctypes.c_uint32),
    ]


def transition_width(obs_dim, act_dim):
    """Floats per transition row: obs, action, reward, next obs, terminated, from_warmup, and the
    env steps the row spans (1; N for an N-step row)."""
    return 2 * obs_dim + act_dim + 4


def probe_width(obs_dim, act_dim):
    """Floats per probe row of an evaluation result: obs, action, return-to-go."""
    return obs_dim + act_dim + 1


def max_eval_payload(episodes, max_episode_steps, obs_dim, act_dim):
    """The longest evaluation result: each episode's return and length, a probe row a step."""
    return episodes * (2 + max_episode_steps * probe_width(obs_dim, act_dim))


def fnv1a64(data):
    """FNV-1a, 64 bit: the stable hash of names and layouts both sides compute."""
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def namespace_for_run_dir(run_dir):
    """The service-name prefix of the run living in `run_dir` (which must exist)."""
    canonical = os.path.realpath(run_dir)
    if not os.path.isdir(canonical):
        raise FileNotFoundError(f"run dir {run_dir} does not exist")
    name = os.path.basename(canonical)
    base = "".join(c if (c.isascii() and c.isalnum()) or c in "-_" else "_" for c in name)[:24]
    return f"cocrit/{base}-{fnv1a64(os.fsencode(canonical)) & 0xFFFFFFFF:08x}"


DETERMINISTIC = "deterministic"
SQUASHED_GAUSSIAN = "squashed-gaussian"


ON_POLICY = ("a2c", "ppo")


def policy_head(algo):
    """What the actor network of `run.algo` outputs: SAC's is a squashed Gaussian (mean, then
    log std per action dimension); every other off-policy algorithm's the action through a
    tanh. The on-policy algorithms' segments are the Rust actor's only: refused here."""
    if algo in ON_POLICY:
        raise ValueError(f"run.algo = {algo}: the Python actor runs the off-policy algorithms only "
                         "(ddpg, ddpg-c, ddpg-os, ddpg-cos, td3, sac, d4pg); a2c and ppo need the Rust actor (a registered env, no [gym])")
    return SQUASHED_GAUSSIAN if algo == "sac" else DETERMINISTIC


def actor_outputs(act_dim, head=DETERMINISTIC):
    return 2 * act_dim if head == SQUASHED_GAUSSIAN else act_dim


def actor_layout_hash(obs_dim, hidden, act_dim, head=DETERMINISTIC):
    """The hash of the actor MLP's layout that every weights header carries."""
    if head == SQUASHED_GAUSSIAN:
        text = f"actor-mlp/v1/relu,tanh,identity/{obs_dim}x{hidden}x{hidden}x{2 * act_dim}/squashed-gaussian-mean-then-log-std/weight-row-major-out-in,bias"
    else:
        text = f"actor-mlp/v1/relu,tanh,tanh/{obs_dim}x{hidden}x{hidden}x{act_dim}/weight-row-major-out-in,bias"
    return fnv1a64(text.encode())


def actor_param_count(obs_dim, hidden, act_dim, head=DETERMINISTIC):
    outputs = actor_outputs(act_dim, head)
    return obs_dim * hidden + hidden + hidden * hidden + hidden + hidden * outputs + outputs


def floats_of(sample):
    """The `[f32]` payload of a received sample as a numpy view (valid while the sample is)."""
    count = sample.header.number_of_elements
    return np.ctypeslib.as_array((ctypes.c_float * count).from_address(sample.payload_ptr)) if count else np.zeros(0, np.float32)


def send_floats(publisher, header_fields, values):
    """Loans a slice of `len(values)` floats, fills header and payload, sends it; returns the
    number of subscribers it reached."""
    sample = publisher.loan_slice_uninit(len(values))
    header = sample.user_header().contents
    for name, value in header_fields.items():
        setattr(header, name, value)
    np.ctypeslib.as_array((ctypes.c_float * len(values)).from_address(sample.payload_ptr))[:] = values
    return sample.assume_init().send()


class ProtocolMismatch(RuntimeError):
    """A service of the run speaks another protocol version than this process."""


class RunServices:
    """This process's iceoryx2 node in a run and the run's services, opened with exactly the
    settings `protocol/src/services.rs` gives them."""

    def __init__(self, namespace, role):
        self.namespace = namespace
        config = iox2.config.global_config()
        node_config = config.global_cfg.node
        # As on the Rust side: a run cleans only its own dead nodes (the supervisor does).
        node_config.cleanup_dead_nodes_on_creation = False
        node_config.cleanup_dead_nodes_on_destruction = False
        name = f"{namespace.replace('/', '-')}-{role}"
        self.node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(name))
            .config(config)
            .signal_handling_mode(iox2.SignalHandlingMode.HandleTerminationRequests)
            .create(iox2.ServiceType.Ipc)
        )
        launcher = os.environ.get("COCRIT_LAUNCHER_PID", "")
        self.parent = int(launcher) if launcher.isdigit() else os.getppid()

    def termination_requested(self):
        """True once SIGTERM/SIGINT arrived or the process that started this one died."""
        try:
            self.node.wait(iox2.Duration.from_millis(0))
        except iox2.NodeWaitFailure:
            return True
        return os.getppid() != self.parent

    def _service_name(self, service):
        return iox2.ServiceName.new(f"{self.namespace}/{service}")

    def _verifier(self):
        key = iox2.AttributeKey.new(VERSION_KEY)
        value = iox2.AttributeValue.new(str(PROTOCOL_VERSION))
        return iox2.AttributeVerifier.new().require(key, value)

    def _pubsub(self, service, payload, header, shape, overflow):
        builder = self.node.service_builder(self._service_name(service)).publish_subscribe(payload)
        if header is not None:
            builder = builder.user_header(header)
        builder = (
            builder.max_publishers(shape.max_publishers)
            .max_subscribers(shape.max_subscribers)
            .max_nodes(MAX_NODES)
            .history_size(shape.history)
            .subscriber_max_buffer_size(shape.subscriber_buffer)
            .subscriber_max_borrowed_samples(shape.subscriber_borrowed)
            .enable_safe_overflow(overflow)
        )
        try:
            return builder.open_or_create_with_attributes(self._verifier())
        except iox2.PublishSubscribeOpenOrCreateError as e:
            raise _open_error(f"{self.namespace}/{service}", e) from e

    def transitions(self):
        """Actors to learner, with backpressure (no overflow)."""
        return self._pubsub("transitions", iox2.Slice[ctypes.c_float], TransitionHeader, TRANSITIONS, False)

    def episodes(self):
        """Episode summaries, actors to learner, with backpressure."""
        return self._pubsub("episodes", EpisodeSummary, None, EPISODES, False)

    def weights(self):
        """Learner to actors, latest value only."""
        return self._pubsub("weights", iox2.Slice[ctypes.c_float], WeightsHeader, WEIGHTS, True)

    def eval_requests(self):
        return self._pubsub("eval_requests", iox2.Slice[ctypes.c_float], EvalRequestHeader, EVAL_REQUESTS, True)

    def eval_results(self):
        return self._pubsub("eval_results", iox2.Slice[ctypes.c_float], EvalResultHeader, EVAL_RESULTS, True)

    def learner_wakeup_notifier(self):
        """A notifier on the learner's wake-up event (notified after every batch and summary)."""
        name = f"{self.namespace}/learner_wakeup"
        builder = self.node.service_builder(self._service_name("learner_wakeup")).event().max_notifiers(MAX_PUBLISHERS).max_listeners(2).max_nodes(MAX_NODES)
        try:
            service = builder.open_or_create_with_attributes(self._verifier())
        except iox2.EventOpenOrCreateError as e:
            raise _open_error(name, e) from e
        return service.notifier_builder().create()


def _open_error(service, error):
    """A protocol mismatch said as such; any other failure to open with its cause."""
    if "IncompatibleAttributes" in repr(error) or "IncompatibleTypes" in repr(error):
        return ProtocolMismatch(
            f"service {service} speaks another protocol (this process speaks cocrit protocol version {PROTOCOL_VERSION}); "
            "stop the other run or update both sides from the same source"
        )
    return RuntimeError(f"cannot open service {service}: {error!r}")


def non_blocking_publisher(service, max_floats):
    """A publisher of float slices that never blocks: a full queue makes `send` reach no
    subscriber (it returns 0) and the caller keeps its data and retries. (The Rust actors
    block for a bounded time instead; the Python binding has no bounded wait.)"""
    return (
        service.publisher_builder()
        .initial_max_slice_len(max_floats)
        .max_loaned_samples(PUBLISHER_LOANS)
        .backpressure_strategy(iox2.BackpressureStrategy.DiscardData)
        .create()
    )
