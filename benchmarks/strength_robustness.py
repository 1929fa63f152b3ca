"""How exported policies fare in MJX when every muscle's strength is off by a random factor.

    python benchmarks/strength_robustness.py POLICY.npz [POLICY.npz ...] [--sd 0 0.05 0.1] [--episodes 32] [--steps 1000] [--json out.json]

For each policy and each ``--sd``, ``--episodes`` MJX episodes (float32, batched, without
auto-reset) of up to ``--steps`` control steps at the policy's difficulty, in an env whose every
episode multiplies each muscle's max isometric force by its own ``clip(1 + sd * N(0, 1), 0.5,
1.5)`` (``RunEnv``'s ``muscle_strength_sd``, the training lever ``muscle_strength_sd``); sd 0 is the
graded env. A markdown table: mean and min distance (m) and falls. It asks whether a gait that
keeps its distance under such perturbations is one that keeps it in OpenSim
(``benchmarks/transfer.py``), and so whether training under them could help transfer.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import jax
from carry_over import episode_stats, mjx_episodes

from l2r_jax.policy import load_policy


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policies", type=Path, nargs="+")
    p.add_argument("--sd", type=float, nargs="+", default=[0.0, 0.05, 0.1])
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0, help="the episodes' courses and strengths")
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    rows = []
    print(f"MJX on {jax.devices()[0].device_kind}, {args.episodes} episodes of {args.steps} control steps\n")
    print("| policy | strength sd | mean distance (m) | min (m) | falls |")
    print("|---|---:|---:|---:|---:|")
    for path in args.policies:
        policy = load_policy(path)
        for sd in args.sd:
            distance, survived = mjx_episodes(
                policy, args.episodes, 0.0, args.steps, args.seed, difficulty=None, muscle_strength_sd=sd
            )
            r = {"policy": str(path), "sd": sd, **episode_stats(args.steps, distance, survived)}
            rows.append(r)
            print(
                f"| {path} | {sd:g} | {r['distance_mean_m']:.2f} | {r['distance_min_m']:.2f} | "
                f"{r['falls']} of {r['episodes']} |",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps({"device": jax.devices()[0].device_kind, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
