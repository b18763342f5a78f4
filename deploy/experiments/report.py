"""The report of a set of finished runs: Table I and the paper's figures as pictures, and one
index.html that shows them (offline: no script, no CDN).

    deploy/report.sh --out DIR RUN_DIRS_OR_ROOTS...

A root is searched for run dirs (a folder holding config.toml). Runs are grouped by env and
algorithm, and within those by whatever else their configs set differently (a grid's variants:
`ddpg-cos (compat_lambda=0.1)`); seeds are a group's members. Writes into DIR:

- table1.md, table1.csv: per env and group the maximum mean test return of each run, mean +- std
  over its seeds and their count, the best per env in bold, the paper's Table I value beside
  ours, the step budgets in the header;
- curves-ENV.png: mean test return against env steps, a line per group (mean over seeds, min-max
  band; Fig. 14);
- compat-ENV.png: CKA and NBS against env steps per group (Fig. 5, 13), where runs scored them;
- overestimation-ENV.png: the critic's mean Q against the mean discounted return of the test
  episodes per group, with the share of evaluations whose Q is above the largest return (Fig. 7, 8);
- sensitivity-ENV-ALGO-FIELD.png: the best return against lambda or f where an algorithm's
  groups sweep one of them, a line per combination of the other fields they set differently
  (Fig. 9, 10);
- throughput.png: env steps/s, updates/s and policy lag per run;
- index.html.

A run dir that is not finished (no summary.json, or one that says it stopped early) or not of this format is named in a warning and
left out.
"""
import argparse
import csv
import html
import json
import math
import statistics
import sys
import textwrap
import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# Figures are FIG_SIZE inches at DPI dots per inch.
FIG_SIZE, DPI = (8, 5), 100

# The paper's Table I (PyBullet, max mean test return, 2e6 steps; ../shared/PAPER.md).
PAPER = {
    "ant": {"a2c": 828.82, "ppo": 681.68, "sac": 765.86, "ddpg-cos": 1408.22, "ddpg": 1224.19, "d4pg": 608.54, "td3": 1302.70},
    "half_cheetah": {"a2c": -106.08, "ppo": 505.52, "sac": 1398.56, "ddpg-cos": 2006.00, "ddpg": 1591.40, "d4pg": 768.47, "td3": 1881.01},
    "inverted_double_pendulum": {"a2c": 2546.86, "ppo": 3956.51, "sac": 7503.41, "ddpg-cos": 8767.34, "ddpg": 7808.91, "d4pg": 2363.96, "td3": 8108.10},
    "inverted_pendulum_swingup": {"a2c": 425.97, "ppo": 694.72, "sac": 853.66, "ddpg-cos": 854.49, "ddpg": 824.24, "d4pg": 584.58, "td3": 849.43},
    "hopper": {"a2c": 569.77, "ppo": 449.98, "sac": 522.05, "ddpg-cos": 2045.31, "ddpg": 845.89, "d4pg": 526.52, "td3": 1819.01},
    "walker2d": {"a2c": 618.37, "ppo": 965.43, "sac": 1717.06, "ddpg-cos": 1879.93, "ddpg": 1666.12, "d4pg": 868.56, "td3": 1863.19},
    "kuka": {"a2c": -3602.24, "ppo": -4866.45, "sac": -3682.21, "ddpg-cos": -2338.85, "ddpg": -3085.03, "d4pg": -4248.66, "td3": -3038.43},
}
# Config fields that tell runs of one group apart without making another group.
PER_RUN = {"run.seed", "run.actors", "learner.device", "learner.threads"}
SWEEPS = {"ddpg.compat_lambda": "lambda", "ddpg.baseline_every": "f"}
# The sections of every algorithm, and what the compatible critic's settings were called before
# they moved from [learner] into [ddpg] (run dirs of older builds).
ALGORITHM_SECTIONS = {"ddpg", "td3", "sac", "d4pg", "a2c", "ppo"}
FORMER_DDPG_FIELDS = {"compat_lambda", "baseline_every", "energy_reduction", "warmup_rows_in_baseline"}


def warn(message):
    print(f"report: {message}", file=sys.stderr)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def flat(table, prefix=""):
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            out |= flat(value, f"{prefix}{key}.")
        else:
            out[f"{prefix}{key}"] = value
    return out


def section_of(algo):
    return "ddpg" if algo.startswith("ddpg") else algo


def normalized(config):
    """A flat config.toml in today's terms, whichever build wrote it: the compatible critic's
    settings under ddpg., the other algorithms' sections and the computed [acting] left out."""
    own = section_of(config.get("run.algo", "ddpg-cos"))
    out = {}
    for key, value in config.items():
        section, _, field = key.partition(".")
        if section == "learner" and field in FORMER_DDPG_FIELDS:
            key, section = f"ddpg.{field}", "ddpg"
        if section == "acting" or (section in ALGORITHM_SECTIONS and section != own):
            continue
        out[key] = value
    return out


class Run:
    """One finished run dir's figures."""

    def __init__(self, path):
        self.path = path
        self.config = normalized(flat(tomllib.loads((path / "config.toml").read_text())))
        self.summary = json.loads((path / "summary.json").read_text())
        evals = read_csv(path / "evals.csv")
        if not evals or not {"env_steps", "mean_return"} <= set(evals[0]):
            raise ValueError("evals.csv holds no evaluation of this format")
        self.steps = np.array([float(r["env_steps"]) for r in evals])
        self.returns = np.array([float(r["mean_return"]) for r in evals])
        self.mean_q = np.array([float(r.get("mean_q", "nan")) for r in evals])
        self.discounted = np.array([float(r.get("mean_discounted_return", "nan")) for r in evals])
        compat = path / "compat.csv"
        rows = read_csv(compat) if compat.exists() else []
        self.compat = (np.array([float(r["env_steps"]) for r in rows]), np.array([float(r["cka"]) for r in rows]), np.array([float(r["nbs"]) for r in rows]))
        self.env, self.algo = self.config["run.env"], self.config["run.algo"]
        self.best = float(np.max(self.returns))
        self.group = self.algo


def completed(path):
    """What a run dir's summary.json says of its end: True, False (stopped early, by Ctrl-C or
    SIGTERM) or None (it does not say, or does not read)."""
    try:
        return json.loads((path / "summary.json").read_text()).get("completed")
    except (OSError, ValueError, AttributeError):
        return None


def find_runs(paths):
    """Every finished run dir under `paths`, and warnings for the rest."""
    runs, seen = [], set()
    for root in map(Path, paths):
        if not root.exists():
            warn(f"left out {root}: no such file or folder")
            continue
        candidates = [root] if (root / "config.toml").exists() else sorted(p.parent for p in root.rglob("config.toml") if ".cells" not in p.parts)
        if not candidates:
            warn(f"left out {root}: no run dir (a folder with config.toml) in it")
        for path in candidates:
            if path.resolve() in seen:
                continue
            seen.add(path.resolve())
            if not (path / "summary.json").exists():
                warn(f"left out {path}: not finished (no summary.json)")
                continue
            if completed(path) is False:
                warn(f"left out {path}: stopped before its end (its summary.json says completed = false; `deploy/launch.sh --resume {path}` continues it)")
                continue
            try:
                runs.append(Run(path))
            except (OSError, ValueError, KeyError, tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
                warn(f"left out {path}: not a run dir of this format ({e})")
    label_groups(runs)
    return runs


def label_groups(runs):
    """Names each run's group: its algorithm, and the config fields its (env, algo) runs set
    differently (but seeds and the like)."""
    by_key = {}
    for run in runs:
        by_key.setdefault((run.env, run.algo), []).append(run)
    for members in by_key.values():
        # Keys every member has (older runs lack newer sections), of the sections that act on
        # this algorithm.
        algo = members[0].algo
        shared = set.intersection(*(set(r.config) for r in members)) - PER_RUN
        keys = sorted(k for k in shared if k.split(".")[0] in ("run", "learner", "actor", "gym") or k.startswith(f"{section_of(algo)}."))
        varying = [k for k in keys if len({json.dumps(r.config.get(k), sort_keys=True) for r in members}) > 1]
        for run in members:
            run.varying = {k: run.config.get(k) for k in varying}
            if varying:
                settings = ", ".join(f"{k.split('.')[-1]}={run.config.get(k)}" for k in varying)
                run.group = f"{run.algo} ({settings})"


def groups_of(runs):
    """{env: {group: [runs]}}, in a stable order."""
    out = {}
    for run in sorted(runs, key=lambda r: (r.env, r.group, r.config.get("run.seed", 0))):
        out.setdefault(run.env, {}).setdefault(run.group, []).append(run)
    return out


def aggregate(members):
    """Mean and standard deviation over seeds of the runs' best mean test returns, and the count."""
    best = [r.best for r in members]
    return statistics.fmean(best), (statistics.stdev(best) if len(best) > 1 else 0.0), len(best)


def budgets(runs):
    return sorted({int(r.config.get("run.steps", 0)) for r in runs})


def budget_label(runs):
    """The runs' step budgets, for a figure's title (the paper's is 2e6)."""
    return "/".join(f"{b:.0e}" for b in budgets(runs)) + " env steps"


def runs_of(groups):
    """Every run of the groups."""
    return [r for runs in groups.values() for r in runs]


def write_table(runs, out):
    grouped = groups_of(runs)
    columns = sorted({g for groups in grouped.values() for g in groups})
    lines = [f"# Table I: max mean test return (mean +- std over seeds, n = seeds; paper's value in brackets)", "",
             f"Step budget: {', '.join(f'{b:.0e}' for b in budgets(runs))} env steps (the paper's: 2e6). Not the paper's numbers where the budget differs.", "",
             "| env | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    rows = []
    for env, groups in grouped.items():
        stats = {g: aggregate(m) for g, m in groups.items()}
        top = max(stats, key=lambda g: stats[g][0])
        cells = []
        for g in columns:
            if g not in stats:
                cells.append("-")
                continue
            mean, std, n = stats[g]
            text = f"{mean:.1f} +- {std:.1f} (n={n})"
            if g == top:
                text = f"**{text}**"
            paper = PAPER.get(env, {}).get(groups[g][0].algo) if not groups[g][0].varying else None
            if paper is not None:
                text += f" [{paper:.1f}]"
            cells.append(text)
            rows.append({"env": env, "group": g, "algo": groups[g][0].algo, "mean": mean, "std": std, "seeds": n,
                         "budget": max(int(r.config.get("run.steps", 0)) for r in groups[g]), "paper": "" if paper is None else paper})
        lines.append(f"| {env} | " + " | ".join(cells) + " |")
    (out / "table1.md").write_text("\n".join(lines) + "\n")
    with open(out / "table1.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["env", "group", "algo", "mean", "std", "seeds", "budget", "paper"])
        writer.writeheader()
        writer.writerows(rows)
    return lines


def legend(ax):
    """The axes' legend below them, long group names wrapped."""
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles, [textwrap.fill(label, 55) for label in labels], fontsize="x-small", loc="upper center", bbox_to_anchor=(0.5, -0.15), ncols=2, frameon=False)


def new_figure(title, rows=1):
    fig, axes = plt.subplots(rows, 1, figsize=FIG_SIZE, dpi=DPI, squeeze=False, layout="constrained")
    fig.suptitle(textwrap.fill(title, 80), fontsize="medium")
    return fig, axes[:, 0]


def save(fig, path):
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path.name


def on_grid(members, xs_of, ys_of):
    """The members' curves on the common steps (up to the shortest run): mean, min, max."""
    end = min(xs_of(r)[-1] for r in members)
    grid = np.unique(np.concatenate([xs_of(r)[xs_of(r) <= end] for r in members]))
    ys = np.array([np.interp(grid, xs_of(r), ys_of(r)) for r in members])
    return grid, ys.mean(axis=0), ys.min(axis=0), ys.max(axis=0)


def plot_curves(env, groups, out):
    fig, (ax,) = new_figure(f"{env} at {budget_label(runs_of(groups))}: mean test return (mean over seeds, min-max band)")
    for group, members in groups.items():
        x, mean, lo, hi = on_grid(members, lambda r: r.steps, lambda r: r.returns)
        ax.plot(x, mean, label=f"{group} (n={len(members)})")
        ax.fill_between(x, lo, hi, alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("mean test return")
    legend(ax)
    return save(fig, out / f"curves-{env}.png")


def plot_compat(env, groups, out):
    scored = {g: [r for r in m if len(r.compat[0]) > 0] for g, m in groups.items()}
    scored = {g: m for g, m in scored.items() if m}
    if not scored:
        return None
    fig, axes = new_figure(f"{env} at {budget_label(runs_of(groups))}: actor-critic CKA and NBS (sums over 3 x 3 layer pairs)", rows=2)
    for group, members in scored.items():
        for ax, k, name in ((axes[0], 1, "CKA"), (axes[1], 2, "NBS")):
            x, mean, _, _ = on_grid(members, lambda r: r.compat[0], lambda r, k=k: r.compat[k])
            ax.plot(x, mean, label=group)
            ax.set_ylabel(name)
    axes[1].set_xlabel("env steps")
    legend(axes[1])
    return save(fig, out / f"compat-{env}.png")


def plot_overestimation(env, groups, out):
    fig, (ax,) = new_figure(f"{env} at {budget_label(runs_of(groups))}: critic's mean Q (solid), mean discounted return (dashed)")
    for group, members in groups.items():
        finite = [r for r in members if np.isfinite(r.mean_q).all() and np.isfinite(r.discounted).all()]
        if not finite:
            continue
        x, q, _, _ = on_grid(finite, lambda r: r.steps, lambda r: r.mean_q)
        _, ret, _, _ = on_grid(finite, lambda r: r.steps, lambda r: r.discounted)
        share = [r.summary.get("overestimation_share_above_max") for r in finite]
        share = [s for s in share if isinstance(s, (int, float)) and math.isfinite(s)]
        label = f"{group}" + (f", Q above the max return in {100 * statistics.fmean(share):.0f} % of evaluations" if share else "")
        line, = ax.plot(x, q, label=label)
        ax.plot(x, ret, linestyle="--", color=line.get_color())
    ax.set_xlabel("env steps")
    ax.set_ylabel("discounted return")
    legend(ax)
    return save(fig, out / f"overestimation-{env}.png")


def sensitivity_series(groups):
    """{(algo, field): {setting: [(value, mean best, std best, seeds)]}} for each swept field
    (SWEEPS) that every group of an algorithm sets differently: a series per combination of the
    other fields those groups set differently (a regime; "" where there are none), kept where
    it holds two values or more."""
    by_algo = {}
    for members in groups.values():
        by_algo.setdefault(members[0].algo, []).append(members)
    series = {}
    for algo, sets in by_algo.items():
        for field in SWEEPS:
            if not all(field in m[0].varying for m in sets):
                continue
            lines = {}
            for m in sets:
                setting = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in sorted(m[0].varying.items()) if k != field)
                lines.setdefault(setting, []).append((float(m[0].varying[field]), *aggregate(m)))
            lines = {k: sorted(v) for k, v in lines.items() if len(v) >= 2}
            if lines:
                series[(algo, field)] = lines
    return series


def plot_sensitivity(env, groups, out):
    """A figure per swept field and algorithm, a line per regime (Fig. 9, 10)."""
    names = []
    for (algo, field), lines in sensitivity_series(groups).items():
        short = SWEEPS[field]
        fig, (ax,) = new_figure(f"{env}, {algo} at {budget_label(runs_of(groups))}: best mean test return against {short}, mean +- std over seeds")
        for setting, points in lines.items():
            seeds = sorted({p[3] for p in points})
            label = f"{setting or algo} (seeds per point: {', '.join(map(str, seeds))})"
            ax.errorbar([p[0] for p in points], [p[1] for p in points], yerr=[p[2] for p in points], marker="o", capsize=4, label=label)
        ax.set_xlabel(f"{short} ({field})")
        ax.set_ylabel("best mean test return")
        legend(ax)
        names.append(save(fig, out / f"sensitivity-{env}-{algo}-{short}.png"))
    return names


def plot_throughput(runs, out):
    runs = sorted(runs, key=lambda r: r.path.name)
    fig, axes = new_figure(f"throughput per run at {budget_label(runs)} (whole run, warm-up included)", rows=3)
    labels = [r.path.name for r in runs]
    for ax, key, name in ((axes[0], "env_steps_per_s", "env steps / s"), (axes[1], "updates_per_s", "updates / s"), (axes[2], "mean_policy_lag", "policy lag (updates)")):
        ax.bar(range(len(runs)), [float(r.summary.get(key, float("nan"))) for r in runs])
        ax.set_ylabel(name, fontsize="small")
        ax.set_xticks(range(len(runs)), [] if ax is not axes[2] else labels, rotation=60, ha="right", fontsize=6)
    return save(fig, out / "throughput.png")


def markdown_table_to_html(lines):
    rows = [l for l in lines if l.startswith("| ") and not l.startswith("|---")]
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]

    def cell(text, tag):
        bold = text.startswith("**")
        body = html.escape(text.replace("**", ""))
        return f"<{tag}>{'<b>' + body + '</b>' if bold else body}</{tag}>"

    head = "".join(cell(c, "th") for c in cells[0])
    body = "".join("<tr>" + "".join(cell(c, "td") for c in r) + "</tr>" for r in cells[1:])
    return f"<table><tr>{head}</tr>{body}</table>"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="the report's folder (made if missing)")
    parser.add_argument("runs", nargs="+", help="run dirs, or folders holding run dirs")
    args = parser.parse_args(argv)
    runs = find_runs(args.runs)
    if not runs:
        warn("no finished run dir found: nothing to report")
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = write_table(runs, out)
    images = []
    for env, groups in groups_of(runs).items():
        images.append(plot_curves(env, groups, out))
        images.append(plot_compat(env, groups, out))
        images.append(plot_overestimation(env, groups, out))
        images.extend(plot_sensitivity(env, groups, out))
    images.append(plot_throughput(runs, out))
    images = [i for i in images if i and (out / i).exists()]
    page = ["<!doctype html><html><head><meta charset=\"utf-8\"><title>cocrit report</title>",
            "<style>body{font-family:sans-serif;max-width:60em;margin:auto} table{border-collapse:collapse} td,th{border:1px solid #999;padding:2px 6px;font-size:small}</style></head><body>",
            f"<h1>cocrit report: {len(runs)} runs</h1>", f"<p>{html.escape(table[2])}</p>", markdown_table_to_html(table),
            "<p><a href=\"table1.md\">table1.md</a> <a href=\"table1.csv\">table1.csv</a></p>"]
    page += [f"<h2>{html.escape(i)}</h2><img src=\"{html.escape(i)}\" alt=\"{html.escape(i)}\" width=\"{FIG_SIZE[0] * DPI}\">" for i in images]
    page.append("</body></html>")
    (out / "index.html").write_text("\n".join(page) + "\n")
    print(f"report: {len(runs)} runs, {len(images)} figures: {out / 'index.html'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
