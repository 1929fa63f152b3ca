"""Transfer of exported policies to the challenge's simulator: MJX, C MuJoCo and OpenSim 4.6.

    python benchmarks/transfer.py POLICY.npz [POLICY.npz ...] [--episodes 8] [--steps 1000] [--noise 0.01] [--jobs 2] [--json out.json]

For each policy, ``--episodes`` episodes of up to ``--steps`` control steps (10 ms)
at the policy's difficulty (``--difficulty`` to change it), in three simulators: MJX on the
default JAX device (float32, batched; ``l2r_jax.training.evaluate.make_episodes`` with the
policy in numpy, ``benchmarks/eval_policy.py``), C MuJoCo (``l2r_jax.run.run_episodes``, the
physics the policy was trained on) and OpenSim 4.6 (``l2r_jax.run.opensim_episodes``, the 2017
env itself, ``--jobs`` processes). C MuJoCo and OpenSim run the graded courses of seeds
``--seed`` + e; MJX the evaluation's courses drawn from ``--seed`` (at difficulty 0 every course is
the same). The policy is deterministic; ``--noise`` adds N(0, sd^2) to its excitations at every
agent step in all three (MJX: the evaluation's ``action_noise``; C MuJoCo and OpenSim:
``l2r_jax.run``'s, drawn from each episode's seed), which turns the copies of difficulty 0 into
samples of how robust the gait is. A fall is an episode that ends before ``--steps``.

One row per policy and simulator: mean and min distance (m), falls, mean control steps, wall
time, and on the OpenSim row the ratios of mean distances OpenSim / MJX (what a policy trained in
MJX keeps in the grader's simulator) and OpenSim / C MuJoCo (the same physics in float64: a
marginally stable gait can fall at another step in float32 MJX than in either float64 simulator).
Needs the ``reference`` extra (OpenSim 4.6, Python 3.11).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
from carry_over import c_mujoco_episodes, episode_arrays, episode_stats, mjx_episodes

from l2r_jax import run
from l2r_jax.policy import PolicyFileError, load_policy


def opensim_episodes(path, episodes: int, noise: float, steps: int, seed: int, difficulty, jobs: int):
    """(distance m, control steps survived) per episode, OpenSim 4.6, as ``c_mujoco_episodes``."""
    seeds = range(seed, seed + episodes)
    return episode_arrays(
        run.opensim_episodes(path, seeds, jobs, None, noise, difficulty=difficulty, max_episode_steps=steps)
    )


def row(
    name: str, trained_on: str, sim: str, noise: float, steps: int, distance, survived, wall: float
) -> dict:
    """The table's and JSON's row: ``episode_stats`` and the mean of the steps survived."""
    return {
        "policy": name,
        "trained_on": trained_on,
        "sim": sim,
        "noise": noise,
        **episode_stats(steps, distance, survived),
        "steps_mean": float(survived.mean()),
        "wall_s": round(wall, 1),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policies", type=Path, nargs="+")
    p.add_argument("--episodes", type=int, default=8)
    p.add_argument("--steps", type=int, default=1000, help="control steps per episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--difficulty", type=int, choices=(0, 1, 2), help="default: each policy's")
    p.add_argument("--jobs", type=int, default=2, help="OpenSim processes (default 2)")
    p.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help="sd of Gaussian noise on the excitations in every simulator (default 0); > 0 makes the "
        "episodes of difficulty 0 samples instead of copies",
    )
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    if args.episodes < 1 or args.steps < 1 or args.jobs < 1:
        p.error("--episodes, --steps and --jobs must be >= 1")
    if not 0 <= args.noise <= 1:
        p.error(f"--noise must be in [0, 1], got {args.noise}")
    policies = []
    for path in args.policies:  # all loaded before any runs, so that a bad file stops it at once
        try:
            policies.append((path, load_policy(path)))
        except (OSError, PolicyFileError) as e:
            p.error(f"{path}: {e}")
    print(
        f"MJX on {jax.devices()[0].device_kind}; C MuJoCo and OpenSim 4.6 on the host; {args.steps}-step "
        f"episodes; excitation noise sd {args.noise:g}\n"
    )
    print(
        "| policy | trained on | sim | episodes | distance mean (m) | min | falls | steps mean | wall (s) "
        "| OpenSim / MJX | OpenSim / C MuJoCo |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for path, policy in policies:
        trained_on = run.env_config(policy).physics
        common = (args.episodes, args.noise, args.steps, args.seed, args.difficulty)
        sims = (
            ("mjx", lambda: mjx_episodes(policy, *common)),
            ("c_mujoco", lambda: c_mujoco_episodes(policy, *common)),
            ("opensim", lambda: opensim_episodes(path, *common, args.jobs)),
        )
        mine = []
        for sim, episodes in sims:
            t0 = time.perf_counter()
            distance, survived = episodes()
            mine.append(
                row(
                    str(path),
                    trained_on,
                    sim,
                    args.noise,
                    args.steps,
                    distance,
                    survived,
                    time.perf_counter() - t0,
                )
            )
        means = [r["distance_mean_m"] for r in mine]
        ratios = [means[2] / m if m > 0 else None for m in means[:2]]
        for r in mine:
            r["opensim_over_mjx"], r["opensim_over_c_mujoco"] = ratios
            cells = ["" if r["sim"] != "opensim" or x is None else f"{x:.2f}" for x in ratios]
            print(
                f"| {r['policy']} | {trained_on} | {r['sim']} | {r['episodes']} | {r['distance_mean_m']:.2f} | "
                f"{r['distance_min_m']:.2f} | {r['falls']} | {r['steps_mean']:.0f} | {r['wall_s']:.0f} | "
                f"{cells[0]} | {cells[1]} |",
                flush=True,
            )
        rows += mine
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
