"""A buggy Python process of a swing-up-sized run: publishes three malformed transition batches
of four rows (a NaN, foreign sizes, a row count that lies) into the run in argv[1], each until
the learner took it, for the learner to reject and count (tests/tests/python_actor.rs)."""

import sys
import time

import numpy as np

from cocrit_pyactor import protocol, run_config

run_dir = sys.argv[1]
gym = run_config.load(run_dir)["gym"]
obs, act = gym["obs_dim"], gym["act_dim"]
width = protocol.transition_width(obs, act)
services = protocol.RunServices(protocol.namespace_for_run_dir(run_dir), "intruder")
tx = protocol.non_blocking_publisher(services.transitions(), 5 * width)
good = dict(policy_version=0, learner_epoch=0, actor_id=99, rows=4, obs_dim=obs, act_dim=act, sequence=0)
nan = np.full(4 * width, 0.5, np.float32)
nan[width + 2] = np.nan
batches = [(good, nan), (dict(good, obs_dim=obs + 1), np.full(4 * width, 0.5, np.float32)), (dict(good, rows=5), np.full(4 * width, 0.5, np.float32))]
deadline = time.monotonic() + 60
for header, rows in batches:
    while protocol.send_floats(tx, header, rows) == 0:
        if time.monotonic() > deadline:
            sys.exit("the learner never took the malformed batches")
        time.sleep(0.001)
