"""Soak benchmark of run ownership: one run under random SIGKILLs, then the checks.

One training run (default: the swing-up, 1e5 env steps, one actor, a checkpoint every 5000
steps) takes, at random moments between its warm-up and its last 5000 steps, 10 SIGKILLs of its
actor, 3 of its learner and one of its launcher, after which the run is continued with
`--resume` once every process of it has gone. At the end it checks and prints:
the run finished; env steps and updates continuous (one update per env step after the
warm-up, every restart resumed from a checkpoint written before it); the replay size after each restart equals
its checkpoint's rows (min(env steps, capacity)); evals.csv strictly increasing with no
duplicate; no process of the run left and no iceoryx2 node of the run left.

    .venv/bin/python deploy/bench/soak.py [--steps 100000] [--env NAME] [--seed 0] [--out DIR]

Exits 1 if a check fails. Needs the release binaries (deploy/launch.sh or cargo build --release
--bins builds them).
"""
import argparse
import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BIN = ROOT / "target" / "release"
WARMUP = 1000
CAPACITY = 50000  # learner.replay_capacity's default
CHECKPOINT_EVERY = 5000
NODES = Path("/tmp/iceoryx2/nodes")


def processes_of(run_dir, name):
    """Pids of live processes whose command line names `name` and the run dir."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if name in cmdline and str(run_dir) in cmdline and state != "Z":
            pids.append(int(entry.name))
    return pids


def run_processes(run_dir):
    return processes_of(run_dir, "cocrit-learner") + processes_of(run_dir, "cocrit-actor")


def nodes_of(run_dir):
    """iceoryx2 nodes (live or dead) whose name is of this run (its run dir's base name)."""
    base = "".join(c if c.isalnum() or c in "-_" else "_" for c in run_dir.name)[:24]
    found = []
    for details in NODES.glob("*/iox2_node.details"):
        try:
            text = details.read_text(errors="replace")
        except OSError:
            continue
        if f'name = "cocrit-{base}-' in text:
            found.append(details.parent.name)
    return found


def newest_env_steps(run_dir):
    try:
        lines = (run_dir / "train.csv").read_text().splitlines()
        return int(lines[-1].split(",")[0]) if len(lines) > 1 else 0
    except (OSError, ValueError):
        return 0


def launch(args):
    return subprocess.Popen([str(BIN / "cocrit-launch"), *args], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=100000)
    p.add_argument("--env", default="inverted_pendulum_swingup")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None, help="run dir (default: a new one under /tmp)")
    a = p.parse_args()
    if a.steps < WARMUP + 10000:
        sys.exit(f"soak.py: --steps must be at least {WARMUP + 10000} (got {a.steps})")
    for binary in ("cocrit-launch", "cocrit-learner", "cocrit-actor"):
        if not (BIN / binary).exists():
            sys.exit(f"soak.py: {BIN / binary} is missing: cargo build --release --bins first")
    run_dir = (a.out or Path(f"/tmp/cocrit-soak-{os.getpid()}")).resolve()
    if run_dir.exists():
        sys.exit(f"soak.py: {run_dir} exists; pick a new --out")

    rng = random.Random(a.seed)
    kinds = ["actor"] * 10 + ["learner"] * 3 + ["launcher"]
    rng.shuffle(kinds)
    moments = sorted(rng.sample(range(WARMUP + 1000, a.steps - 5000, 250), len(kinds)))
    schedule = list(zip(moments, kinds))
    print(json.dumps({"run_dir": str(run_dir), "steps": a.steps, "schedule": schedule}), flush=True)

    args = ["--env", a.env, "--algo", "ddpg-cos", "--steps", str(a.steps), "--actors", "1", "--warmup", str(WARMUP), "--eval-every", "5000", "--eval-episodes", "2",
            "--checkpoint-every", str(CHECKPOINT_EVERY), "--seed", str(a.seed), "--run-dir", str(run_dir)]
    launcher = launch(args)
    t0 = time.time()
    seen = 0
    done = []
    checkpoints = set()
    nodes_while_running = 0
    while launcher.poll() is None or schedule:
        seen = max(seen, newest_env_steps(run_dir))
        checkpoints.update(d.name for d in (run_dir / "checkpoints").glob("ckpt-*"))
        if not nodes_while_running and seen > WARMUP:
            nodes_while_running = len(nodes_of(run_dir))
        if schedule and seen >= schedule[0][0]:
            at, kind = schedule.pop(0)
            if kind == "launcher":
                launcher.send_signal(signal.SIGKILL)
                launcher.wait()
                deadline = time.time() + 15
                while run_processes(run_dir) and time.time() < deadline:
                    time.sleep(0.1)
                left = run_processes(run_dir)
                launcher = launch(["--resume", str(run_dir)])
                done.append({"at": seen, "killed": "launcher", "processes_left_after_15_s": left})
            else:
                name = "cocrit-learner" if kind == "learner" else "cocrit-actor"
                pids = [pid for pid in processes_of(run_dir, name) if kind == "learner" or "--evaluator" not in Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace")]
                for pid in pids:
                    os.kill(pid, signal.SIGKILL)
                done.append({"at": seen, "killed": kind, "pids": pids})
            print(json.dumps(done[-1]), flush=True)
        if launcher.poll() is not None and not schedule:
            break
        if launcher.poll() is not None and schedule:
            sys.exit(f"soak.py: the launcher exited ({launcher.returncode}) with {len(schedule)} kills still due; see {run_dir}/logs")
        time.sleep(0.2)
    launcher.wait()
    wall = time.time() - t0

    checks = {}
    summary = json.loads((run_dir / "summary.json").read_text())
    checks["finished"] = launcher.returncode == 0 and summary["completed"] is True and summary["env_steps"] >= a.steps
    checks["updates continuous (one per env step after the warm-up)"] = summary["updates"] == summary["env_steps"] - WARMUP
    resumes = [json.loads(l) for l in (run_dir / "resumes.jsonl").read_text().splitlines()]
    checks["3 learner restarts and the --resume each resumed from a checkpoint written before"] = len(resumes) == 4 and all(
        Path(r["checkpoint"]).name in checkpoints and Path(r["checkpoint"]).name == f"ckpt-{r['env_steps']:012}" for r in resumes)
    checks["replay size after each restart = its checkpoint's rows"] = all(r["replay_size"] == min(r["env_steps"], CAPACITY) for r in resumes)
    steps = [int(r["env_steps"]) for r in csv.DictReader(open(run_dir / "evals.csv"))]
    checks["evals.csv strictly increasing, no duplicate"] = all(x < y for x, y in zip(steps, steps[1:]))
    killed_launcher = [d for d in done if d["killed"] == "launcher"]
    checks["no process outlived the killed launcher"] = all(not d["processes_left_after_15_s"] for d in killed_launcher)
    time.sleep(1)
    checks["no process of the run left"] = not run_processes(run_dir)
    checks["the node check saw the run's nodes while it ran"] = nodes_while_running >= 3
    checks["no iceoryx2 node of the run left"] = not nodes_of(run_dir)
    report = {"wall_s": round(wall, 1), "env_steps": summary["env_steps"], "updates": summary["updates"], "learner_restarts": summary.get("learner_restarts"),
              "actor_restarts": summary.get("actor_restarts"), "resumes": [{k: r[k] for k in ("epoch", "env_steps", "replay_size")} for r in resumes], "evaluations": len(steps),
              "checks": checks}
    print(json.dumps(report, indent=1))
    failed = [name for name, ok in checks.items() if not ok]
    print("soak: " + ("every check passed" if not failed else "FAILED: " + "; ".join(failed)))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
