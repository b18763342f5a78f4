"""deploy/experiments/table.py on fabricated run dirs: each group's mean and standard deviation
of the keys asked for, blanks where no run has a key, unfinished runs left out."""

import contextlib
import io
import json
import sys
import tempfile
import unittest
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import table  # noqa: E402


def run_table(*args):
    out = io.StringIO()
    saved, sys.argv = sys.argv, ["table.py", *args]
    try:
        with contextlib.redirect_stdout(out):
            table.main()
    finally:
        sys.argv = saved
    return out.getvalue().splitlines()


class TableTest(unittest.TestCase):
    def test_groups_show_the_mean_and_spread_of_each_key(self):
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            for name, best, rate in [("ppo-s0", 100.0, 10.0), ("ppo-s1", 300.0, 30.0), ("a2c-s0", -5.0, 7.0)]:
                (root / name).mkdir()
                (root / name / "summary.json").write_text(json.dumps({"best_mean_test_return": best, "updates_per_s": rate}))
            (root / "ppo-s2").mkdir()  # unfinished: no summary.json
            lines = run_table("--keys", "best_mean_test_return,updates_per_s,missing", f"ppo={root}/ppo-s*", f"a2c={root}/a2c-s*")
        self.assertEqual(lines[0], "| group | runs | best_mean_test_return | updates_per_s | missing |")
        # mean 200, sample standard deviation sqrt(2 * 100^2) = 141.4; 20 and 14.14
        self.assertEqual(lines[2], "| ppo | 2 | 200 ± 141 | 20 ± 14.1 |  |")
        self.assertEqual(lines[3], "| a2c | 1 | -5 | 7 |  |")


if __name__ == "__main__":
    unittest.main()
