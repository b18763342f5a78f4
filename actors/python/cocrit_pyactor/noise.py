"""Exploration noise added to mu(s) during training, as `actors/src/noise.rs`: Gaussian
N(0, sigma) per dimension, or Ornstein-Uhlenbeck x += -theta x + sigma N(0, 1) reset at every
episode start; the sum is clipped to [-1, 1]."""

import numpy as np


class Noise:
    def __init__(self, actor_config, act_dim):
        self.kind = actor_config["noise"]
        if self.kind not in ("gaussian", "ou"):
            raise ValueError(f"config field `actor.noise` = '{self.kind}' is not allowed; allowed: gaussian, ou")
        self.sigma = actor_config["noise_sigma"] if self.kind == "gaussian" else actor_config["ou_sigma"]
        self.theta = actor_config["ou_theta"]
        self.state = np.zeros(act_dim)

    def reset(self):
        self.state[:] = 0.0

    def perturb(self, action, rng):
        n = rng.standard_normal(action.shape[0])
        if self.kind == "gaussian":
            eta = self.sigma * n
        else:
            self.state += -self.theta * self.state + self.sigma * n
            eta = self.state
        return np.clip(action + eta, -1.0, 1.0).astype(np.float32)
