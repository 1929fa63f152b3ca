"""benchmarks/report_table.py --tabulate: the report's table from run dirs, without training."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
HEADER = "env_steps,wall_s,perf/env_steps_per_s,eval/distance_m_500,eval/steps_500,eval/distance_m_1000\n"


def tabulate(*args):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "benchmarks/report_table.py", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True)


def test_a_budgets_cell_is_the_first_evaluation_at_or_after_it(tmp_path):
    run = tmp_path / "seed0"
    run.mkdir()
    (run / "metrics.csv").write_text(HEADER + "100,10,5,1.5,80,1.5\n"  # evaluated at 100
                                     "150,15,5,,,\n"                  # not evaluated
                                     "250,25,5,2.0,500,3.0\n")        # the first evaluation after 200
    out = tabulate("--out", str(tmp_path / "out"), "--budgets", "100", "200", "400", "--tabulate", str(run))
    assert out.returncode == 0, out.stderr
    assert "| seed0 | 1.50 / 80 (1.50) at 10 s | 2.00 / 500 (3.00) at 25 s | not reached |" in out.stdout
    assert "| report: DDPG (state transform) |" in out.stdout
    cells = json.loads((tmp_path / "out" / "results.json").read_text())["seed0"]
    assert [c and c["env_steps"] for c in cells] == [100, 250, None]


def test_a_dir_without_metrics_is_refused(tmp_path):
    out = tabulate("--out", str(tmp_path / "out"), "--tabulate", str(tmp_path))
    assert out.returncode == 2
    assert "has no metrics.csv (not a run dir)" in out.stderr
    assert not (tmp_path / "out" / "results.json").exists()
