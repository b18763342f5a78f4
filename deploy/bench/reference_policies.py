"""Reference policies: actors trained on PyBullet 3.2.7's own walkers, and PyBullet's side of cross-play.

Run with the python of the throwaway venv that `deploy/bench/pybullet_venv.sh` makes (through
`deploy/bench/reference_policies.sh`); PyBullet and Stable-Baselines3 are never build or test
dependencies. Envs are named as ours; the PyBullet classes and reward-term names come from
`pybullet_counterparts.py`.

    train --env half_cheetah --steps 100000 --seed 0 --out DIR
        Stable-Baselines3 TD3 on PyBullet's env with the paper's actor (Linear-ReLU-Linear-Tanh-
        Linear-Tanh, 256 units) and a [256, 256] ReLU critic; exports the actor in our layout
        (DIR/networks/actor.safetensors, DIR/config.toml: loadable by `cocrit-env rollout
        --policy DIR`) and writes its PyBullet test figures to DIR/pybullet.json.
    evaluate --env half_cheetah --policy DIR [--episodes 10] [--seed 0] [--initial-states FILE]
        Runs an actor dir in our layout on PyBullet: one JSON line per episode, as
        `cocrit-env rollout` prints them. With --initial-states, each episode starts from the
        file's joint positions for its seed (a pybullet.json, or our rollout's JSON lines).
    refigure --fixture DIR [--episodes 30]
        Re-runs DIR's actor on PyBullet for seeds 0..episodes-1 and rewrites DIR/pybullet.json's
        test figures (more episodes, a steadier mean for the cross-play band); the training
        record stays.
    record-trajectory --env half_cheetah --policy DIR|zero|sine|random --seed 0 [--steps 200] --out FILE.json
        One PyBullet episode, step by step (actions, observations, torso, joints, contacts), for
        open-loop replay on ours. Floats are rounded to 6 significant digits, except the initial
        joint positions (full precision) and the actions (9 digits: the exact f32 values), so
        that a replay starts from the very same state and applies the very same torques.

Reset seed s means `env.seed(s); env.reset()`; the policy is deterministic (no noise).
PyBullet prints a few lines (`argv[0]=`) when it connects: they go to stderr here.
"""
import argparse
import contextlib
import json
import math
import os
import sys
import time
import tomllib
from pathlib import Path

import gymnasium
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
with contextlib.redirect_stdout(sys.stderr):  # pybullet_envs prints `current_dir=` on import
    import pybullet_counterparts as counterparts  # noqa: E402

# The envs with a walker robot (torso, ordered joints, feet): the ones this script supports.
WALKERS = ["half_cheetah", "hopper", "walker2d", "ant"]
ACTOR_FILE = Path("networks") / "actor.safetensors"
LAYERS = ["l1", "l2", "l3"]
COMPONENTS = [term for term in counterparts._LOCOMOTION_TERMS if term is not None]


def fail(message):
    sys.exit(f"reference_policies: {message}")


def check_env(name):
    if name not in WALKERS:
        fail(f"unknown env '{name}': this script knows the walkers {', '.join(WALKERS)}")


@contextlib.contextmanager
def stdout_to_stderr():
    """Sends file descriptor 1 to stderr for a while (PyBullet's C code prints on connecting)."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def make_env(name):
    """PyBullet's env for our `name`, connected (its first reset done, quietly)."""
    check_env(name)
    env = counterparts.make(name)
    with stdout_to_stderr():
        env.reset()
    return env


def sig6(value):
    """`value` (a number or nested lists/arrays of them) rounded to 6 significant digits."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [sig6(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    value = float(value)
    return value if not math.isfinite(value) or value == 0.0 else float(f"{value:.6g}")


# ---------------------------------------------------------------------------------------------
# The actor in our layout

def read_hidden(policy_dir, env_name):
    """The hidden width from policy_dir/config.toml ([learner] hidden, default 256); checks the env."""
    path = Path(policy_dir) / "config.toml"
    if not path.is_file():
        fail(f"{path} not found: --policy takes a dir with config.toml and {ACTOR_FILE}")
    try:
        config = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as error:
        fail(f"{path} is not valid TOML: {error}")
    trained_on = config.get("run", {}).get("env")
    if trained_on is not None and trained_on != env_name:
        fail(f"{policy_dir} trained on env '{trained_on}', not '{env_name}': pass --env {trained_on}")
    return int(config.get("learner", {}).get("hidden", 256))


class NumpyActor:
    """The deterministic actor read from our safetensors layout, evaluated in f32 with numpy."""

    def __init__(self, policy_dir, env_name, obs_dim, act_dim):
        from safetensors.numpy import load_file

        hidden = read_hidden(policy_dir, env_name)
        path = Path(policy_dir) / ACTOR_FILE
        if not path.is_file():
            fail(f"{path} not found: --policy takes a dir with config.toml and {ACTOR_FILE}")
        tensors = load_file(str(path))
        shapes = {"l1": (hidden, obs_dim), "l2": (hidden, hidden), "l3": (act_dim, hidden)}
        self.params = []
        for layer in LAYERS:
            weight, bias = tensors.get(f"{layer}.weight"), tensors.get(f"{layer}.bias")
            if weight is None or bias is None:
                fail(f"{path} has no tensor {layer}.weight or {layer}.bias")
            if weight.shape != shapes[layer] or bias.shape != shapes[layer][:1]:
                fail(f"{path}: {layer} has shapes {weight.shape}, {bias.shape}; expected {shapes[layer]} "
                     f"(obs {obs_dim}, hidden {hidden}, action {act_dim})")
            if weight.dtype != np.float32 or bias.dtype != np.float32:
                fail(f"{path}: {layer} is {weight.dtype}, expected float32")
            self.params.append((weight, bias))

    def __call__(self, obs):
        (w1, b1), (w2, b2), (w3, b3) = self.params
        x = np.asarray(obs, dtype=np.float32)
        x = np.maximum(w1 @ x + b1, np.float32(0.0))
        x = np.tanh(w2 @ x + b2)
        return np.tanh(w3 @ x + b3)


def load_actor(env, policy_dir, env_name):
    return NumpyActor(policy_dir, env_name, env.observation_space.shape[0], env.action_space.shape[0])


# ---------------------------------------------------------------------------------------------
# Episodes

def joint_positions(env):
    return [float(j.current_position()[0]) for j in env.robot.ordered_joints]


def start_episode(env, seed, initial_q=None):
    """Resets with `seed`; with `initial_q`, then puts each actuated joint at that angle at rest.

    PyBullet's reset draws the joint angles, then `calc_state` (which sets `initial_z` the first
    time it runs after a reset) and the potential of the progress term. After overwriting the
    angles both are derived again from the new state, so the episode is the one PyBullet would
    run had its reset drawn these angles. Feet contacts stay as the reset left them (all 0).
    Returns the first observation.
    """
    env.seed(seed)
    obs = env.reset()
    if initial_q is not None:
        joints = env.robot.ordered_joints
        if len(initial_q) != len(joints):
            fail(f"initial state of seed {seed} has {len(initial_q)} joint positions; the env has {len(joints)}")
        for joint, q in zip(joints, initial_q):
            joint.reset_current_position(float(q), 0.0)
        env.robot.initial_z = None
        obs = env.robot.calc_state()
        env.potential = env.robot.calc_potential()
    return np.asarray(obs, dtype=np.float32)


def step_components(env, name):
    return {term: float(value) for term, value in zip(counterparts.ENVS[name][1], env.rewards) if term is not None}


def run_episode(env, name, actor, seed, initial_q=None):
    """One deterministic episode (at most 1000 steps), as a `cocrit-env rollout` record."""
    obs = start_episode(env, seed, initial_q)
    q0 = joint_positions(env)
    total, length, done = 0.0, 0, False
    sums = {term: 0.0 for term in COMPONENTS}
    while not done and length < counterparts.MAX_EPISODE_STEPS:
        obs, reward, done, _ = env.step(actor(obs))
        length += 1
        total += float(reward)
        for term, value in step_components(env, name).items():
            sums[term] += value
    return {
        "env": name,
        "seed": seed,
        "return": total,
        "length": length,
        "terminated": bool(done),
        "truncated": not done,
        "blew_up": False,
        "reward_components": sums,
        "initial_joint_positions": q0,
    }


def summary(episodes):
    returns = np.array([e["return"] for e in episodes])
    return {
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "mean_length": float(np.mean([e["length"] for e in episodes])),
        "mean_components": {t: float(np.mean([e["reward_components"][t] for e in episodes])) for t in COMPONENTS},
    }


def read_initial_states(path):
    """seed -> initial joint positions, from a JSON file with "episodes" or from JSON lines."""
    path = Path(path)
    if not path.is_file():
        fail(f"--initial-states: {path} not found")
    text = path.read_text()
    try:
        document = json.loads(text)
        records = document["episodes"] if isinstance(document, dict) and "episodes" in document else [document]
    except json.JSONDecodeError:
        records = [json.loads(line) for line in text.splitlines() if line.startswith("{")]
    states = {}
    for record in records:
        if "seed" not in record or "initial_joint_positions" not in record:
            fail(f"--initial-states: {path} has an episode without seed or initial_joint_positions")
        states[int(record["seed"])] = record["initial_joint_positions"]
    if not states:
        fail(f"--initial-states: {path} holds no episodes")
    return states


# ---------------------------------------------------------------------------------------------
# Training

class GymnasiumWalker(gymnasium.Env):
    """PyBullet's old-gym walker seen through gymnasium's API: reset(seed) -> (obs, {}), step ->
    (obs, reward, terminated, truncated, info), truncated at 1000 steps, float32 Box spaces."""

    metadata = {"render_modes": []}

    def __init__(self, name):
        self.env = make_env(name)
        space = self.env.observation_space
        self.observation_space = gymnasium.spaces.Box(
            low=space.low.astype(np.float32), high=space.high.astype(np.float32), dtype=np.float32)
        shape = self.env.action_space.shape
        self.action_space = gymnasium.spaces.Box(low=-1.0, high=1.0, shape=shape, dtype=np.float32)
        self.steps = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.seed(seed)
        self.steps = 0
        return np.asarray(self.env.reset(), dtype=np.float32), {}

    def step(self, action):
        obs, reward, done, info = self.env.step(np.asarray(action, dtype=np.float32))
        self.steps += 1
        truncated = not done and self.steps >= counterparts.MAX_EPISODE_STEPS
        return np.asarray(obs, dtype=np.float32), float(reward), bool(done), truncated, dict(info)

    def close(self):
        self.env.close()


def paper_actor(obs_dim, hidden, act_dim):
    import torch.nn as nn

    return nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.Tanh(),
                         nn.Linear(hidden, act_dim), nn.Tanh())


def export_actor(mu, out, name, hidden, steps, seed):
    """Writes mu (paper_actor's Sequential) as out/networks/actor.safetensors and out/config.toml."""
    from safetensors.numpy import save_file

    tensors = {}
    for layer, index in zip(LAYERS, (0, 2, 4)):
        linear = mu[index]
        tensors[f"{layer}.weight"] = np.ascontiguousarray(linear.weight.detach().cpu().numpy(), dtype=np.float32)
        tensors[f"{layer}.bias"] = np.ascontiguousarray(linear.bias.detach().cpu().numpy(), dtype=np.float32)
    (out / "networks").mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(out / ACTOR_FILE))
    (out / "config.toml").write_text(
        f"# Reference actor for `--policy`: Stable-Baselines3 TD3, {steps} steps, seed {seed}, on PyBullet's\n"
        f"# {counterparts.ENVS[name][0].__name__} (deploy/bench/reference_policies.py train). Its PyBullet\n"
        "# test figures are in pybullet.json.\n"
        f'[run]\nenv = "{name}"\nseed = {seed}\nsteps = {steps}\n\n[learner]\nhidden = {hidden}\n')


def train(args):
    import stable_baselines3
    import torch
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    check_env(args.env)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        fail(f"--out {out} exists and is not empty: pick a new dir")
    torch.set_num_threads(1)
    hidden = 256
    env = GymnasiumWalker(args.env)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    model = TD3(
        "MlpPolicy", env, learning_rate=1e-3, buffer_size=200_000, learning_starts=args.learning_starts, batch_size=256,
        gamma=0.99, train_freq=1, gradient_steps=1, seed=args.seed, device="cpu", verbose=0,
        action_noise=NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim)),
        policy_kwargs=dict(net_arch=dict(pi=[hidden, hidden], qf=[hidden, hidden])))
    # The paper's actor in place of SB3's ReLU-ReLU-Tanh one; its target starts as a copy.
    policy = model.policy
    policy.actor.mu = paper_actor(obs_dim, hidden, act_dim)
    policy.actor_target.mu = paper_actor(obs_dim, hidden, act_dim)
    policy.actor_target.mu.load_state_dict(policy.actor.mu.state_dict())
    policy.actor_target.set_training_mode(False)
    policy.actor.optimizer = policy.optimizer_class(
        policy.actor.parameters(), lr=model.lr_schedule(1), **policy.optimizer_kwargs)

    class Progress(BaseCallback):
        def __init__(self):
            super().__init__()
            self.start = time.perf_counter()

        def _on_step(self):
            if self.num_timesteps % 10_000 == 0:
                recent = [info["r"] for info in self.model.ep_info_buffer]
                mean = f"{np.mean(recent):.1f}" if recent else "-"
                print(f"train {args.env}: {self.num_timesteps} steps, {time.perf_counter() - self.start:.0f} s, "
                      f"mean training return of the last {len(recent)} episodes {mean}", file=sys.stderr, flush=True)
            return True

    start = time.perf_counter()
    model.learn(total_timesteps=args.steps, callback=Progress())
    train_seconds = time.perf_counter() - start
    export_actor(policy.actor.mu, out, args.env, hidden, args.steps, args.seed)

    episodes = test_episodes(args.env, out, args.test_episodes)
    figures = {
        "env": args.env,
        "pybullet_env": counterparts.ENVS[args.env][0].__name__,
        "algo": "sb3-td3",
        "train_steps": args.steps,
        "train_seed": args.seed,
        "train_seconds": round(train_seconds, 1),
        "sb3_version": stable_baselines3.__version__,
        "pybullet_version": pybullet_version(),
        "settings": {"actor": "Linear-ReLU-Linear-Tanh-Linear-Tanh (256)", "critic": "[256, 256] ReLU x2 (TD3 twin)",
                     "action_noise": "gaussian 0.1", "learning_starts": args.learning_starts, "gamma": 0.99, "lr": 1e-3,
                     "batch_size": 256, "buffer_size": 200_000, "train_freq": 1, "gradient_steps": 1,
                     "policy_delay": model.policy_delay, "target_policy_noise": model.target_policy_noise,
                     "tau": model.tau},
        "episodes": episodes,
        **summary(episodes),
    }
    (out / "pybullet.json").write_text(json.dumps(figures, indent=1) + "\n")
    print(json.dumps({k: figures[k] for k in ("env", "train_seconds", "mean_return", "std_return", "mean_length",
                                              "mean_components")}))


def test_episodes(env_name, policy_dir, count):
    """Test figures of an exported actor (numpy forward) on a fresh env, seeds 0..count-1."""
    env = make_env(env_name)
    actor = load_actor(env, policy_dir, env_name)
    episodes = [run_episode(env, env_name, actor, seed) for seed in range(count)]
    for episode in episodes:
        episode.pop("env")
        for field in ("truncated", "blew_up"):
            episode.pop(field)
    return episodes


def refigure(args):
    """Re-runs a fixture's actor for --episodes test episodes and rewrites its pybullet.json
    figures (episodes and means); the training record stays as it was."""
    path = Path(args.fixture) / "pybullet.json"
    if not path.is_file():
        fail(f"--fixture {args.fixture}: no pybullet.json (a dir written by `train`)")
    figures = json.loads(path.read_text())
    episodes = test_episodes(figures["env"], Path(args.fixture), args.episodes)
    figures.update({"episodes": episodes, **summary(episodes)})
    path.write_text(json.dumps(figures, indent=1) + "\n")
    print(json.dumps({k: figures[k] for k in ("env", "mean_return", "std_return", "mean_length", "mean_components")}))


def pybullet_version():
    from importlib.metadata import version

    return version("pybullet")


# ---------------------------------------------------------------------------------------------
# Evaluation and trajectories

def evaluate(args):
    env = make_env(args.env)
    actor = load_actor(env, args.policy, args.env)
    states = read_initial_states(args.initial_states) if args.initial_states else None
    seeds = range(args.seed, args.seed + args.episodes)
    missing = [seed for seed in seeds if states is not None and seed not in states]
    if missing:
        fail(f"--initial-states {args.initial_states} has no episode with seed {missing[0]} "
             f"(it has {sorted(states)}); pass --seed/--episodes within them")
    for seed in seeds:
        initial_q = None if states is None else states[seed]
        print(json.dumps(run_episode(env, args.env, actor, seed, initial_q)), flush=True)


# Open-loop action sources for record-trajectory besides an actor dir: they exercise the physics
# without a policy (passive drop, a periodic full-torque sweep, uniform noise).
SINE_HZ = 1.5
OPEN_LOOP = ("zero", "sine", "random")
# The walkers' env step in seconds (4 substeps of 0.004125 s).
ENV_DT = 0.0165


def open_loop_actor(kind, act_dim, seed):
    rng = np.random.default_rng(seed)
    step = [0]

    def act(_obs):
        t = step[0] * ENV_DT
        step[0] += 1
        if kind == "zero":
            return np.zeros(act_dim, dtype=np.float32)
        if kind == "sine":
            return np.sin(2 * np.pi * SINE_HZ * t + np.arange(act_dim) * np.pi / 2).astype(np.float32)
        return rng.uniform(-1, 1, act_dim).astype(np.float32)
    return act


def record_trajectory(args):
    env = make_env(args.env)
    if args.policy in OPEN_LOOP:
        actor = open_loop_actor(args.policy, env.action_space.shape[0], args.seed)
    else:
        actor = load_actor(env, args.policy, args.env)
    robot = env.robot
    obs = start_episode(env, args.seed)
    record = {"env": args.env, "seed": args.seed, "policy": str(args.policy),
              "initial_joint_positions": joint_positions(env), "initial_obs": sig6(obs), "steps": []}
    for _ in range(args.steps):
        action = actor(obs)
        obs, reward, done, _ = env.step(action)
        body = robot.robot_body
        states = [j.current_position() for j in robot.ordered_joints]
        record["steps"].append({
            "action": [float(f"{a:.9g}") for a in action],  # exact f32: replayed as applied
            "obs": sig6(obs),
            "reward": sig6(reward),
            "reward_components": {k: sig6(v) for k, v in step_components(env, args.env).items()},
            "torso_z": sig6(body.pose().xyz()[2]),
            "pitch": sig6(body.pose().rpy()[1]),
            "forward_velocity": sig6(body.speed()[0]),
            "joint_positions": sig6([s[0] for s in states]),
            "joint_velocities": sig6([s[1] for s in states]),
            "feet_contact": sig6(robot.feet_contact),
            "done": bool(done),
        })
        if done:
            break
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, separators=(",", ":")) + "\n")
    print(f"record-trajectory: {len(record['steps'])} steps to {args.out}", file=sys.stderr)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    t = commands.add_parser("train", help="train a reference policy with SB3 TD3 and export it")
    t.add_argument("--env", required=True)
    t.add_argument("--steps", type=int, default=100_000)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", required=True)
    t.add_argument("--test-episodes", type=int, default=10)
    t.add_argument("--learning-starts", type=int, default=10_000, help="random-action steps before updates")
    e = commands.add_parser("evaluate", help="run an actor dir on PyBullet, JSON lines per episode")
    e.add_argument("--env", required=True)
    e.add_argument("--policy", required=True)
    e.add_argument("--episodes", type=int, default=10)
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--initial-states")
    f = commands.add_parser("refigure", help="re-run a fixture's actor and rewrite its PyBullet test figures")
    f.add_argument("--fixture", required=True, help="a dir written by train (config.toml, networks/, pybullet.json)")
    f.add_argument("--episodes", type=int, default=30)
    r = commands.add_parser("record-trajectory", help="record one PyBullet episode step by step")
    r.add_argument("--env", required=True)
    r.add_argument("--policy", required=True,
                   help="an actor dir, or an open-loop source: zero, sine (1.5 Hz, phase j*pi/2) or random")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--steps", type=int, default=200)
    r.add_argument("--out", required=True)
    args = parser.parse_args()
    if args.command != "refigure":
        check_env(args.env)
    {"train": train, "evaluate": evaluate, "refigure": refigure, "record-trajectory": record_trajectory}[args.command](args)


if __name__ == "__main__":
    main()
