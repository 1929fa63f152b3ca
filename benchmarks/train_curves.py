"""Learning curves against wall clock: train, evaluate at intervals, print a table.

    python benchmarks/train_curves.py --out runs/curves --minutes 10 \\
        --run "algo=ddpg num_envs=1024" --run "algo=ddpg num_envs=1024 env.difficulty=2 env.max_obstacles=10"

Each ``--run`` is the overrides of one ``python train.py`` run (composed by ``train.compose``,
so the same keys, presets and checks), trained in ``--out/<name>`` until ``--minutes`` of
training wall time (compiling included), evaluated every ``--eval-every`` env steps on 32
separate envs with the deterministic policy (500- and 1000-step episodes). The table reports,
per run, env steps and env steps/s reached, the best 500-step evaluation distance, and the wall
time at which the 500-step distance first beat the report's best DDPG result (7.34 m after 4M
steps). ``--out/results.json`` holds the rows.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from l2r_jax.training import cli, logs, loop

REPORT_BEST_M = 7.34  # the report's DDPG, 500-step test episode, after 4M steps


def run_name(overrides: str) -> str:
    """A folder name for a run's overrides: ``algo=ddpg num_envs=1024`` -> ``algo-ddpg_num_envs-1024``."""
    return (
        re.sub(r"[^A-Za-z0-9._-]", "_", overrides.strip().replace("=", "-").replace(" ", "_")) or "defaults"
    )


def train_run(overrides: str, out: Path, **settings) -> Path:
    """Train ``python train.py OVERRIDES`` in ``out/<run_name>`` with ``settings`` (TrainConfig keys) on top."""
    fixed = [
        f"run_dir={out / run_name(overrides)}",
        "progress=false",
        "eval_envs=32",
        *(f"{k}={v}" for k, v in settings.items()),
    ]
    return loop.train(cli.compose(overrides.split() + fixed))


def timed_run(overrides: str, out: Path, minutes: float, eval_every: int) -> Path:
    """``train_run`` for ``minutes`` of training (no step limit, no checkpoints), evaluated every
    ``eval_every`` env steps in 500- and 1000-step episodes."""
    return train_run(
        overrides,
        out,
        total_steps=10**12,
        max_minutes=minutes,
        eval_every=eval_every,
        checkpoint_every=10**12,
        eval_episode_steps="[500,1000]",
    )


def evaluations(run_dir: Path) -> list[dict[str, float]]:
    return [r for r in logs.read_metrics(run_dir) if "eval/distance_m_500" in r]


def summarize(overrides: str, run_dir: Path) -> dict:
    rows, evals = logs.read_metrics(run_dir), evaluations(run_dir)
    beat = next((r["wall_s"] for r in evals if r["eval/distance_m_500"] > REPORT_BEST_M), None)
    best = max(evals, key=lambda r: r["eval/distance_m_500"])
    steady = [r["perf/env_steps_per_s"] for r in rows[1:]] or [
        rows[0]["perf/env_steps_per_s"]
    ]  # first: compiling
    return {
        "run": overrides,
        "env_steps": int(rows[-1]["env_steps"]),
        "wall_s": rows[-1]["wall_s"],
        "env_steps_per_s": sorted(steady)[len(steady) // 2],
        "best_distance_500": best["eval/distance_m_500"],
        "best_steps_500": best["eval/steps_500"],
        "best_distance_1000": max(r["eval/distance_m_1000"] for r in evals),
        "beat_report_at_s": beat,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument(
        "--run", action="append", required=True, help='train.py overrides, e.g. "algo=ddpg num_envs=1024"'
    )
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--eval-every", type=int, default=1_000_000)
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    print(
        "| run | env steps | env steps/s (median) | best eval distance, 500 steps (m) | steps survived | "
        "best, 1000 steps (m) | beat 7.34 m at (s) |"
    )
    print("|---|---|---|---|---|---|---|", flush=True)
    for overrides in args.run:
        run_dir = timed_run(overrides, args.out, args.minutes, args.eval_every)
        r = summarize(overrides, run_dir)
        results.append(r)
        (args.out / "results.json").write_text(json.dumps(results, indent=2))
        beat = f"{r['beat_report_at_s']:.0f}" if r["beat_report_at_s"] is not None else "not reached"
        print(
            f"| {overrides} | {r['env_steps']:,} | {r['env_steps_per_s']:,.0f} | {r['best_distance_500']:.2f} | "
            f"{r['best_steps_500']:.0f} | {r['best_distance_1000']:.2f} | {beat} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
