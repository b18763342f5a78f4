"""deploy/experiments/report.py on fabricated run dirs: the table's aggregation, the figures as
PNGs of the expected size, index.html's links, and run dirs left out with a warning."""

import contextlib
import csv
import io
import json
import struct
import sys
import tempfile
import unittest
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import report  # noqa: E402


def fabricate(root, name, env, algo, seed, returns, lam=0.7, steps=30000, compat=True, learner=""):
    run = root / name
    run.mkdir(parents=True)
    (run / "config.toml").write_text(f'[run]\nenv = "{env}"\nalgo = "{algo}"\nseed = {seed}\nsteps = {steps}\n[learner]\ncompat_lambda = {lam}\n{learner}')
    with open(run / "evals.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "updates", "mean_return", "std_return", "episodes", "mean_q", "mean_discounted_return", "overestimation_ratio"])
        for k, r in enumerate(returns):
            w.writerow([10000 * (k + 1), 9000 * (k + 1), r, 1.0, 10, r / 50, r / 60, 0.2])
    if compat:
        with open(run / "compat.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["env_steps", "updates", "samples", "seconds", "cka", "nbs"])
            for k in range(len(returns)):
                w.writerow([10000 * (k + 1), 0, 100, 0.1, 1.0 + k, 2.0 + k])
    (run / "summary.json").write_text(json.dumps({"env_steps_per_s": 300.0 + seed, "updates_per_s": 250.0, "mean_policy_lag": 1.5, "overestimation_share_above_max": 0.25}))
    return run


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", path
    return struct.unpack(">II", data[16:24])


class ReportTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.root = Path(self.tmp.name) / "runs"
        # DDPG and DDPG-COS on the swing-up, 3 and 2 seeds; a lambda sweep of DDPG-COS on
        # half_cheetah; an unfinished run and a run dir of another format.
        for seed, returns in enumerate([[1, 5, 3], [2, 4, 8], [0, 6, 6]]):
            fabricate(self.root / "swingup", f"ddpg-s{seed}", "inverted_pendulum_swingup", "ddpg", seed, returns)
        for seed, returns in enumerate([[10, 20, 30], [12, 16, 14]]):
            fabricate(self.root / "swingup", f"cos-s{seed}", "inverted_pendulum_swingup", "ddpg-cos", seed, returns, compat=False)
        for lam, returns in [(0.1, [5, 9]), (0.4, [7, 11]), (0.7, [6, 13])]:
            fabricate(self.root / "sweep", f"cos-l{lam}", "half_cheetah", "ddpg-cos", 0, returns, lam=lam)
        unfinished = fabricate(self.root / "swingup", "ddpg-s9", "inverted_pendulum_swingup", "ddpg", 9, [100])
        (unfinished / "summary.json").unlink()
        stopped = fabricate(self.root / "swingup", "ddpg-s7", "inverted_pendulum_swingup", "ddpg", 7, [100])
        (stopped / "summary.json").write_text(json.dumps({"completed": False}))
        other = fabricate(self.root / "swingup", "odd", "inverted_pendulum_swingup", "ddpg", 8, [100])
        (other / "evals.csv").write_text("step,score\n1,2\n")
        self.out = Path(self.tmp.name) / "report"
        errors = io.StringIO()
        with contextlib.redirect_stderr(errors):
            self.status = report.main(["--out", str(self.out), str(self.root)])
        self.errors = errors.getvalue()

    def tearDown(self):
        self.tmp.cleanup()

    def test_the_table_takes_each_runs_best_then_mean_and_std_over_seeds(self):
        self.assertEqual(self.status, 0)
        with open(self.out / "table1.csv", newline="") as f:
            rows = {(r["env"], r["group"]): r for r in csv.DictReader(f)}
        ddpg = rows[("inverted_pendulum_swingup", "ddpg")]
        # Best per run: 5, 8, 6: mean 6.333, sample std 1.528.
        self.assertAlmostEqual(float(ddpg["mean"]), 19 / 3, places=6)
        self.assertAlmostEqual(float(ddpg["std"]), 1.5275252, places=5)
        self.assertEqual((ddpg["seeds"], ddpg["budget"], ddpg["paper"]), ("3", "30000", "824.24"))
        cos = rows[("inverted_pendulum_swingup", "ddpg-cos")]
        self.assertEqual((float(cos["mean"]), cos["seeds"]), (23.0, "2"))
        self.assertIn(("half_cheetah", "ddpg-cos (compat_lambda=0.1)"), rows, "a sweep's runs are groups of their own")
        md = (self.out / "table1.md").read_text()
        self.assertIn("**23.0 +- 9.9 (n=2)** [854.5]", md, "the best per env in bold, the paper's value beside")
        self.assertIn("3e+04 env steps", md)

    def test_every_figure_is_a_png_of_the_expected_size_and_index_links_only_what_exists(self):
        expected = {"curves-inverted_pendulum_swingup.png", "curves-half_cheetah.png", "compat-inverted_pendulum_swingup.png", "compat-half_cheetah.png",
                    "overestimation-inverted_pendulum_swingup.png", "overestimation-half_cheetah.png", "sensitivity-half_cheetah-ddpg-cos-lambda.png", "throughput.png"}
        written = {p.name for p in self.out.glob("*.png")}
        self.assertEqual(written, expected)
        for name in written:
            self.assertEqual(png_size(self.out / name), (800, 500), name)
        page = (self.out / "index.html").read_text()
        links = [part.split('"')[0] for part in page.split('src="')[1:]] + [part.split('"')[0] for part in page.split('href="')[1:]]
        self.assertEqual(set(links), expected | {"table1.md", "table1.csv"})
        self.assertTrue(all((self.out / link).exists() for link in links))

    def test_unfinished_and_foreign_run_dirs_are_named_and_left_out(self):
        self.assertIn("ddpg-s9: not finished (no summary.json)", self.errors)
        self.assertIn("ddpg-s7: stopped before its end (its summary.json says completed = false", self.errors)
        self.assertIn("odd: not a run dir of this format", self.errors)
        errors = io.StringIO()
        with contextlib.redirect_stderr(errors):
            self.assertEqual(report.main(["--out", str(self.out), str(self.root / "nowhere")]), 2)
        self.assertIn("no such file or folder", errors.getvalue())


class SensitivityTest(unittest.TestCase):
    def test_a_sweep_in_two_regimes_is_a_line_per_regime(self):
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp) / "runs"
            for regime, lam, seed, returns in [("mean", 0.1, 0, [4, 8]), ("mean", 0.1, 1, [2, 6]), ("mean", 0.7, 0, [9, 3]),
                                               ("sum", 0.1, 0, [1, 1]), ("sum", 0.4, 0, [5, 2]), ("sum", 0.7, 0, [7, 7]), ("sum", 0.7, 1, [3, 9])]:
                fabricate(root, f"cos-{regime}-l{lam}-s{seed}", "half_cheetah", "ddpg-cos", seed, returns, lam=lam, learner=f'energy_reduction = "{regime}"\n')
            groups = report.groups_of(report.find_runs([str(root)]))["half_cheetah"]
            self.assertEqual(report.budget_label(report.runs_of(groups)), "3e+04 env steps", "every figure's title names the budget")
            series = report.sensitivity_series(groups)
            # Best per run, then mean and sample std over seeds per (regime, lambda).
            self.assertEqual(series, {("ddpg-cos", "ddpg.compat_lambda"): {
                "energy_reduction=mean": [(0.1, 7.0, 1.4142135623730951, 2), (0.7, 9.0, 0.0, 1)],
                "energy_reduction=sum": [(0.1, 1.0, 0.0, 1), (0.4, 5.0, 0.0, 1), (0.7, 8.0, 1.4142135623730951, 2)]}})
            out = Path(tmp) / "report"
            with contextlib.redirect_stderr(io.StringIO()):
                self.assertEqual(report.main(["--out", str(out), str(root)]), 0)
            self.assertEqual(png_size(out / "sensitivity-half_cheetah-ddpg-cos-lambda.png"), (800, 500))


if __name__ == "__main__":
    unittest.main()
