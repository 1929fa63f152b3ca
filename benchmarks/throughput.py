"""Control steps per second of RunEnv: MJX batched over num_envs, and C MuJoCo on one thread.

    python benchmarks/throughput.py                      # CPU-sized sweep, both physics
    python benchmarks/throughput.py --num-envs 4096 16384 32768 --obstacles 16384 --nonfinite-steps 1000000
    python benchmarks/throughput.py --physics mujoco --num-envs 16384 --levers 16384

Every control step is 10 ms of simulated time (``n_substeps`` physics steps), with random
excitations drawn every step, the observation and the reward included. Rows for each
``--physics`` (``EnvConfig.physics``); ``--obstacles N``: also difficulty 2 with 10 obstacles at N
envs; ``--nonfinite-steps S``: count the control steps whose physics went non-finite over S
random-excitation steps at difficulty 2 with 10 obstacles; ``--opensim-steps S``: time OpenSim
(needs ``pip install -e ".[reference]"``). Prints a markdown table; ``--json``
also writes the rows.
"""

from __future__ import annotations

import argparse
import json

import mujoco
from mujoco import mjx
from speed import c_mujoco_rate, device_header, mjx_rate, nonfinite_count, opensim_rate

import l2r_jax
from l2r_jax.envs.task import PHYSICS

LEVERS = [  # (label, RunEnv settings, physics options changed for profiling only)
    ("4 solver iterations (default 8)", dict(solver_iterations=4), {}),
    ("1 solver + 1 line-search iteration", dict(solver_iterations=1, ls_iterations=1), {}),
    ("contacts disabled", {}, dict(disableflags=int(mujoco.mjtDisableBit.mjDSBL_CONTACT))),
    (
        "muscle forces disabled (tendon lengths still computed)",
        {},
        dict(disableflags=int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)),
    ),
    (
        "implicitfast, 2.5 ms: 4 substeps (default Euler, 1.25 ms, 8)",
        {},
        dict(integrator=int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST), timestep=0.0025),
    ),
    (
        "implicitfast, 2.5 ms, and 4 solver iterations",
        dict(solver_iterations=4),
        dict(integrator=int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST), timestep=0.0025),
    ),
    ("difficulty 2, 10 obstacles (40 more contact pairs)", dict(difficulty=2, max_obstacles=10), {}),
    (
        "JAX's default matmul precision (TF32 on H100; default exact float32)",
        dict(physics_precision="default"),
        {},
    ),
]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, nargs="+", default=[1, 16, 128, 1024])
    p.add_argument("--physics", nargs="+", choices=PHYSICS, default=list(PHYSICS))
    p.add_argument("--steps", type=int, default=100, help="control steps per timed call")
    p.add_argument(
        "--obstacles", type=int, default=0, help="num_envs of the difficulty 2, 10 obstacles rows (0: skip)"
    )
    p.add_argument(
        "--levers",
        type=int,
        default=0,
        help="num_envs at which to also time the MuJoCo physics' levers (0: skip)",
    )
    p.add_argument("--only", nargs="+", help="time only the levers whose label contains one of these words")
    p.add_argument(
        "--nonfinite-steps",
        type=int,
        default=0,
        help="control steps of the non-finite count (difficulty 2, 10 obstacles; 0: skip)",
    )
    p.add_argument(
        "--opensim-steps",
        type=int,
        default=0,
        help="also time OpenSim 4.6 (ReferenceEnv, accuracy 1e-3) over this many control steps (0: skip)",
    )
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args()
    name, header = device_header()
    print(header, flush=True)
    rows = []

    def save():  # after every row, so a run cut short keeps what it measured
        if args.json:
            with open(args.json, "w") as f:
                json.dump({"device": name, "rows": rows}, f, indent=2)

    def record(label, cfg, n, **option):
        env = l2r_jax.RunEnv(**cfg)
        if option:  # a physics option changed for profiling only
            for k, v in option.items():
                setattr(env.mj_model.opt, k, v)
            env.mjx_model = mjx.put_model(env.mj_model)
            env.n_substeps = round(env.dt / env.mj_model.opt.timestep)
        rate, compile_s, nonfinite = mjx_rate(env, n, args.steps)
        row = {
            "physics": env.config.physics,
            "config": label,
            "num_envs": n,
            "control_steps_per_s": rate,
            "physics_steps_per_s": rate * env.n_substeps,
            "compile_s": compile_s,
            "nonfinite_fraction": nonfinite,
        }
        rows.append(row)
        save()
        print(
            f"| {env.config.physics} | {label} | {n} | {rate:,.0f} | {rate * env.n_substeps:,.0f} | "
            f"{compile_s:.0f} | {nonfinite:.3f} |",
            flush=True,
        )

    print("\n| physics | config | num_envs | control steps/s | physics steps/s | compile (s) | non-finite |")
    print("|---|---|---|---|---|---|---|", flush=True)
    for physics in args.physics:
        for n in args.num_envs:
            record("difficulty 0 (default)", dict(physics=physics), n)
        if args.obstacles:
            record(
                "difficulty 2, 10 obstacles",
                dict(physics=physics, difficulty=2, max_obstacles=10),
                args.obstacles,
            )
        if args.levers and physics == "mujoco":
            for label, cfg, option in LEVERS:
                if not args.only or any(word in label for word in args.only):
                    record(label, {**cfg, "physics": "mujoco"}, args.levers, **option)
    for physics in args.physics:
        if args.nonfinite_steps:
            n = min(16384, args.nonfinite_steps)
            env = l2r_jax.RunEnv(physics=physics, difficulty=2, max_obstacles=10)
            total, bad = nonfinite_count(env, n, -(-args.nonfinite_steps // n))
            rows.append(
                {
                    "physics": physics,
                    "config": "non-finite count, difficulty 2, 10 obstacles",
                    "num_envs": n,
                    "control_steps": total,
                    "nonfinite_steps": bad,
                }
            )
            save()
            print(
                f"\n{physics}: {bad} of {total:,} random-excitation control steps went non-finite "
                f"({n} envs, difficulty 2, 10 obstacles)",
                flush=True,
            )
        rate = c_mujoco_rate(physics=physics)
        rows.append(
            {
                "physics": physics,
                "config": "C MuJoCo CpuRunEnv, 1 thread",
                "num_envs": 1,
                "control_steps_per_s": rate,
            }
        )
        save()
        print(f"C MuJoCo ({physics}), one thread: {rate:,.0f} control steps/s", flush=True)
    if args.opensim_steps:
        rate = opensim_rate(args.opensim_steps)
        rows.append(
            {
                "physics": "OpenSim 4.6",
                "config": "ReferenceEnv, accuracy 1e-3",
                "num_envs": 1,
                "control_steps_per_s": rate,
            }
        )
        save()
        print(f"OpenSim 4.6 (the original, accuracy 1e-3): {rate:,.0f} control steps/s", flush=True)


if __name__ == "__main__":
    main()
