"""The Python half of the protocol conformance test: every value the Rust side computed
(`tests/tests/python_actor.rs` writes them to the JSON file named by COCRIT_CONFORMANCE) must
come out the same here: header bytes, type names, service shapes, layout hashes, seeds, the
run namespace and the policy's forward pass; and a service of another protocol version is
refused here as it is in Rust."""

import ctypes
import json
import os
import unittest

import numpy as np

import iceoryx2 as iox2

from cocrit_pyactor import protocol, seeds
from cocrit_pyactor.policy import Policy


def fixture():
    path = os.environ.get("COCRIT_CONFORMANCE")
    if not path:
        raise unittest.SkipTest("run from tests/tests/python_actor.rs, which writes the Rust side's values")
    with open(path) as f:
        return json.load(f)


class Conformance(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.rust = fixture()

    def test_constants(self):
        self.assertEqual(protocol.PROTOCOL_VERSION, self.rust["protocol_version"])
        self.assertEqual(protocol.VERSION_KEY, self.rust["version_key"])
        self.assertEqual(protocol.MAX_NODES, self.rust["max_nodes"])
        ours = {"transitions": protocol.TRANSITIONS, "episodes": protocol.EPISODES, "weights": protocol.WEIGHTS, "eval_requests": protocol.EVAL_REQUESTS, "eval_results": protocol.EVAL_RESULTS}
        for name, shape in self.rust["shapes"].items():
            self.assertEqual(list(ours[name]), shape, name)

    def test_headers_have_the_same_bytes_and_type_names(self):
        for name, (hex_bytes, fields) in self.rust["headers"].items():
            cls = getattr(protocol, name)
            self.assertEqual(cls.type_name(), f"cocrit::{name}")
            value = cls(**{k: v for k, v in fields.items()})
            if name == "EvalRequestHeader":
                w = self.rust["headers"]["WeightsHeader"][1]
                value.weights = protocol.WeightsHeader(**w)
            self.assertEqual(bytes(value).hex(), hex_bytes, name)
            self.assertEqual(ctypes.sizeof(cls), len(hex_bytes) // 2, name)

    def test_layout_hashes_and_parameter_counts(self):
        for layout in self.rust["layouts"]:
            sizes, head = layout["sizes"], layout["head"]
            self.assertEqual(str(protocol.actor_layout_hash(*sizes, head)), layout["hash"], (sizes, head))
            self.assertEqual(protocol.actor_param_count(*sizes, head), layout["param_count"], (sizes, head))

    def test_the_on_policy_algorithms_are_refused_with_the_allowed_ones_named(self):
        for algo in ("a2c", "ppo"):
            with self.assertRaises(ValueError) as refused:
                protocol.policy_head(algo)
            self.assertIn(f"run.algo = {algo}", str(refused.exception))
            self.assertIn("Rust actor", str(refused.exception))
        self.assertEqual(protocol.policy_head("sac"), protocol.SQUASHED_GAUSSIAN)
        self.assertEqual(protocol.policy_head("ddpg-cos"), protocol.DETERMINISTIC)

    def test_the_policy_forward_matches_the_rust_forward_for_both_heads(self):
        for p in self.rust["policies"]:
            policy = Policy(*p["sizes"], p["head"])
            policy.load_params(np.array(p["params"], np.float32))
            for obs, expected in zip(p["observations"], p["actions"]):
                np.testing.assert_allclose(policy.act(np.array(obs, np.float32)), np.array(expected, np.float32), atol=2e-6, err_msg=p["head"])

    def test_a_squashed_gaussian_samples_around_its_mean_with_its_clamped_std(self):
        # obs 1, hidden 1, act 1: mean 2 tanh(relu(x)), log std -1 (or 5, clamped to -3).
        for log_std, log_std_range, expected_std in ((-1.0, (-20.0, 2.0), np.exp(-1.0)), (5.0, (-20.0, -3.0), np.exp(-3.0))):
            policy = Policy(1, 1, 1, protocol.SQUASHED_GAUSSIAN, log_std_range)
            policy.load_params(np.array([1.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, log_std], np.float32))
            mean = 2.0 * np.tanh(0.5)
            np.testing.assert_allclose(policy.act(np.array([0.5], np.float32)), [np.tanh(mean)], atol=1e-6)
            rng = np.random.default_rng(3)
            pre = np.arctanh(np.array([policy.sample(np.array([0.5], np.float32), rng)[0] for _ in range(4000)], np.float64))
            self.assertLess(abs(pre.mean() - mean), 5 * expected_std / np.sqrt(4000))
            self.assertLess(abs(pre.std() / expected_std - 1.0), 0.05)

    def test_seed_streams(self):
        for case in self.rust["seeds"]:
            run, actor, inc, ep = int(case["args"][0]), case["args"][1], case["args"][2], int(case["args"][3])
            self.assertEqual(str(seeds.actor_rng_seed(run, actor, inc)), case["actor"])
            self.assertEqual(str(seeds.training_episode_seed(run, actor, inc, ep)), case["training"])
            self.assertEqual(str(seeds.evaluation_episode_seed(run, ep)), case["evaluation"])

    def test_the_run_namespace(self):
        ns = self.rust["namespace"]
        self.assertEqual(protocol.namespace_for_run_dir(ns["run_dir"]), ns["name"])

    def test_a_service_of_another_protocol_version_is_refused_with_a_clear_message(self):
        namespace = "cocrit/" + os.environ.get("COCRIT_TEST_NAMESPACE", f"py-version-{os.getpid()}")
        foreign = protocol.RunServices(namespace, "foreign")
        key, old = iox2.AttributeKey.new(protocol.VERSION_KEY), iox2.AttributeValue.new("0")
        shape = protocol.EPISODES
        _service = (
            foreign.node.service_builder(iox2.ServiceName.new(f"{namespace}/episodes"))
            .publish_subscribe(protocol.EpisodeSummary)
            .max_publishers(shape.max_publishers)
            .max_subscribers(shape.max_subscribers)
            .max_nodes(protocol.MAX_NODES)
            .history_size(shape.history)
            .subscriber_max_buffer_size(shape.subscriber_buffer)
            .subscriber_max_borrowed_samples(shape.subscriber_borrowed)
            .enable_safe_overflow(False)
            .create_with_attributes(iox2.AttributeSpecifier.new().define(key, old))
        )
        ours = protocol.RunServices(namespace, "actor-0")
        with self.assertRaises(protocol.ProtocolMismatch) as refused:
            ours.episodes()
        self.assertIn(f"protocol version {protocol.PROTOCOL_VERSION}", str(refused.exception))
        self.assertIn("episodes", str(refused.exception))


if __name__ == "__main__":
    unittest.main()
