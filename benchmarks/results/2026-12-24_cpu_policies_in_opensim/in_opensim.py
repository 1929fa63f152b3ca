"""Kept policies run on the CPU in their own physics, in the other physics of l2r_jax, and in
OpenSim 4.6 (``ReferenceEnv``, the 2017 env): distance until the fall or 1000 control steps.

    python benchmarks/results/2026-12-24_cpu_policies_in_opensim/in_opensim.py POLICY.npz ... --json out.json
"""

import argparse
import json
import time

import numpy as np

from l2r_jax.envs.task import PHYSICS
from l2r_jax.opensim.reference import ReferenceEnv
from l2r_jax.policy import load_policy
from l2r_jax.run import env_config, make_env, policy_observation, run_episode


class _Ahead:
    """``policy_observation``'s view of a ReferenceEnv course: the obstacles ahead of the pelvis."""

    def __init__(self, obstacles: np.ndarray):
        self.rows = [(x + r, [x, y, r]) for x, y, r in obstacles if r > 0]  # parked slots have r = 0

    def obstacles_ahead(self, pelvis_x: float, n: int):
        return [[x - pelvis_x, y, r] for end, (x, y, r) in sorted(self.rows) if end >= pelvis_x][:n]


def in_opensim(policy, seed: int, steps: int) -> dict:
    config = env_config(policy, max_episode_steps=steps)
    env = ReferenceEnv(
        difficulty=config.difficulty,
        max_obstacles=config.max_obstacles,
        quirks_2017=config.quirks_2017,
        max_episode_steps=steps,
    )
    raw = env.reset(seed=seed)
    course, x0, prev, n, start = _Ahead(env.obstacles), float(raw[1]), raw, 0, time.perf_counter()
    done = False
    while not done:
        action = policy(policy_observation(policy.obs_layout, raw, prev, course))
        for _ in range(config.frame_skip):
            prev = raw
            raw, _, done, info = env.step(action)
            n += 1
            if done:
                break
    return {
        "distance_m": float(raw[1] - x0),
        "steps": n,
        "fell": bool(info["fell"]),
        "wall_s": time.perf_counter() - start,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policies", nargs="+")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--json")
    args = p.parse_args()
    rows = []
    print(
        "| policy | physics trained on | own physics (m, steps) | other physics (m, steps) | OpenSim 4.6 (m, steps) |"
    )
    print("|---|---|---|---|---|")
    for path in args.policies:
        policy = load_policy(path)
        own = env_config(policy).physics
        other = next(p for p in PHYSICS if p != own)
        cpu = {
            ph: run_episode(policy, make_env(policy, max_episode_steps=args.steps, physics=ph), args.seed)
            for ph in (own, other)
        }
        ref = in_opensim(policy, args.seed, args.steps)
        rows.append({"policy": path, "physics": own, "cpu_runner": cpu, "opensim": ref})
        cells = [f"{r['distance_m']:.2f}, {r['steps']}" for r in (cpu[own], cpu[other], ref)]
        print(f"| {path} | {own} | " + " | ".join(cells) + " |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
