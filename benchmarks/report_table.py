"""The report's results table, reproduced: distance in 500-step test episodes after 0.5M-8M env steps.

    python benchmarks/report_table.py --out runs/report            # the runs in RUNS below
    python benchmarks/report_table.py --out runs/report --run "algo=ppo num_envs=4096" --max-minutes 15

Each ``--run`` (``python train.py`` overrides, see ``train_curves.py``) trains to the largest
budget (or ``--max-minutes``), evaluated at each budget and every ``--eval-every`` env steps
(0: at the budgets only; 32 deterministic episodes of 500 and 1000 control steps on separate
envs). A budget's cell is the first evaluation at or after it (epochs end on whole batches, so
a few % later for PPO): 500-step
distance (m) / steps survived, 1000-step distance, and the training wall time (s, compiling
included). The report's numbers (its own runs, days of OpenSim) are printed beside them.
``--out/results.json`` holds the cells. ``--tabulate RUN_DIR...`` trains nothing and prints the rows
of finished run dirs (one resumed with ``train.py resume=...``, say), named by the dirs. SIGINT or
SIGTERM (``timeout``) stops the run in flight after its epoch, checkpoint and policy files
(``resume=<its run dir>`` continues it), prints its row so far and exits with 128 + the signal's
number; later runs do not start.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from train_curves import evaluations, train_run

from l2r_jax.training import cli, loop

BUDGETS = (500_000, 1_000_000, 2_000_000, 4_000_000, 8_000_000)
# The six presets, then the settings at 256 envs that beat the report at every budget on one H100
# (docs/training.md, "The report's table on one H100"). ppo_report's num_envs must divide its 128 sequences
# per update.
RUNS = (
    "algo=ddpg_report num_envs=1024",
    "algo=ddpg num_envs=1024",
    "algo=naf_report num_envs=1024",
    "algo=naf num_envs=1024",
    "algo=ppo_report num_envs=128",
    "algo=ppo num_envs=4096",
    "algo=ddpg num_envs=256 algo.updates_per_step=8 algo.twin_critics=true algo.alive_bonus=0.02 "
    "algo.ou_sigma_spread=true",
    "algo=naf num_envs=256 algo.updates_per_step=8",
    "algo=ppo num_envs=256 algo.batch_size=64 algo.num_minibatches=4",
)
REPORT = {  # 500-step test episodes, m, by env steps ("<0": below zero)
    "DDPG (state transform)": dict(zip(BUDGETS, (0.37, 2.84, 4.93, 7.34))),
    "PPO": dict(zip(BUDGETS, ("<0", "<0", 0.99, 1.29, 1.07))),
    "NAF": dict(zip(BUDGETS, (0.421, 0.561))),
}


def cells(run_dir: Path, budgets) -> list[dict | None]:
    evals = evaluations(run_dir)
    out = []
    for b in budgets:
        r = next((r for r in evals if r["env_steps"] >= b), None)
        out.append(
            None
            if r is None
            else {
                "env_steps": int(r["env_steps"]),
                "wall_s": r["wall_s"],
                "distance_500": r["eval/distance_m_500"],
                "steps_500": r["eval/steps_500"],
                "distance_1000": r["eval/distance_m_1000"],
            }
        )
    return out


def fmt(c: dict | None) -> str:
    if c is None:
        return "not reached"
    return f"{c['distance_500']:.2f} / {c['steps_500']:.0f} ({c['distance_1000']:.2f}) at {c['wall_s']:.0f} s"


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--run", action="append", help="train.py overrides (default: RUNS)")
    p.add_argument("--budgets", type=int, nargs="+", default=list(BUDGETS))
    p.add_argument(
        "--eval-every", type=int, default=500_000, help="env steps; 0: evaluate at the budgets only"
    )
    p.add_argument("--max-minutes", type=float, default=None, help="stop each run after this much wall time")
    p.add_argument(
        "--tabulate", type=Path, nargs="+", metavar="RUN_DIR", help="print these run dirs' rows; no training"
    )
    args = p.parse_args()
    if args.eval_every < 0 or min(args.budgets) < 1:
        p.error("--eval-every must be >= 0 and --budgets >= 1")
    if args.tabulate and args.run:
        p.error("--tabulate prints finished runs and trains nothing: leave out --run")
    for run_dir in args.tabulate or ():
        if not (run_dir / "metrics.csv").is_file():
            p.error(f"--tabulate: {run_dir} has no metrics.csv (not a run dir)")
    if args.tabulate and len({d.name for d in args.tabulate}) < len(args.tabulate):
        p.error("--tabulate: run dirs of the same name would share a row's name")
    args.out.mkdir(parents=True, exist_ok=True)
    header = " | ".join(f"{b / 1e6:g}M" for b in args.budgets)
    print(f"| run | {header} |\n|---|{'---|' * len(args.budgets)}")
    for name, numbers in REPORT.items():
        print(f"| report: {name} | " + " | ".join(str(numbers.get(b, "")) for b in args.budgets) + " |")
    results = {}

    def record(label: str, run_dir: Path):
        """The run's cells into ``results.json``, and its row."""
        results[label] = cells(run_dir, args.budgets)
        (args.out / "results.json").write_text(json.dumps(results, indent=2))
        print(f"| {label} | " + " | ".join(fmt(c) for c in results[label]) + " |", flush=True)

    for run_dir in args.tabulate or ():
        record(run_dir.name, run_dir)
    if args.tabulate:
        return
    for overrides in args.run or RUNS:
        settings = dict(
            total_steps=max(args.budgets),
            eval_every=args.eval_every or max(args.budgets),
            eval_at=cli._override_value(sorted(args.budgets)),
            checkpoint_every=max(args.budgets),
            eval_episode_steps="[500,1000]",
        )
        if args.max_minutes is not None:
            settings["max_minutes"] = args.max_minutes
        stopped = None
        try:
            run_dir = train_run(overrides, args.out, **settings)
        except loop.TrainingInterrupted as e:
            run_dir, stopped = e.run_dir, e
        record(overrides, run_dir)
        if stopped is not None:
            print(f"report_table.py: {stopped}", file=sys.stderr)
            sys.exit(128 + stopped.signum)


if __name__ == "__main__":
    main()
