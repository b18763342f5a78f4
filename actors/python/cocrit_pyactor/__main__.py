"""The command line of the Python actors: `spaces` tells the launcher a Gymnasium env's sizes
(as JSON), `actor` and `evaluator` are the processes the launcher's supervisor starts."""

import argparse
import json
import logging
import sys

import iceoryx2 as iox2

from . import evaluator, gym_env, protocol, run_config, training


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m cocrit_pyactor", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    spaces = commands.add_parser("spaces", help="print a Gymnasium env's sizes as JSON, or why it cannot be used")
    spaces.add_argument("--gym-env", required=True)
    spaces.add_argument("--gym-module")
    actor = commands.add_parser("actor", help="run a training actor of the run in RUN_DIR")
    actor.add_argument("--run-dir", required=True)
    actor.add_argument("--actor-id", type=int, required=True)
    actor.add_argument("--incarnation", type=int, default=0)
    evaluate = commands.add_parser("evaluator", help="run the evaluator of the run in RUN_DIR")
    evaluate.add_argument("--run-dir", required=True)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    # iceoryx2 says at every start that it runs on its defaults; its errors still show.
    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)

    try:
        if args.command == "spaces":
            env = gym_env.make(args.gym_env, args.gym_module)
            print(json.dumps({"obs_dim": env.obs_dim, "act_dim": env.act_dim, "max_episode_steps": env.max_episode_steps}))
            return 0
        config = run_config.load(args.run_dir)
        namespace = protocol.namespace_for_run_dir(args.run_dir)
        if args.command == "actor":
            if not 0 <= args.actor_id < protocol.MAX_ACTORS:
                raise SystemExit(f"--actor-id {args.actor_id}: allowed 0..{protocol.MAX_ACTORS - 1}")
            training.run(config, namespace, args.actor_id, args.incarnation)
        else:
            evaluator.run(config, namespace)
    except (gym_env.UnsupportedEnv, protocol.ProtocolMismatch) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
