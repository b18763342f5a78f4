"""The actor network's forward pass in numpy from the flat weights the learner broadcasts:
Linear(obs, h) ReLU, Linear(h, h) Tanh, Linear(h, act) Tanh, each layer's weight row-major
`[out][in]` then its bias (`protocol/src/layout.rs`). A test pins it to the Rust forward."""

import numpy as np

from . import protocol


class WeightsRejected(ValueError):
    """Weights that do not fit this policy (layout, count or a non-finite value)."""


class Policy:
    """A deterministic policy mu(s) with the version and learner epoch of its weights."""

    def __init__(self, obs_dim, hidden, act_dim):
        self.sizes = (obs_dim, hidden, act_dim)
        self.layout_hash = protocol.actor_layout_hash(obs_dim, hidden, act_dim)
        self.param_count = protocol.actor_param_count(obs_dim, hidden, act_dim)
        self.version = 0
        self.epoch = 0
        self.load_params(np.zeros(self.param_count, np.float32))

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
        for n_in, n_out in ((obs_dim, hidden), (hidden, hidden), (hidden, act_dim)):
            weight = params[offset : offset + n_in * n_out].reshape(n_out, n_in)
            offset += n_in * n_out
            bias = params[offset : offset + n_out]
            offset += n_out
            layers.append((weight, bias))
        self.layers = layers

    def act(self, obs):
        """mu(obs) as float32, each component in [-1, 1]."""
        (w1, b1), (w2, b2), (w3, b3) = self.layers
        h = np.maximum(w1 @ obs + b1, 0.0)
        h = np.tanh(w2 @ h + b2)
        return np.tanh(w3 @ h + b3).astype(np.float32, copy=False)
