"""A policy trained by cocrit, usable from Python: ``load_policy(path)`` returns a callable
observation(s) -> action(s), acting as the Rust actors and evaluator act without noise::

    import cocrit_envs, gymnasium
    policy = cocrit_envs.load_policy("runs/half_cheetah-ddpg-cos-s0")
    env = gymnasium.make(policy.env_id)
    obs, _ = env.reset(seed=0)
    obs, reward, terminated, truncated, _ = env.step(policy(obs))

The actor is read from the run's safetensors file (its layers ``l1``, ``l2``, ``l3``: ReLU, tanh,
then the head) with numpy alone. The head is the algorithm's: DDPG's variants, TD3 and D4PG
give tanh(mu(s)); SAC the tanh of its Gaussian's mean; A2C and PPO their Gaussian's mean
clipped to [-1, 1]. Every action is in [-1, 1], the envs' action space.
"""

import json
import os
import struct

import numpy as np

from cocrit_envs.registration import ENV_IDS

try:
    import tomllib
except ImportError:  # Python 3.10
    tomllib = None

#: run.algo -> how the actor's last layer becomes an action.
HEADS = {
    "ddpg": "deterministic",
    "ddpg-c": "deterministic",
    "ddpg-os": "deterministic",
    "ddpg-cos": "deterministic",
    "td3": "deterministic",
    "d4pg": "deterministic",
    "sac": "squashed_gaussian",
    "a2c": "gaussian",
    "ppo": "gaussian",
}


def read_safetensors(path):
    """The float32 tensors of a safetensors file, by name, as numpy arrays."""
    with open(path, "rb") as file:
        data = file.read()
    if len(data) < 8:
        raise ValueError(f"{path}: not a safetensors file ({len(data)} bytes)")
    (header_size,) = struct.unpack("<Q", data[:8])
    try:
        header = json.loads(data[8 : 8 + header_size])
    except ValueError as e:
        raise ValueError(f"{path}: not a safetensors file ({e})") from None
    body = data[8 + header_size :]
    tensors = {}
    for name, entry in header.items():
        if name == "__metadata__":
            continue
        if entry["dtype"] != "F32":
            raise ValueError(f"{path}: tensor {name} is {entry['dtype']}, not F32")
        begin, end = entry["data_offsets"]
        tensors[name] = np.frombuffer(body[begin:end], dtype="<f4").reshape(entry["shape"])
    return tensors


def _run_files(path):
    """(config.toml, actor.safetensors) of a run dir, its networks dir or one of its checkpoints."""
    path = os.path.abspath(path)
    candidates = [
        (os.path.join(path, "config.toml"), os.path.join(path, "networks", "actor.safetensors")),
        (os.path.join(path, "..", "config.toml"), os.path.join(path, "actor.safetensors")),
        (os.path.join(path, "..", "..", "config.toml"), os.path.join(path, "actor.safetensors")),
    ]
    for config, actor in candidates:
        if os.path.isfile(config) and os.path.isfile(actor):
            return os.path.normpath(config), actor
    raise FileNotFoundError(
        f"{path} is not a run dir (config.toml and networks/actor.safetensors), its networks/ "
        "dir or one of its checkpoints/ckpt-* (a finished run has networks/; a running one, checkpoints)"
    )


def _run_section(config_path):
    """The config's [run] section (env and algo)."""
    with open(config_path, "rb") as file:
        text = file.read()
    if tomllib is not None:
        return tomllib.loads(text.decode()).get("run", {})
    # Python 3.10 has no TOML reader: the two keys needed, from the [run] table.
    section, run = None, {}
    for line in text.decode().splitlines():
        line = line.strip()
        if line.startswith("["):
            section = line.strip("[]").strip()
        elif section == "run" and "=" in line:
            key, value = (part.strip() for part in line.split("=", 1))
            run[key] = value.strip('"')
    return run


class Policy:
    """A trained actor: ``policy(obs)`` for one observation (shape [obs_dim]) or a batch ([n,
    obs_dim]) gives the action(s), float32, deterministic."""

    def __init__(self, layers, head, algo, env):
        self.layers = layers
        self.head = head
        self.algo = algo
        self.env = env
        #: The Gymnasium id of the env it trained on (None for a run on a --gym-env).
        self.env_id = next((i for i, name in ENV_IDS.items() if name == env), None)
        self.obs_dim = layers[0][0].shape[1]
        outputs = layers[2][0].shape[0]
        self.act_dim = outputs // 2 if head == "squashed_gaussian" else outputs

    def __call__(self, obs):
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        if single:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"observations of shape {np.shape(obs)}; this policy takes [{self.obs_dim}] or [n, {self.obs_dim}]")
        (w1, b1), (w2, b2), (w3, b3) = self.layers
        h = np.maximum(x @ w1.T + b1, np.float32(0))
        h = np.tanh(h @ w2.T + b2)
        out = h @ w3.T + b3
        if self.head == "deterministic":
            action = np.tanh(out)
        elif self.head == "squashed_gaussian":
            action = np.tanh(out[:, : self.act_dim])
        else:
            action = np.clip(out, -1.0, 1.0)
        action = action.astype(np.float32)
        return action[0] if single else action

    def __repr__(self):
        return f"Policy({self.algo} on {self.env}: {self.obs_dim} -> {self.act_dim}, hidden {self.layers[0][0].shape[0]})"


def load_policy(path):
    """The actor of a run dir, of its ``networks/`` dir or of one of its checkpoints
    (``checkpoints/ckpt-*``), as a callable obs -> action (numpy, single or batched)."""
    config, actor = _run_files(path)
    run = _run_section(config)
    algo = run.get("algo", "ddpg-cos")
    if algo not in HEADS:
        raise ValueError(f"{config}: run.algo = {algo!r}; allowed: {', '.join(HEADS)}")
    tensors = read_safetensors(actor)
    try:
        layers = [(tensors[f"l{k}.weight"], tensors[f"l{k}.bias"]) for k in (1, 2, 3)]
    except KeyError as e:
        raise ValueError(f"{actor}: no tensor {e.args[0]} (an actor has l1, l2, l3 weights and biases)") from None
    return Policy(layers, HEADS[algo], algo, run.get("env"))
