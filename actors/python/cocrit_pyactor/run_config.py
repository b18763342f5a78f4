"""The run's `config.toml` (written by the launcher, `protocol/src/config.rs`) as the Python
processes need it: the sections as dicts, with a clear error where the run is not a
Gymnasium run."""

import os
import tomllib


def load(run_dir):
    path = os.path.join(run_dir, "config.toml")
    try:
        with open(path, "rb") as f:
            config = tomllib.load(f)
    except OSError as e:
        raise SystemExit(f"cannot read {path}: {e.strerror} (is {run_dir} a run dir the launcher made?)") from e
    except tomllib.TOMLDecodeError as e:
        raise SystemExit(f"{path} is not valid TOML: {e}") from e
    if "gym" not in config:
        raise SystemExit(f"{path} has no [gym] section: its env runs in the Rust actors (start Python actors with deploy/launch.sh --gym-env)")
    return config


def acting(config):
    """What the actors need of the run's algorithm (`[acting]`, which the launcher computes from
    the algorithm's section): its N-step span and its policy's log std clamp."""
    try:
        return config["acting"]
    except KeyError:
        raise SystemExit("the run's config.toml has no [acting] section, which the launcher writes: start runs with deploy/launch.sh") from None
