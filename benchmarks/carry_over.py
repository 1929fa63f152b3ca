"""Carry-over of exported policies from MJX (float32, as trained) to C MuJoCo (float64, the CPU runner).

    python benchmarks/carry_over.py POLICY.npz [POLICY.npz ...] [--episodes 16] [--noise 0 0.01] [--json out.json]

At difficulty 0 every episode starts from the same state, so a deterministic evaluation is one
trajectory, and a single replay in another simulator is one more. This runs each policy at
difficulty 0 in both simulators with Gaussian noise of std ``--noise`` added to its excitations
at every agent step (before the env clips them to [0, 1]): ``--episodes`` episodes of
``--steps`` control steps (10 ms) in MJX on the default JAX device (float32,
``l2r_jax.training.evaluate.make_episodes``, the policy in numpy by host callback as in
``benchmarks/eval_policy.py``; float64 with ``JAX_ENABLE_X64=1``) and in C MuJoCo (float64,
``l2r_jax.run.run_episode``). A fall is an episode that ends before ``--steps`` (in MJX a
non-finite simulation also ends one). Noise 0 runs one episode per simulator (all are the same).

One row per policy, noise and simulator: distance (m) mean, sd, min and max, falls, median
control steps survived (``--json`` also keeps each episode's distance and steps). Where the two
simulators' rows agree under noise, a gap between their noise-free episodes is chance (the
gait's sensitivity), not a difference of the simulations.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np
from eval_policy import host_act, policy_env

from l2r_jax import run
from l2r_jax.policy import PolicyFileError, load_policy
from l2r_jax.training.evaluate import make_episodes


def c_mujoco_episodes(policy, episodes: int, noise: float, steps: int, seed: int, difficulty: int | None = 0):
    """(distance m, control steps survived) per episode, C MuJoCo float64, on the graded courses of
    seeds ``seed`` + e at ``difficulty`` (None: the policy's), with ``run.run_episodes``' action noise."""
    envs = [
        run.make_env(policy, difficulty=difficulty, max_episode_steps=steps)
        for _ in range(min(run.BATCH, episodes))
    ]
    return episode_arrays(run.run_episodes(policy, envs, range(seed, seed + episodes), action_noise=noise))


def episode_arrays(results: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(distance m, control steps survived) arrays of ``l2r_jax.run`` episode results."""
    return np.array([r["distance_m"] for r in results]), np.array([r["steps"] for r in results])


def mjx_episodes(
    policy,
    episodes: int,
    noise: float,
    steps: int,
    seed: int,
    difficulty: int | None = 0,
    muscle_strength_sd: float = 0.0,
):
    """(distance m, control steps survived) per episode, MJX (float32; float64 under
    ``JAX_ENABLE_X64=1``), one batch of ``episodes`` at ``difficulty`` (None: the policy's), the
    muscles' strengths randomized per episode with ``muscle_strength_sd`` (``RunEnv``'s)."""
    env, frame_skip = policy_env(
        policy, difficulty=difficulty, max_episode_steps=steps, muscle_strength_sd=muscle_strength_sd
    )
    run_all = make_episodes(env, host_act(policy), episodes, seed, frame_skip, (steps,), action_noise=noise)
    return tuple(np.asarray(x) for x in jax.device_get(run_all(None)[steps]))


def episode_stats(limit: int, distance, steps) -> dict:
    """What this file's and ``transfer.py``'s rows share, of episodes of at most ``limit`` control
    steps (a fall ends one sooner): count, mean and min distance (m), falls, each episode's
    distance and steps."""
    distance = np.asarray(distance, float)  # MJX's are float32
    return {
        "episodes": len(distance),
        "distance_mean_m": float(distance.mean()),
        "distance_min_m": float(distance.min()),
        "falls": int((steps < limit).sum()),
        "distance_m": distance.round(3).tolist(),
        "steps": steps.tolist(),
    }


def row(name: str, noise: float, sim: str, limit: int, distance, steps, wall: float) -> dict:
    """The table's and JSON's row: ``episode_stats`` and the distances' sd and max, median steps."""
    return {
        "policy": name,
        "noise": noise,
        "sim": sim,
        **episode_stats(limit, distance, steps),
        "distance_sd_m": float(distance.std()),
        "distance_max_m": float(distance.max()),
        "steps_median": float(np.median(steps)),
        "wall_s": wall,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policies", type=Path, nargs="+")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--noise", type=float, nargs="+", default=[0.0, 0.01], help="std of the excitation noise")
    p.add_argument("--steps", type=int, default=1000, help="control steps per episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    if args.episodes < 1 or args.steps < 1 or not all(n >= 0 for n in args.noise):
        p.error("--episodes and --steps must be >= 1 and --noise >= 0")
    policies = []
    for path in args.policies:  # all loaded before any runs, so that a bad file stops it at once
        try:
            policies.append((path, load_policy(path)))
        except (OSError, PolicyFileError) as e:
            p.error(str(e))
    device = jax.devices()[0].device_kind
    mjx_dtype = "float64" if jax.config.jax_enable_x64 else "float32"  # JAX_ENABLE_X64=1: MJX in float64
    print(f"MJX on {device}; C MuJoCo on the host; difficulty 0, {args.steps}-step episodes\n")
    print(
        "| policy | noise | sim | episodes | distance mean (m) | sd | min | max | falls | median steps | wall (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for path, policy in policies:
        name = f"{path.parent.name}/{path.name}"
        for noise in args.noise:
            n = args.episodes if noise > 0 else 1
            for sim, episodes in (
                (f"MJX {mjx_dtype}", mjx_episodes),
                ("C MuJoCo float64", c_mujoco_episodes),
            ):
                t = time.perf_counter()
                result = episodes(policy, n, noise, args.steps, args.seed)
                r = {
                    **row(name, noise, sim, args.steps, *result, time.perf_counter() - t),
                    "mjx_device": device,
                }
                rows.append(r)
                print(
                    f"| {name} | {noise:g} | {sim} | {n} | {r['distance_mean_m']:.2f} | {r['distance_sd_m']:.2f} | "
                    f"{r['distance_min_m']:.2f} | {r['distance_max_m']:.2f} | {r['falls']} | "
                    f"{r['steps_median']:.0f} | {r['wall_s']:.0f} |",
                    flush=True,
                )
                if args.json:
                    args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
