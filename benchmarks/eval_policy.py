"""An exported policy evaluated in MJX on the default device, as training evaluates, per physics precision.

    python benchmarks/eval_policy.py runs/.../policy.npz [--envs 32] [--precisions float32 default]

Runs ``l2r_jax.training.evaluate`` (the training evaluation: ``--envs`` envs from the courses of
``--seed``, 500- and 1000-control-step episodes) on the policy file's env settings, with the
policy itself evaluated by ``l2r_jax.policy`` in numpy (a host callback), so that only the
simulation differs from the CPU runner (``python -m l2r_jax.run``). One row per
``physics_precision`` (docs/throughput.md, "Precision and several GPUs"); ``--json`` also writes the rows.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from l2r_jax.envs.wrappers import make_env
from l2r_jax.policy import load_policy
from l2r_jax.run import env_config
from l2r_jax.training.evaluate import make_evaluate


def host_act(policy):
    """``act(params, obs)`` for ``make_evaluate``: the numpy policy on the host, batched by vmap."""

    def act(_, obs):
        out = jax.ShapeDtypeStruct(obs.shape[:-1] + (policy.action_size,), jnp.float32)
        return jax.pure_callback(policy, out, obs, vmap_method="expand_dims")

    return act


def policy_env(policy, physics_precision: str = "float32", muscle_strength_sd: float = 0.0, **settings):
    """(MJX env without auto-reset, frame skip) of ``policy``'s env (``run.env_config``; ``settings``
    such as ``difficulty`` or ``max_episode_steps`` override its file's), its muscles' strengths
    randomized per episode with ``muscle_strength_sd`` (``RunEnv``'s)."""
    config = env_config(policy, physics_precision=physics_precision, **settings)
    return make_env(config, auto_reset=False, muscle_strength_sd=muscle_strength_sd), config.frame_skip


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy", type=Path)
    p.add_argument("--envs", type=int, default=32)
    p.add_argument("--seed", type=int, default=12345, help="courses (training's eval_seed by default)")
    p.add_argument("--precisions", nargs="+", default=["float32", "default"])
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    policy = load_policy(args.policy)
    rows = []
    print(f"{args.policy} on {jax.devices()[0].device_kind}, {args.envs} envs\n")
    print(
        "| physics_precision | distance, 500 steps (m) | steps survived | distance, 1000 steps (m) | steps survived "
        "| wall (s) |"
    )
    print("|---|---|---|---|---|---|")
    for precision in args.precisions:
        env, frame_skip = policy_env(policy, precision)
        evaluate = make_evaluate(env, host_act(policy), args.envs, args.seed, frame_skip, (500, 1000))
        t = time.perf_counter()
        m = {k: float(v) for k, v in jax.device_get(evaluate(None)).items()}
        rows.append(
            {
                "physics_precision": precision,
                "device": jax.devices()[0].device_kind,
                **m,
                "wall_s": time.perf_counter() - t,
            }
        )
        print(
            f"| {precision} | {m['eval/distance_m_500']:.2f} | {m['eval/steps_500']:.0f} | "
            f"{m['eval/distance_m_1000']:.2f} | {m['eval/steps_1000']:.0f} | {rows[-1]['wall_s']:.0f} |",
            flush=True,
        )
        if args.json:
            args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
