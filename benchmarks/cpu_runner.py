"""Control steps/s of the CPU runner (``l2r_jax.run``) on one core, policy forward included.

    python benchmarks/cpu_runner.py [--seconds 3] [--repeats 3] [--core 0] [--physics opensim] [--json out.json]

Runs ``run_episodes`` (C MuJoCo ``CpuRunEnv`` + observation layout + numpy MLP, resets included)
with a random policy for each configuration, one episode at a time and ``--batch`` side by side
(``python -m l2r_jax.run --episodes N`` runs up to 64), without and with video rendering, against the
target of 5,000 control steps/s; then profiles one control step of one env: the physics steps,
observation, layout transform and policy forward, in microseconds. No JAX is imported.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

from l2r_jax import render  # (first: picks a headless GL backend)
from l2r_jax.envs.task import OBS_LAYOUTS, PHYSICS
from l2r_jax.policy import load_policy, save_policy
from l2r_jax.run import BATCH, make_env, policy_observation, run_episode, run_episodes
from l2r_jax.training.system import cpu_model

TARGET = 5000.0  # control steps/s
HIDDEN = (256, 256)  # DDPG's larger actor; layer norm on


def random_policy(
    path, obs_layout: str, difficulty: int, max_obstacles: int, frame_skip: int, physics: str, seed: int = 0
):
    """A layer-normed relu MLP with small random weights (stands ~1.3 s before falling)."""
    rng = np.random.default_rng(seed)
    sizes = (OBS_LAYOUTS[obs_layout], *HIDDEN, 18)
    layers = [(rng.normal(0, 0.3 / np.sqrt(a), (a, b)), np.zeros(b)) for a, b in zip(sizes[:-1], sizes[1:])]
    layers[-1] = (layers[-1][0], np.full(18, -2.2))
    norms = [(np.ones(h), np.zeros(h)) for h in HIDDEN]
    save_policy(
        path,
        layers,
        layer_norms=norms,
        algo="random",
        obs_layout=obs_layout,
        activation="relu",
        output="sigmoid",
        env={
            "difficulty": difficulty,
            "max_obstacles": max_obstacles,
            "quirks_2017": True,
            "frame_skip": frame_skip,
            "max_episode_steps": 1000,
            "physics": physics,
        },
    )
    return load_policy(path)


def rate(policy, seconds: float, batch: int, video: str | None = None) -> dict:
    """Control steps/s of back-to-back episodes (seeds 0, 1, ...) for about ``seconds``: one at a
    time (with ``video``, each rendered) or ``batch`` side by side (``run_episodes``)."""
    envs = [make_env(policy) for _ in range(batch)]
    steps = episodes = frames = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if video:
            callback = render.EpisodeVideo(envs[0].model, video, every=2)
            try:
                steps += run_episode(policy, envs[0], episodes, callback=callback)["steps"]
            finally:
                callback.close()
                frames += callback.frames
            episodes += 1
        else:
            seeds = range(episodes, episodes + 4 * batch)
            steps += sum(r["steps"] for r in run_episodes(policy, envs, seeds))
            episodes += len(seeds)
    wall = time.perf_counter() - t0
    return {
        "control_steps_per_s": steps / wall,
        "episodes": episodes,
        "control_steps": steps,
        "mean_episode_steps": steps / episodes,
        "frames": frames,
        "batch": batch,
    }


def _us(fn, n: int, repeats: int = 5) -> float:
    """Best of ``repeats`` means over ``n`` calls (us)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t) / n)
    return best * 1e6


def profile(policy, n: int = 500) -> list[tuple[str, float]]:
    """(component, us per control step) at a state 50 control steps into an episode, one env."""
    env = make_env(policy)
    raw = env.reset(seed=0)
    for _ in range(50):
        raw, *_ = env.step(policy(policy_observation(policy.obs_layout, raw, raw, env)))
    m = env.model
    d = mujoco.MjData(m)  # a copy to step without moving the env
    action = np.full(18, 0.1)
    copy_only = _us(lambda: mujoco.mj_copyData(d, m, env.data), n)
    observe = _us(env._observe, n)
    transform = _us(lambda: policy_observation("transformed57", raw, raw, env), n)
    obs = policy_observation(policy.obs_layout, raw, raw, env)
    forward = _us(lambda: policy(obs), n)

    def one_step():  # CpuRunEnv.step from this state, restored each call
        mujoco.mj_copyData(d, m, env.data)
        env.data, saved = d, env.data
        try:
            env.step(action)
        finally:
            env.data = saved

    whole = _us(one_step, n // 4) - copy_only
    return [
        ("observation (41, numpy)", observe),
        (f"CpuRunEnv.step in all ({env.n_substeps} physics steps)", whole),
        ("transformed57 layout (numpy), per agent step", transform),
        (
            f"policy forward {OBS_LAYOUTS[policy.obs_layout]}-{'-'.join(map(str, HIDDEN))}-18, per agent step",
            forward,
        ),
    ]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3.0, help="per configuration and repeat")
    p.add_argument(
        "--repeats", type=int, default=3, help="keep the fastest of these runs (other load only slows)"
    )
    p.add_argument("--core", type=int, default=None, help="CPU core to pin to (default: the first allowed)")
    p.add_argument("--physics", choices=PHYSICS, default="opensim")
    p.add_argument("--batch", type=int, default=BATCH, help="episodes side by side in the batched rows")
    p.add_argument("--json", help="also write the rows here")
    args = p.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0)) if args.core is None else args.core
        os.sched_setaffinity(0, {core})
    else:
        core = None
    configs = [  # (label, layout, difficulty, max_obstacles, frame_skip, batch, video)
        ("raw41, difficulty 0", "raw41", 0, 3, 1, 1, False),
        (f"raw41, difficulty 0, {args.batch} side by side", "raw41", 0, 3, 1, args.batch, False),
        (
            f"raw41, difficulty 0, frame skip 4, {args.batch} side by side",
            "raw41",
            0,
            3,
            4,
            args.batch,
            False,
        ),
        (
            f"transformed57, difficulty 2, 10 obstacles, {args.batch} side by side",
            "transformed57",
            2,
            10,
            1,
            args.batch,
            False,
        ),
        (
            "transformed57, difficulty 2, 10 obstacles + mp4 640x360 every 2nd step",
            "transformed57",
            2,
            10,
            1,
            1,
            True,
        ),
    ]
    rows = []
    print(
        f"CPU runner, 1 core (core {core}) of {cpu_model()}, mujoco {mujoco.__version__}, numpy {np.__version__}; "
        f"{args.physics} physics; policy MLP {'x'.join(map(str, HIDDEN))} + layer norm; target {TARGET:.0f} steps/s\n"
    )
    print("| configuration | control steps/s | x target | episodes (mean steps) |")
    print("|---|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        for label, layout, difficulty, max_obstacles, frame_skip, batch, video in configs:
            policy = random_policy(
                Path(tmp) / "policy.npz", layout, difficulty, max_obstacles, frame_skip, args.physics
            )
            if video and (why := render.probe()) is not None:
                print(f"| {label} | skipped: {why} | | |")
                continue
            r = max(
                (
                    rate(policy, args.seconds, batch, str(Path(tmp) / "video.mp4") if video else None)
                    for _ in range(1 if video else args.repeats)
                ),
                key=lambda r: r["control_steps_per_s"],
            )
            rows.append({"config": label, **r})
            print(
                f"| {label} | {r['control_steps_per_s']:,.0f} | {r['control_steps_per_s'] / TARGET:.2f} | "
                f"{r['episodes']} ({r['mean_episode_steps']:.0f}) |",
                flush=True,
            )
        policy = random_policy(Path(tmp) / "policy.npz", "transformed57", 2, 10, 1, args.physics)
        parts = profile(policy)
    print("\nWhere one env's control step goes (transformed57, difficulty 2, 10 obstacles, frame skip 1):\n")
    print("| component | us per control step | steps/s were it all |")
    print("|---|---:|---:|")
    for name, us in parts:
        print(f"| {name} | {us:.1f} | {1e6 / us:,.0f} |")
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "core": core,
                    "target": TARGET,
                    "physics": args.physics,
                    "rows": rows,
                    "profile_us": dict(parts),
                },
                indent=2,
            )
        )
    assert "jax" not in sys.modules, "the CPU runner imported JAX"
    return 0


if __name__ == "__main__":
    sys.exit(main())
