"""benchmarks/report_table.py: --tabulate's table from run dirs (no training), and its default runs."""

import json
import sys
from pathlib import Path

import pytest
import report_table  # benchmarks/report_table.py (benchmarks/ is on pytest's pythonpath)

from l2r_jax.agents import ddpg, naf, ppo
from l2r_jax.training import cli

ROOT = Path(__file__).resolve().parent.parent
HEADER = "env_steps,wall_s,perf/env_steps_per_s,eval/distance_m_500,eval/steps_500,eval/distance_m_1000\n"


def run_dir(path, rows="100,10,5,1.5,80,1.5\n"):
    """A run dir whose metrics.csv holds ``rows`` (env steps, wall s, env steps/s, evaluation)."""
    path.mkdir(parents=True)
    (path / "metrics.csv").write_text(HEADER + rows)
    return str(path)


@pytest.fixture
def tabulate(monkeypatch, capsys):
    """Run ``report_table.py ARGS`` in this process: (exit status, stdout, stderr)."""

    def run(*args):
        monkeypatch.setattr(sys, "argv", ["report_table.py", *args])
        try:
            report_table.main()
            code = 0
        except SystemExit as e:
            code = e.code
        out = capsys.readouterr()
        return code, out.out, out.err

    return run


def test_a_budgets_cell_is_the_first_evaluation_at_or_after_it(tmp_path, tabulate):
    run = run_dir(
        tmp_path / "seed0",
        "100,10,5,1.5,80,1.5\n"  # evaluated at 100
        "150,15,5,,,\n"  # not evaluated
        "250,25,5,2.0,500,3.0\n",
    )  # the first evaluation after 200
    code, out, err = tabulate(
        "--out", str(tmp_path / "out"), "--budgets", "100", "200", "400", "--tabulate", run
    )
    assert code == 0, err
    assert "| seed0 | 1.50 / 80 (1.50) at 10 s | 2.00 / 500 (3.00) at 25 s | not reached |" in out
    assert "| report: DDPG (state transform) |" in out
    cells = json.loads((tmp_path / "out" / "results.json").read_text())["seed0"]
    assert [c and c["env_steps"] for c in cells] == [100, 250, None]


@pytest.mark.parametrize(
    "args, message",
    [
        (
            lambda tmp: ["--tabulate", run_dir(tmp / "a" / "seed0"), str(tmp / "a")],
            "has no metrics.csv (not a run dir)",
        ),
        (
            lambda tmp: ["--tabulate", run_dir(tmp / "a" / "seed0"), run_dir(tmp / "b" / "seed0")],
            "run dirs of the same name would share a row's name",
        ),
        (
            lambda tmp: ["--run", "algo=ddpg", "--tabulate", run_dir(tmp / "a" / "seed0")],
            "trains nothing: leave out --run",
        ),
    ],
    ids=["not a run dir", "same names", "with --run"],
)
def test_bad_arguments_are_refused_before_anything_is_written(tmp_path, tabulate, args, message):
    code, out, err = tabulate("--out", str(tmp_path / "out"), *args(tmp_path))
    assert code == 2
    assert message in err
    assert "| run |" not in out  # no table begun
    assert not (tmp_path / "out").exists()


def test_the_default_runs_are_valid_train_commands():
    """Each of RUNS (report_table.py without --run) composes into a TrainConfig that train.py accepts."""
    algos = {type(cli.compose(run.split()).algo) for run in report_table.RUNS}
    assert algos == {ddpg.DDPGConfig, naf.NAFConfig, ppo.PPOConfig}
