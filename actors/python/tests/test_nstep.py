"""The Python N-step adder against the cases of `actors/src/nstep.rs`'s tests."""

import unittest

import numpy as np

from cocrit_pyactor import protocol
from cocrit_pyactor.nstep import NStepAdder


def episode(n, length, ending):
    """An episode of `length` steps (state t, action -t, reward t + 1) through an adder, its
    rows as (obs, action, reward, next_obs, terminated, steps)."""
    adder, rows = NStepAdder(n, 0.5), []
    for t in range(length):
        last = t + 1 == length
        ended, terminated = {"terminated": (last, last), "truncated": (last, False)}.get(ending, (False, False))
        rows += adder.push([t], [-t], t + 1.0, [t + 1.0], False, ended, terminated)
    if ending == "blew up":
        rows += adder.end_truncated()
    assert not adder.pending
    width = protocol.transition_width(1, 1)
    return [(r[0], r[1], r[2], r[3], bool(r[4]), int(r[6])) for r in rows if len(r) == width]


class NStepTest(unittest.TestCase):
    def test_a_terminal_state_ends_every_pending_row_there(self):
        self.assertEqual(episode(3, 4, "terminated"), [(0, 0, 2.75, 3, False, 3), (1, -1, 4.5, 4, True, 3), (2, -2, 5, 4, True, 2), (3, -3, 4, 4, True, 1)])

    def test_a_time_limit_or_a_blow_up_ends_them_bootstrapped(self):
        for ending in ("truncated", "blew up"):
            self.assertEqual(episode(3, 4, ending)[1:], [(1, -1, 4.5, 4, False, 3), (2, -2, 5, 4, False, 2), (3, -3, 4, 4, False, 1)], ending)
        self.assertEqual(episode(5, 2, "truncated"), [(0, 0, 2, 2, False, 2), (1, -1, 2, 2, False, 1)])

    def test_n_one_gives_the_one_step_rows(self):
        self.assertEqual(episode(1, 3, "terminated"), [(0, 0, 1, 1, False, 1), (1, -1, 2, 2, False, 1), (2, -2, 3, 3, True, 1)])
        row = NStepAdder(1, 0.9).push(np.zeros(3), np.ones(2), 0.5, np.ones(3), True, False, False)[0]
        self.assertEqual(len(row), protocol.transition_width(3, 2))
        self.assertEqual(list(row[-3:]), [0.0, 1.0, 1.0], "terminated, from_warmup, steps")


if __name__ == "__main__":
    unittest.main()
