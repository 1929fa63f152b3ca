"""Data-parallel scaling: training env steps/s and time to a target distance on 1, 2, 4, 8 devices.

    python benchmarks/scaling.py --out runs/scaling --devices 1 2 4 8 --envs-per-device 1024 --minutes 5
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python benchmarks/scaling.py --out /tmp/s \\
        --devices 1 2 --envs-per-device 8 --minutes 1 --algo ddpg_report     # CPU, as a check

Each row is one ``train.py`` run of ``--algo`` with ``num_devices=n`` and ``num_envs = n *
--envs-per-device`` (weak scaling: each device keeps its share), stopped after ``--minutes``
(compiling included), evaluated every ``--eval-every`` env steps. Columns: median env steps/s
after the first epoch, scaling efficiency (rate / (n * rate on the first row's devices / its
n)), and the wall time at which the 500-step evaluation distance first reached ``--target``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
from train_curves import evaluations, summarize, timed_run


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4, 8])
    p.add_argument("--envs-per-device", type=int, default=1024)
    p.add_argument("--algo", default="ddpg")
    p.add_argument("--minutes", type=float, default=5.0)
    p.add_argument("--eval-every", type=int, default=1_000_000)
    p.add_argument("--target", type=float, default=5.0, help="500-step evaluation distance, m")
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"{jax.device_count()} x {jax.devices()[0].device_kind}")
    print(
        "| devices | num_envs | env steps | env steps/s (median) | efficiency | best 500-step distance (m) | "
        f"{args.target:g} m at (s) |\n|---|---|---|---|---|---|---|",
        flush=True,
    )
    rows, base = [], None
    for n in args.devices:
        overrides = f"algo={args.algo} num_envs={n * args.envs_per_device} num_devices={n}"
        run_dir = timed_run(overrides, args.out, args.minutes, args.eval_every)
        r = summarize(overrides, run_dir)
        reached = next(
            (e["wall_s"] for e in evaluations(run_dir) if e["eval/distance_m_500"] >= args.target), None
        )
        base = base or (r["env_steps_per_s"] / n)
        r.update(devices=n, efficiency=r["env_steps_per_s"] / (n * base), target_at_s=reached)
        rows.append(r)
        (args.out / "results.json").write_text(json.dumps(rows, indent=2))
        at = f"{reached:.0f}" if reached is not None else "not reached"
        print(
            f"| {n} | {n * args.envs_per_device:,} | {r['env_steps']:,} | {r['env_steps_per_s']:,.0f} | "
            f"{r['efficiency']:.2f} | {r['best_distance_500']:.2f} | {at} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
