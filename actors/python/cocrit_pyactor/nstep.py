"""The N-step adder of `actors/src/nstep.rs`: an episode's steps as transition rows spanning up
to N of them, (s_t, a_t, sum_{k<m} gamma^k r_{t+k}, s_{t+m}, terminated, from_warmup, m), m = N
mid-episode; at the episode's end every pending step's row at once, spanning what is left
(terminated where the episode reached a terminal state, else bootstrapped from the last stored
state). With N = 1 the rows are the 1-step transitions."""

from collections import deque

import numpy as np

from . import protocol


def transition_row(obs, action, reward, next_obs, terminated, from_warmup, steps):
    """One row of `protocol.transition_width` floats."""
    obs_dim, act_dim = len(obs), len(action)
    row = np.empty(protocol.transition_width(obs_dim, act_dim), np.float32)
    row[:obs_dim] = obs
    row[obs_dim : obs_dim + act_dim] = action
    row[obs_dim + act_dim] = reward
    row[obs_dim + act_dim + 1 : 2 * obs_dim + act_dim + 1] = next_obs
    row[-3:] = (float(terminated), float(from_warmup), float(steps))
    return row


class NStepAdder:
    def __init__(self, n, gamma):
        if n < 1:
            raise ValueError(f"an N-step adder spans at least one step, not {n}")
        self.n, self.gamma = n, np.float32(gamma)
        self.pending = deque()

    def push(self, obs, action, reward, next_obs, from_warmup, ended, terminated):
        """Adds one stored step; returns the rows it completes."""
        if self.n == 1:
            return [transition_row(obs, action, reward, next_obs, terminated, from_warmup, 1)]
        self.pending.append((np.array(obs, np.float32), np.array(action, np.float32), np.float32(reward), np.array(next_obs, np.float32), from_warmup))
        if ended:
            return self._flush(terminated)
        if len(self.pending) == self.n:
            return [self._oldest(False)]
        return []

    def end_truncated(self):
        """Ends the episode after its last stored step (a blow-up dropped the next one)."""
        return self._flush(False)

    def _flush(self, terminated):
        rows = []
        while self.pending:
            rows.append(self._oldest(terminated))
        return rows

    def _oldest(self, terminated):
        reward, discount = np.float32(0.0), np.float32(1.0)
        for step in self.pending:
            reward += discount * step[2]
            discount *= self.gamma
        obs, action, _, _, from_warmup = self.pending[0]
        row = transition_row(obs, action, reward, self.pending[-1][3], terminated, from_warmup, len(self.pending))
        self.pending.popleft()
        return row
