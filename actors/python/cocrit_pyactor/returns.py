"""Episode bookkeeping shared by the actor and the evaluator, as `actors/src/returns.rs`: the
discounted returns-to-go R_t = sum_{i>=t} gamma^(i-t) r_i of an episode's rewards, and how many
steps before a cut a return-to-go still stands for the value of its state."""

import numpy as np

MISSING_TAIL_WEIGHT = 0.01


def returns_to_go(rewards, gamma):
    """R_t for every step, computed backwards in float64."""
    out = np.zeros(len(rewards))
    acc = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        acc = rewards[t] + gamma * acc
        out[t] = acc
    return out


def full_horizon(gamma):
    """The fewest steps h with gamma^h < 1 %; None when no horizon up to 1e6 steps is."""
    weight = 1.0
    for h in range(1, 1_000_001):
        weight *= gamma
        if weight < MISSING_TAIL_WEIGHT:
            return h
    return None
