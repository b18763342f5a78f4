"""``make_vec(..., vectorization_mode="vector_entry_point")``: N cocrit envs stepped in one Rust
call must equal Gymnasium's own ``SyncVectorEnv`` over N single ``cocrit/*`` envs with the same
seeds, step by step and through episode ends, with next-step autoreset as Gymnasium 1.x defines it."""

import threading
import unittest

import gymnasium
import numpy as np
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

import cocrit_envs
from cocrit_envs import _native

NUM_ENVS = 4
#: Short episodes, so that the runs below cross both kinds of episode end.
TIME_LIMIT = 30


def vector_and_sync(env_id: str, **kwargs):
    """Ours and Gymnasium's reference over single envs, made alike."""
    ours = gymnasium.make_vec(env_id, num_envs=NUM_ENVS, vectorization_mode="vector_entry_point", **kwargs)
    reference = gymnasium.make_vec(env_id, num_envs=NUM_ENVS, vectorization_mode="sync", **kwargs)
    return ours, reference


class Construction(unittest.TestCase):
    def test_make_vec_gives_our_vector_env_with_its_autoreset_mode(self):
        envs = gymnasium.make_vec("cocrit/Ant-v0", num_envs=8, vectorization_mode="vector_entry_point")
        self.assertIsInstance(envs, cocrit_envs.CocritVectorEnv)
        self.assertIsInstance(envs, gymnasium.vector.VectorEnv)
        self.assertIs(envs.metadata["autoreset_mode"], AutoresetMode.NEXT_STEP)
        self.assertEqual((envs.observation_space.shape, envs.action_space.shape), ((8, 28), (8, 8)))
        self.assertEqual(envs.single_observation_space.dtype, np.float32)

    def test_bad_sizes_are_refused(self):
        with self.assertRaisesRegex(ValueError, "num_envs must be an int of at least 1, got -2"):
            cocrit_envs.CocritVectorEnv("ant", -2)
        with self.assertRaisesRegex(ValueError, "ant: num_envs must be at least 1, got 0"):
            _native.VectorEnv("ant", 0)
        with self.assertRaisesRegex(ValueError, r"max_episode_steps must lie in 1..=1000 \(the env's own time limit\), got 1001"):
            gymnasium.make_vec("cocrit/Ant-v0", num_envs=2, vectorization_mode="vector_entry_point", max_episode_steps=1001)


class SameAsSyncVectorEnv(unittest.TestCase):
    def assert_same_run(self, env_id: str, steps: int, time_limit: int = TIME_LIMIT) -> tuple[int, int]:
        """Steps ours and the reference with the same random actions; returns how many episodes
        terminated and how many were truncated."""
        ours, reference = vector_and_sync(env_id, max_episode_steps=time_limit)
        data_equivalence(ours.reset(seed=5), reference.reset(seed=5), exact=True) or self.fail("reset differs")
        rng = np.random.default_rng(0)
        terminated = truncated = 0
        for step in range(steps):
            actions = rng.uniform(-1, 1, ours.action_space.shape).astype(np.float32)
            ours_step, reference_step = ours.step(actions), reference.step(actions)
            for name, mine, theirs in zip(["obs", "rewards", "terminated", "truncated", "infos"], ours_step, reference_step):
                self.assertTrue(data_equivalence(mine, theirs, exact=True), f"{env_id} step {step}: {name}\n{mine}\n{theirs}")
            self.assertEqual(ours_step[1].dtype, np.float64)
            terminated += int(ours_step[2].sum())
            truncated += int(ours_step[3].sum())
        return terminated, truncated

    def test_hopper_through_terminations_and_truncations(self):
        # Random actions fell the hopper in 5 to 22 steps: a limit of 12 cuts about half the episodes.
        terminated, truncated = self.assert_same_run("cocrit/Hopper-v0", 120, time_limit=12)
        self.assertGreater(terminated, 0)
        self.assertGreater(truncated, 0)

    def test_every_env_for_a_few_episodes(self):
        for env_id in cocrit_envs.ENV_IDS:
            with self.subTest(env=env_id):
                self.assert_same_run(env_id, 2 * TIME_LIMIT + 5)

    def test_seed_lists_and_partial_resets(self):
        ours, reference = vector_and_sync("cocrit/Walker2D-v0")
        seeds = [3, None, 9, None]
        self.assertTrue(data_equivalence(ours.reset(seed=seeds)[0][[0, 2]], reference.reset(seed=seeds)[0][[0, 2]], exact=True))
        actions = np.zeros(ours.action_space.shape, dtype=np.float32)
        ours.step(actions), reference.step(actions)
        mask = np.array([True, False, True, False])
        partial = ours.reset(seed=[20, 21, 22, 23], options={"reset_mask": mask})[0]
        expected = reference.reset(seed=[20, 21, 22, 23], options={"reset_mask": mask.copy()})[0]
        np.testing.assert_array_equal(partial[mask], expected[mask])


class NextStepAutoreset(unittest.TestCase):
    def test_the_step_after_an_episode_end_resets_ignoring_the_action(self):
        # Under zero actions the hopper falls after 35 to 75 steps (seeds 100 to 103); sub-env 0 at 59,
        # while the others are running.
        envs = cocrit_envs.CocritVectorEnv("hopper", NUM_ENVS)
        single = gymnasium.make("cocrit/Hopper-v0")
        envs.reset(seed=100)
        single.reset(seed=100)
        actions = np.zeros(envs.action_space.shape, dtype=np.float32)
        for _ in range(100):
            obs, rewards, terminated, truncated, _ = envs.step(actions)
            single_obs, _, single_terminated, single_truncated, _ = single.step(actions[0])
            if terminated[0] or truncated[0]:
                break
        self.assertTrue(single_terminated or single_truncated)
        ended = terminated | truncated
        self.assertTrue(0 < ended.sum() < NUM_ENVS, ended)
        # The ending step's observation is the episode's last one (no final_obs in infos).
        np.testing.assert_array_equal(obs[0], single_obs)
        actions[ended] = np.nan
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        np.testing.assert_array_equal(obs[0], single.reset()[0])
        np.testing.assert_array_equal(rewards[ended], 0.0)
        self.assertFalse(terminated[ended].any() or truncated[ended].any())
        np.testing.assert_array_equal(infos["_blew_up"], ~ended)
        np.testing.assert_array_equal(infos["reward_components"]["_alive"], ~ended)

    def test_a_step_where_every_sub_env_resets_has_an_empty_info(self):
        envs = cocrit_envs.CocritVectorEnv("inverted_pendulum_swingup", 2, max_episode_steps=1)
        envs.reset(seed=0)
        _, _, _, truncated, infos = envs.step(np.zeros((2, 1)))
        self.assertTrue(truncated.all())
        self.assertIn("reward_components", infos)
        self.assertEqual(envs.step(np.zeros((2, 1)))[4], {})


class Errors(unittest.TestCase):
    def test_a_refused_batch_changes_nothing(self):
        envs, untouched = (cocrit_envs.CocritVectorEnv("half_cheetah", NUM_ENVS) for _ in range(2))
        envs.reset(seed=1)
        untouched.reset(seed=1)
        bad = np.zeros(envs.action_space.shape, dtype=np.float32)
        bad[2, 4] = np.inf
        with self.assertRaisesRegex(ValueError, "sub-env 2: half_cheetah: non-finite action component 4 = inf at step 1"):
            envs.step(bad)
        with self.assertRaisesRegex(ValueError, r"half_cheetah: actions have shape \(4, 5\), expected \(4, 6\)"):
            envs.step(np.zeros((NUM_ENVS, 5)))
        good = np.full(envs.action_space.shape, 0.5, dtype=np.float32)
        self.assertTrue(data_equivalence(envs.step(good), untouched.step(good), exact=True))

    def test_stepping_before_reset_is_a_runtime_error(self):
        envs = cocrit_envs.CocritVectorEnv("kuka", 2)
        with self.assertRaisesRegex(RuntimeError, "kuka: step called before reset; call reset first"):
            envs.step(np.zeros(envs.action_space.shape))


class FramesAndThreads(unittest.TestCase):
    def test_rgb_array_gives_one_frame_per_sub_env(self):
        envs = gymnasium.make_vec("cocrit/InvertedDoublePendulum-v0", num_envs=3, vectorization_mode="vector_entry_point",
                                  render_mode="rgb_array", width=32, height=24)
        envs.reset(seed=0)
        frames = envs.render()
        self.assertEqual([frame.shape for frame in frames], [(24, 32, 3)] * 3)

    def test_python_threads_step_their_own_vector_envs_side_by_side(self):
        def run(results, index):
            envs = cocrit_envs.CocritVectorEnv("ant", 8, max_episode_steps=TIME_LIMIT)
            envs.reset(seed=index)
            for _ in range(50):
                obs = envs.step(np.zeros(envs.action_space.shape, dtype=np.float32))[0]
            results[index] = obs

        results = {}
        threads = [threading.Thread(target=run, args=(results, index)) for index in range(2)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        alone = {}
        run(alone, 1)
        np.testing.assert_array_equal(results[1], alone[1])


if __name__ == "__main__":
    unittest.main()
