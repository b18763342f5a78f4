"""deploy/experiments/compare.py on fabricated run dirs: the metrics' closed forms, finished runs
only by default, and `--until`'s common range, which unfinished runs evaluated that far join."""

import contextlib
import io
import itertools
import sys
from fractions import Fraction
import tempfile
import unittest
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import compare  # noqa: E402


def run_compare(*args):
    out = io.StringIO()
    saved, sys.argv = sys.argv, ["compare.py", *args]
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            compare.main()
    finally:
        sys.argv = saved
    return out.getvalue().splitlines()


def fabricate(root, name, points, finished, stopped=False):
    run = root / name
    run.mkdir()
    rows = "".join(f"{steps},{ret}\n" for steps, ret in points)
    (run / "evals.csv").write_text("env_steps,mean_return\n" + rows)
    if finished:
        (run / "summary.json").write_text("{}")
    if stopped:  # Ctrl-C or SIGTERM: a summary that says so
        (run / "summary.json").write_text('{"completed": false}')


class CompareTest(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.root = Path(self.tmp.name)
        fabricate(self.root, "a-s0", [(0, 0.0), (1000, 10.0), (2000, 20.0)], finished=True)
        fabricate(self.root, "b-s0", [(0, 2.0), (1000, 4.0)], finished=False)  # cut off after 1000
        fabricate(self.root, "b-s1", [(0, 6.0)], finished=False)  # cut off before 1000
        fabricate(self.root, "c-s0", [(0, 50.0), (1000, 90.0), (2000, 95.0)], finished=False, stopped=True)

    def tearDown(self):
        self.tmp.cleanup()

    def test_whole_runs_use_every_evaluation_of_finished_runs_only(self):
        lines = run_compare(f"a={self.root}/a-*")
        # area: (1000 * (0 + 10) / 2 + 1000 * (10 + 20) / 2) / 2000 = 10; last five: mean of 0, 10, 20
        self.assertEqual(lines[2], "| a | a-s0 | 20.0 | 10.0 | 10.0 |")
        with self.assertRaises(SystemExit):
            run_compare(f"b={self.root}/b-*")  # no b run finished
        with self.assertRaises(SystemExit):
            run_compare(f"c={self.root}/c-*")  # stopped early: its summary says so

    def test_until_cuts_the_curves_and_takes_unfinished_runs_evaluated_that_far(self):
        lines = run_compare("--until", "1000", f"a={self.root}/a-*", f"b={self.root}/b-*")
        self.assertEqual(lines[2:4], ["| a | a-s0 | 10.0 | 5.0 | 5.0 |", "| b | b-s0 | 4.0 | 3.0 | 3.0 |"])
        self.assertEqual(len([l for l in lines if "| b-s1 |" in l]), 0)
        # one run a side: the only other split is the swap, as extreme, so p = 1
        self.assertIn("| b − a | auc | -2.0 | 1.000 |", lines)

    def test_until_refuses_what_is_not_a_positive_step_count(self):
        for bad in (["--until"], ["--until", "x"], ["--until", "0"]):
            with self.assertRaises(SystemExit) as exit:
                run_compare(*bad, f"a={self.root}/a-*")
            self.assertEqual(exit.exception.code, 2)
        with self.assertRaises(SystemExit):
            run_compare("--until", "3000", f"a={self.root}/a-*")  # evaluated to 2000 only



class PermutationTest(unittest.TestCase):
    def exact_p(self, a, b):
        """The same test in exact rational arithmetic, every split enumerated."""
        pooled = [Fraction(str(x)) for x in a + b]
        gap = lambda chosen: abs(sum(chosen) / len(a) - (sum(pooled) - sum(chosen)) / len(b))
        splits = list(itertools.combinations(pooled, len(a)))
        observed = gap(pooled[:len(a)])
        return Fraction(sum(gap(s) >= observed for s in splits), len(splits))

    def test_the_observed_split_counts_though_sums_in_another_order_round_differently(self):
        # Best returns of the lambda sweep: in floating point the observed difference of means
        # is 1601.5166666666664 one way and ...646 the other, and p came out 0.
        a, b = [8506.4, 8778.5, 8541.1], [8504.0, 5510.3]
        self.assertEqual(compare.permutation_p(a, b), 0.1)
        self.assertEqual(compare.permutation_p(a, b), float(self.exact_p(a, b)))
        for a, b in [([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]), ([0.1, 0.2, 0.3, 0.4], [0.3, 0.2, 0.5]), ([7.0, 7.0], [7.0, 7.0, 7.0])]:
            self.assertEqual(compare.permutation_p(a, b), float(self.exact_p(a, b)), (a, b))


if __name__ == "__main__":
    unittest.main()
