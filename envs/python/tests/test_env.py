"""``cocrit/*`` as single Gymnasium environments: registration, Gymnasium's env checker, the
seeding rules, info, frames, and errors from Rust arriving as Python exceptions."""

import unittest
import warnings

import gymnasium
import numpy as np
from gymnasium.utils.env_checker import check_env

import cocrit_envs
from cocrit_envs import _native

#: The checker's only warnings here: the observations are unbounded, as PyBullet's are.
UNBOUNDED_BOX_WARNINGS = ("minimum value is -infinity", "maximum value is infinity")


def ended_episode(env_id: str) -> gymnasium.Env:
    """An unwrapped env whose episode just terminated (hopper falls within ~50 zero-action steps)."""
    env = gymnasium.make(env_id).unwrapped
    env.reset(seed=0)
    for _ in range(1000):
        _, _, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        if terminated or truncated:
            return env
    raise AssertionError(f"{env_id} did not end in 1000 steps")


class Registration(unittest.TestCase):
    def test_every_rust_env_has_an_id_with_its_time_limit(self):
        self.assertEqual(sorted(cocrit_envs.ENV_IDS.values()), sorted(_native.env_names()))
        for env_id, env_name in cocrit_envs.ENV_IDS.items():
            spec = gymnasium.spec(env_id)
            self.assertEqual(spec.max_episode_steps, _native.env_spec(env_name)["max_episode_steps"])
            self.assertEqual(spec.max_episode_steps, 1000)


class EnvChecker(unittest.TestCase):
    def test_every_env_passes_check_env_without_other_warnings(self):
        for env_id in cocrit_envs.ENV_IDS:
            for render_mode in [None, "rgb_array"]:
                with self.subTest(env=env_id, render_mode=render_mode), warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    env = gymnasium.make(env_id, render_mode=render_mode, width=64, height=48)
                    check_env(env.unwrapped)
                    others = [str(w.message) for w in caught if not any(text in str(w.message) for text in UNBOUNDED_BOX_WARNINGS)]
                    self.assertEqual(others, [])

    def test_spaces_are_float32_boxes_and_actions_lie_in_minus_one_one(self):
        env = gymnasium.make("cocrit/HalfCheetah-v0")
        self.assertEqual((env.observation_space.shape, env.observation_space.dtype), ((26,), np.float32))
        self.assertEqual((env.action_space.shape, env.action_space.dtype), ((6,), np.float32))
        np.testing.assert_array_equal(env.action_space.low, -1.0)
        np.testing.assert_array_equal(env.action_space.high, 1.0)


class Seeding(unittest.TestCase):
    def test_a_seed_fixes_its_episode_and_every_unseeded_one_after_it(self):
        def three_resets(env):
            first, _ = env.reset(seed=7)
            return [first, env.reset()[0], env.reset()[0]]

        env = gymnasium.make("cocrit/Walker2D-v0")
        runs = [three_resets(env), three_resets(gymnasium.make("cocrit/Walker2D-v0"))]
        for ours, theirs in zip(*runs):
            np.testing.assert_array_equal(ours, theirs)
        self.assertFalse(np.array_equal(runs[0][0], runs[0][1]))
        self.assertFalse(np.array_equal(env.reset(seed=8)[0], runs[0][0]))

    def test_seeds_outside_uint64_are_refused(self):
        env = gymnasium.make("cocrit/Hopper-v0")
        env.reset(seed=2**64 - 1)
        for seed in [2**64, -1, 1.5, "7"]:
            with self.subTest(seed=seed), self.assertRaisesRegex(ValueError, r"seed must be an int in \[0, 2\*\*64\)"):
                env.reset(seed=seed)


class StepInfo(unittest.TestCase):
    def test_info_holds_reward_terms_summing_to_the_reward_and_the_blow_up_flag(self):
        for env_id in cocrit_envs.ENV_IDS:
            with self.subTest(env=env_id):
                env = gymnasium.make(env_id)
                env.reset(seed=3)
                env.action_space.seed(3)
                obs, reward, _, _, info = env.step(env.action_space.sample())
                self.assertEqual(obs.dtype, np.float32)
                self.assertIs(info["blew_up"], False)
                terms = list(info["reward_components"].values())
                self.assertGreater(len(terms), 0)
                total = np.float32(0.0)
                for term in terms:
                    total = np.float32(total + np.float32(term))
                self.assertEqual(total, np.float32(reward))


class Frames(unittest.TestCase):
    def test_rgb_array_frames_have_the_asked_size(self):
        env = gymnasium.make("cocrit/Ant-v0", render_mode="rgb_array", width=80, height=60)
        env.reset(seed=0)
        frame = env.render()
        self.assertEqual((frame.shape, frame.dtype), ((60, 80, 3), np.uint8))
        self.assertGreater(len(np.unique(frame.reshape(-1, 3), axis=0)), 3)
        self.assertIsNone(gymnasium.make("cocrit/Ant-v0").unwrapped.render())

    def test_bad_render_arguments_are_refused(self):
        with self.assertRaisesRegex(ValueError, "render_mode must be None or one of"):
            cocrit_envs.CocritEnv("ant", render_mode="human")
        with self.assertRaisesRegex(ValueError, "width must be an int of at least 1, got -4"):
            gymnasium.make("cocrit/Ant-v0", render_mode="rgb_array", width=-4, height=60)
        with self.assertRaisesRegex(ValueError, "ant: render_size: a frame has 1 to 8192 pixels a side, got 80 x 9000"):
            gymnasium.make("cocrit/Ant-v0", render_mode="rgb_array", width=80, height=9000)


class Errors(unittest.TestCase):
    def test_bad_actions_are_value_errors_with_the_rust_message(self):
        env = gymnasium.make("cocrit/Hopper-v0").unwrapped
        env.reset(seed=0)
        with self.assertRaisesRegex(ValueError, r"hopper: action has shape \(2,\), expected \(3,\)"):
            env.step(np.zeros(2))
        with self.assertRaisesRegex(ValueError, "hopper: non-finite action component 1 = NaN at step 1"):
            env.step(np.array([0.0, np.nan, 0.0]))
        env.step(np.zeros(3))

    def test_a_step_after_the_episode_ended_is_a_runtime_error(self):
        env = ended_episode("cocrit/Hopper-v0")
        with self.assertRaisesRegex(RuntimeError, "hopper: step called after the episode ended; call reset first"):
            env.step(np.zeros(3, dtype=np.float32))

    def test_unknown_names_and_options_are_refused(self):
        with self.assertRaisesRegex(ValueError, "unknown environment 'humanoid'; valid names: inverted_pendulum_swingup"):
            cocrit_envs.CocritEnv("humanoid")
        with self.assertRaisesRegex(ValueError, r"hopper: reset takes no options, got \['speed'\]"):
            gymnasium.make("cocrit/Hopper-v0").reset(options={"speed": 2})


if __name__ == "__main__":
    unittest.main()
