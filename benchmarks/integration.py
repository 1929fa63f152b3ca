"""How the OpenSim-like physics integrates: each choice of ``l2r_jax.physics.step`` against OpenSim 4.6.

    python benchmarks/integration.py [--json out.json]      # needs pip install -e ".[reference]"

1. Integration choices (C MuJoCo, float64): the physics step, the Newton iterations of the
   implicit fiber step and the reset transient's duration, each changed from the defaults alone,
   measured as the fidelity report measures (``l2r_jax.opensim.fidelity``: open-loop replays of its
   patterns from the 2017 reset against ``ReferenceEnv``).
2. Numerical stability per physics step: the largest growth of a 1e-10 rad perturbation of the
   pelvis tilt over 12 runs (4 seeds x random, bang-bang and full excitation, until the fall),
   as the MuJoCo physics' timestep table measured it.

Prints markdown tables.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from l2r_jax.envs import model as mdl
from l2r_jax.envs.cpu_env import CpuRunEnv
from l2r_jax.envs.task import CONTROL_DT, FALL_HEIGHT
from l2r_jax.opensim import fidelity
from l2r_jax.opensim.reference import ReferenceEnv
from l2r_jax.physics.step import NEWTON_ITERATIONS, TIMESTEP, TRANSIENT_SECONDS, Physics

CHOICES = [  # (label, timestep s, Newton iterations, transient s)
    ("defaults", TIMESTEP, NEWTON_ITERATIONS, TRANSIENT_SECONDS),
    ("1 Newton iteration", TIMESTEP, 1, TRANSIENT_SECONDS),
    ("3 Newton iterations", TIMESTEP, 3, TRANSIENT_SECONDS),
    ("no reset transient", TIMESTEP, NEWTON_ITERATIONS, 0.0),
    ("reset transient 0.2 ms", TIMESTEP, NEWTON_ITERATIONS, 2e-4),
    ("reset transient 1 ms", TIMESTEP, NEWTON_ITERATIONS, 1e-3),
    ("physics step 1.25 ms", 1.25e-3, NEWTON_ITERATIONS, TRANSIENT_SECONDS),
    ("physics step 2 ms", 2e-3, NEWTON_ITERATIONS, TRANSIENT_SECONDS),
    ("physics step 10/3 ms", 1e-2 / 3, NEWTON_ITERATIONS, TRANSIENT_SECONDS),
    ("physics step 5 ms", 5e-3, NEWTON_ITERATIONS, TRANSIENT_SECONDS),
]
TIMESTEPS = (1.25e-3, 2e-3, 2.5e-3, 1e-2 / 3, 5e-3)


def make_env(timestep, newton_iterations, transient_seconds) -> CpuRunEnv:
    env = CpuRunEnv(timestep=timestep)
    env.stepper = mdl.OpenSimStepper(
        env.model,
        env.layout,
        Physics.from_model(
            env.model, newton_iterations=newton_iterations, transient_seconds=transient_seconds
        ),
    )
    return env


def choice_rows(references: dict) -> list[dict]:
    steps = round(fidelity.REPLAY_SECONDS / CONTROL_DT)
    rows = []
    for label, timestep, newton, transient in CHOICES:
        env = make_env(timestep, newton, transient)
        errors = {
            name: fidelity.compare_replays(
                references[name], fidelity.replay(env, pattern, fidelity._seed(name), steps)
            )
            for name, pattern in fidelity.patterns().items()
        }
        zero, ref_zero = errors["constant 0"], references["constant 0"]
        row = {
            "choice": label,
            "timestep_s": env.model.opt.timestep,
            "newton_iterations": newton,
            "transient_s": transient,
            "worst_angle_rms_deg_0.3s": max(e["angle_rms_deg_0.3s"] for e in errors.values()),
            "worst_angle_rms_deg_1.0s": max(e["angle_rms_deg_1.0s"] for e in errors.values()),
            "zero_fall_s": zero["fall_s"],
            "reference_zero_fall_s": ref_zero["fall_s"],
            "zero_fall_x_error_m": abs(zero["fall_x_m"] - float(ref_zero["obs"][-1, 1]))
            if zero["fall_x_m"] is not None
            else None,
        }
        rows.append(row)
        print(
            f"| {label} | {row['timestep_s'] * 1e3:g} | {newton} | {transient * 1e3:g} | "
            f"{row['worst_angle_rms_deg_0.3s']:.2f} | {row['worst_angle_rms_deg_1.0s']:.2f} | "
            f"{row['zero_fall_s']} ({row['reference_zero_fall_s']}) | "
            f"{row['zero_fall_x_error_m'] if row['zero_fall_x_error_m'] is None else round(row['zero_fall_x_error_m'], 3)} |",
            flush=True,
        )
    return rows


def growth(timestep: float, seeds=range(4), steps: int = 200) -> float:
    """Largest |q' - q| (rad or m) before a fall, q' perturbed by 1e-10 rad of pelvis tilt at the reset."""
    worst = 0.0
    pair = [CpuRunEnv(timestep=timestep), CpuRunEnv(timestep=timestep)]
    tilt = pair[0].layout.qpos[0]
    for seed in seeds:
        for kind in ("random", "bang-bang", "full"):
            rng = np.random.default_rng(seed)
            for env in pair:
                env.reset(seed=seed)
            pair[1].data.qpos[tilt] += 1e-10
            for _ in range(steps):
                u = {
                    "random": rng.uniform(0, 1, 18),
                    "bang-bang": (rng.uniform(0, 1, 18) > 0.5).astype(float),
                    "full": np.ones(18),
                }[kind]
                outs = [env.step(u) for env in pair]
                if any(not np.all(np.isfinite(env.data.qpos)) for env in pair):
                    return np.inf
                worst = max(worst, float(np.abs(pair[0].data.qpos - pair[1].data.qpos).max()))
                if any(o[0][2] < FALL_HEIGHT or o[2] for o in outs):
                    break
    return worst


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args()
    ref_env = ReferenceEnv()
    steps = round(fidelity.REPLAY_SECONDS / CONTROL_DT)
    references = {
        name: fidelity.replay(ref_env, pattern, fidelity._seed(name), steps)
        for name, pattern in fidelity.patterns().items()
    }
    print(
        "| choice | physics step (ms) | Newton iterations | reset transient (ms) | worst angle RMS 0.3 s (deg) | "
        "worst 1.0 s (deg) | zero-excitation fall (OpenSim) (s) | pelvis x error at that fall (m) |"
    )
    print("|---|---|---|---|---|---|---|---|", flush=True)
    rows = choice_rows(references)
    print(
        "\n| physics step (ms) | largest growth of a 1e-10 rad perturbation (rad or m) |\n|---|---|",
        flush=True,
    )
    stability = []
    for h in TIMESTEPS:
        g = growth(h)
        stability.append({"timestep_s": h, "largest_growth": g})
        print(f"| {h * 1e3:g} | {g:.1e} |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"choices": rows, "stability": stability}, f, indent=2)


if __name__ == "__main__":
    main()
