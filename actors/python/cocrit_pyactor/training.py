"""The Python training actor: the loop of `actors/src/training.rs` around a Gymnasium env.

Until the first weights arrive it acts uniformly at random (the warm-up); then mu(s) plus
exploration noise (SAC: a sample of its squashed Gaussian). Transitions (D4PG: N-step rows, by
the adder of `nstep`) go to the learner in batches of `actor.batch_rows` rows, an
episode's summary (with the maximum discounted return-to-go, for Q_max) before the batch
holding its last step. A full learner queue makes a send reach nobody: the actor keeps the
batch and retries, so nothing is dropped. In a lockstep run it waits after each batch for
the learner's acknowledgement. A step whose observation or reward is not finite is a blow-up:
dropped, and the episode ends as truncated.
"""

import logging
import time

import numpy as np

from . import gym_env, protocol, run_config, seeds
from .noise import Noise
from .nstep import NStepAdder
from .policy import Policy, WeightsRejected
from .returns import returns_to_go

log = logging.getLogger("cocrit.actor")

RETRY_SLEEP = 0.001
ACK_POLL = 0.0001


class WeightsInbox:
    """What the actor took from the weights service (`WeightsInbox` of training.rs)."""

    def __init__(self):
        self.have_weights = False
        self.newest_epoch = 0
        self.acked_sequence = 0
        self.loaded = 0
        self.rejected = 0

    def receive(self, subscriber, policy):
        while True:
            sample = subscriber.receive()
            if sample is None:
                return
            header = sample.user_header().contents
            epoch, version, acked = header.learner_epoch, header.version, header.acked_sequence
            if epoch < self.newest_epoch:
                self.rejected += 1
            elif version == 0:
                self.have_weights = self.have_weights and epoch == self.newest_epoch
                self.newest_epoch, self.acked_sequence = epoch, acked
            else:
                try:
                    policy.load(header, protocol.floats_of(sample))
                    self.have_weights = True
                    self.newest_epoch, self.acked_sequence = epoch, acked
                    self.loaded += 1
                except WeightsRejected as e:
                    self.rejected += 1
                    log.warning("rejected weights: %s", e)
            sample.delete()


def run(config, namespace, actor_id, incarnation):
    gym, actor_cfg = config["gym"], config["actor"]
    env = gym_env.make(gym["id"], gym.get("module"))
    if (env.obs_dim, env.act_dim) != (gym["obs_dim"], gym["act_dim"]):
        raise SystemExit(f"{gym['id']} now has obs/action sizes {env.obs_dim}/{env.act_dim}, the run was made for {gym['obs_dim']}/{gym['act_dim']}")
    obs_dim, act_dim = env.obs_dim, env.act_dim
    run_seed, gamma, lockstep = config["run"]["seed"], config["learner"]["gamma"], config["run"]["lockstep"]
    rows_per_batch = actor_cfg["batch_rows"]
    width = protocol.transition_width(obs_dim, act_dim)

    services = protocol.RunServices(namespace, f"actor-{actor_id}")
    tx = protocol.non_blocking_publisher(services.transitions(), rows_per_batch * width)
    episode_tx = services.episodes().publisher_builder().max_loaned_samples(protocol.PUBLISHER_LOANS).backpressure_strategy(protocol.iox2.BackpressureStrategy.DiscardData).create()
    weights_rx = services.weights().subscriber_builder().create()
    notifier = services.learner_wakeup_notifier()

    rng = np.random.default_rng(seeds.actor_rng_seed(run_seed, actor_id, incarnation))
    noise = Noise(actor_cfg, act_dim)
    policy = Policy.for_run(config, obs_dim, act_dim)
    inbox = WeightsInbox()
    # The rows span `[acting]`'s N steps (D4PG's N; 1 for every other algorithm).
    adder = NStepAdder(run_config.acting(config)["n_step"], gamma)
    rows_out = []
    batch_version, batch_epoch = None, 0
    rewards, episode_from_warmup = [], False
    episode, sequence, env_steps = 0, 0, 0
    obs = env.reset(seeds.training_episode_seed(run_seed, actor_id, incarnation, episode))
    log.info("python actor %d started on %s (obs %d, act %d, lockstep %s)", actor_id, gym["id"], obs_dim, act_dim, lockstep)

    def deliver(send):
        """Retries `send` (returns subscribers reached) until it reached the learner; False
        if termination was requested first."""
        while not services.termination_requested():
            if send() > 0:
                notifier.notify()
                return True
            time.sleep(RETRY_SLEEP)
        return False

    while True:
        inbox.receive(weights_rx, policy)
        acting = inbox.have_weights and not actor_cfg["random_actions"]
        if acting:
            # SAC explores by its own distribution; `[actor]`'s noise does not apply.
            action = policy.sample(obs, rng) if policy.head == protocol.SQUASHED_GAUSSIAN else noise.perturb(policy.act(obs), rng)
        else:
            action = rng.uniform(-1.0, 1.0, act_dim).astype(np.float32)
        from_warmup = not inbox.have_weights
        episode_from_warmup |= from_warmup
        next_obs, reward, terminated, truncated, blew_up = env.step(action)
        env_steps += 1
        version = policy.version if acting else 0
        if blew_up:
            rows_out.extend(adder.end_truncated())
        else:
            rows_out.extend(adder.push(obs, action, reward, next_obs, from_warmup, terminated or truncated, terminated))
            rewards.append(reward)
            if batch_version is None or version < batch_version:
                batch_version, batch_epoch = version, (policy.epoch if inbox.have_weights else 0)
        obs = next_obs

        if terminated or truncated or blew_up:
            summary = protocol.EpisodeSummary(
                episode_return=float(np.sum(np.asarray(rewards, np.float64))),
                max_discounted_return=float(returns_to_go(rewards, gamma).max()) if rewards else float("-inf"),
                policy_version=version,
                actor_id=actor_id,
                length=len(rewards),
                terminated=int(terminated and not blew_up),
                truncated=int(truncated or blew_up),
                blew_up=int(blew_up),
                from_warmup=int(episode_from_warmup),
            )
            if not deliver(lambda: episode_tx.send_copy(summary)):
                break
            rewards, episode_from_warmup = [], False
            episode += 1
            obs = env.reset(seeds.training_episode_seed(run_seed, actor_id, incarnation, episode))
            noise.reset()

        # An episode's end may complete several N-step rows at once: as many batches as are full.
        stopped = False
        while len(rows_out) >= rows_per_batch and not stopped:
            sequence += 1
            header = dict(policy_version=batch_version, learner_epoch=batch_epoch, actor_id=actor_id, rows=rows_per_batch, obs_dim=obs_dim, act_dim=act_dim, sequence=sequence)
            flat = np.concatenate(rows_out[:rows_per_batch])
            del rows_out[:rows_per_batch]
            batch_version = None
            stopped = not deliver(lambda: protocol.send_floats(tx, header, flat)) or (lockstep and not wait_for_ack(inbox, sequence, weights_rx, policy, services))
        if stopped:
            break

        if env_steps % 64 == 0 and services.termination_requested():
            break
    log.info("python actor %d stopping after %d env steps, %d episodes, %d batches, %d weights loaded, %d rejected", actor_id, env_steps, episode, sequence, inbox.loaded, inbox.rejected)


def wait_for_ack(inbox, sequence, weights_rx, policy, services):
    while True:
        inbox.receive(weights_rx, policy)
        if inbox.acked_sequence >= sequence:
            return True
        if services.termination_requested():
            return False
        time.sleep(ACK_POLL)
