"""The actor network's forward pass in numpy from the flat weights the learner broadcasts:
Linear(obs, h) ReLU, Linear(h, h) Tanh, then the head: Linear(h, act) Tanh (deterministic), or
Linear(h, 2 act) giving a squashed Gaussian's mean and log std (SAC); each layer's weight
row-major `[out][in]` then its bias (`protocol/src/layout.rs`). A test pins both heads to the
Rust forward."""

import numpy as np

from . import protocol, run_config


class WeightsRejected(ValueError):
    """Weights that do not fit this policy (layout, count or a non-finite value)."""


class Policy:
    """A policy (deterministic mu(s), or a squashed Gaussian) with the version and learner
    epoch of its weights."""

    def __init__(self, obs_dim, hidden, act_dim, head=protocol.DETERMINISTIC, log_std_range=(-20.0, 2.0)):
        self.sizes = (obs_dim, hidden, act_dim)
        self.head = head
        self.log_std_range = log_std_range
        self.layout_hash = protocol.actor_layout_hash(obs_dim, hidden, act_dim, head)
        self.param_count = protocol.actor_param_count(obs_dim, hidden, act_dim, head)
        self.version = 0
        self.epoch = 0
        self.load_params(np.zeros(self.param_count, np.float32))

    @classmethod
    def for_run(cls, config, obs_dim, act_dim):
        """The policy of a run's config (`config.toml` as a dict): its hidden width, its
        algorithm's head and the log std clamp the launcher wrote into `[acting]`."""
        acting = run_config.acting(config)
        return cls(obs_dim, config["learner"]["hidden"], act_dim, protocol.policy_head(config["run"]["algo"]), (acting["log_std_min"], acting["log_std_max"]))

    def load(self, header, params):
        """Loads weights after checking their header (a `WeightsHeader`) against the layout."""
        if header.layout_hash != self.layout_hash:
            raise WeightsRejected(f"weights with layout hash {header.layout_hash:#x} do not fit this policy (layout hash {self.layout_hash:#x})")
        if header.param_count != self.param_count or len(params) != self.param_count:
            raise WeightsRejected(f"weights announce {header.param_count} parameters but carry {len(params)}, expected {self.param_count}")
        bad = np.flatnonzero(~np.isfinite(params))
        if bad.size:
            raise WeightsRejected(f"weights parameter {bad[0]} is not finite")
        self.load_params(params)
        self.version = header.version
        self.epoch = header.learner_epoch

    def load_params(self, params):
        """Takes a copy of the flat parameters, split into the three layers."""
        obs_dim, hidden, act_dim = self.sizes
        params = np.array(params, dtype=np.float32, copy=True)
        layers = []
        offset = 0
        outputs = protocol.actor_outputs(act_dim, self.head)
        for n_in, n_out in ((obs_dim, hidden), (hidden, hidden), (hidden, outputs)):
            weight = params[offset : offset + n_in * n_out].reshape(n_out, n_in)
            offset += n_in * n_out
            bias = params[offset : offset + n_out]
            offset += n_out
            layers.append((weight, bias))
        self.layers = layers

    def _head(self, obs):
        (w1, b1), (w2, b2), (w3, b3) = self.layers
        h = np.maximum(w1 @ obs + b1, 0.0)
        h = np.tanh(w2 @ h + b2)
        return w3 @ h + b3

    def act(self, obs):
        """The action without exploration as float32, each component in [-1, 1]: mu(obs), or
        the squashed Gaussian's tanh(mean)."""
        out = self._head(obs)
        return np.tanh(out[: self.sizes[2]]).astype(np.float32, copy=False)

    def sample(self, obs, rng):
        """An exploring action of a squashed Gaussian: tanh(mean + exp(clamped log std) eps)."""
        if self.head != protocol.SQUASHED_GAUSSIAN:
            raise ValueError("a deterministic policy explores by added noise, not by sampling")
        out = self._head(obs)
        act_dim = self.sizes[2]
        log_std = np.clip(out[act_dim:], *self.log_std_range)
        eps = rng.standard_normal(act_dim).astype(np.float32)
        return np.tanh(out[:act_dim] + np.exp(log_std) * eps).astype(np.float32, copy=False)
