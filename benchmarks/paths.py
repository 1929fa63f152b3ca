"""What a muscle path costs under MJX: the polynomial paths against MuJoCo's spatial tendons.

    python benchmarks/paths.py [--num-envs 256 4096] [--json out.json]

Both give each muscle's length, lengthening speed and the generalized force of a tension along it,
batched over ``num_envs`` random poses of the leg coordinates:

- ``polynomial``: ``paths.lengths_and_arms`` (the ``opensim`` physics; moment arms are exact
  derivatives), lengthening as arms times speeds, forces by ``paths.generalized_forces``;
- ``mjx tendons``: ``mjx.tendon`` on the ``mujoco`` physics' model (sites and wrapping cylinders),
  after the body kinematics both need anyway; lengthening as ``ten_J @ qvel``, forces as
  ``ten_J.T @ tension``.

How close each is to OpenSim's moment arms is the fidelity report's (``python -m l2r_jax.fidelity``).
Prints a markdown table of microseconds per call and per env.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from l2r_jax.envs import model as mdl
from l2r_jax.physics import paths
from l2r_jax.physics.step import Physics


def best_time(fn, *args, repeats: int = 20) -> float:
    """Fastest wall time (s) of ``fn(*args)`` over ``repeats`` calls, after one compiling call."""
    jax.block_until_ready(fn(*args))
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, nargs="+", default=[256, 4096])
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args()

    m_osim, m_mj = mdl.build(physics="opensim"), mdl.build(physics="mujoco")
    phys = Physics.from_model(m_osim)
    layout = mdl.layout(m_mj)
    leg_qpos, leg_qvel = layout.qpos[3:], layout.qvel[3:]  # LEG_JOINTS, the paths' coordinate order
    mx = mjx.put_model(m_mj)
    d0 = mjx.make_data(mx)
    qpos0 = jnp.asarray(m_mj.qpos0, jnp.float32)

    def polynomial(q_leg, qd_leg, tension):
        length, arms = paths.lengths_and_arms(jnp, phys.paths, q_leg)
        lengthening = -jnp.sum(arms * qd_leg[..., phys.paths.variable], axis=-1)
        return length, lengthening, paths.generalized_forces(jnp, phys.paths, tension, arms)

    def kinematics(q_leg):
        d = d0.replace(qpos=qpos0.at[leg_qpos].set(q_leg))
        return mjx.com_pos(mx, mjx.kinematics(mx, d))

    def tendons(d, qd_leg, tension):
        d = mjx.tendon(mx, d)
        qvel = jnp.zeros(m_mj.nv, jnp.float32).at[leg_qvel].set(qd_leg)
        jacobian = d._impl.ten_J  # (ntendon, nv); mjx 3.17 keeps it among the implementation's fields
        return d.ten_length, jacobian @ qvel, jacobian.T @ tension

    rows = []
    print(
        f"Device: {jax.devices()[0].device_kind} ({jax.default_backend()}), jax {jax.__version__}, "
        f"mujoco {mujoco.__version__}, float32\n"
    )
    print("| paths | num_envs | us per call | us per env |")
    print("|---|---:|---:|---:|")
    for n in args.num_envs:
        rng = np.random.default_rng(0)
        q_leg = jnp.asarray(rng.uniform(-0.8, 0.8, (n, 6)), jnp.float32)
        qd_leg = jnp.asarray(rng.normal(0.0, 3.0, (n, 6)), jnp.float32)
        tension = jnp.asarray(rng.uniform(0.0, 2000.0, (n, 18)), jnp.float32)
        d = jax.block_until_ready(jax.jit(jax.vmap(kinematics))(q_leg))
        for label, fn, call_args in (
            ("polynomial", polynomial, (q_leg, qd_leg, tension)),
            ("mjx tendons", tendons, (d, qd_leg, tension)),
        ):
            seconds = best_time(jax.jit(jax.vmap(fn)), *call_args)
            rows.append(
                {"paths": label, "num_envs": n, "us_per_call": seconds * 1e6, "us_per_env": seconds * 1e6 / n}
            )
            print(f"| {label} | {n} | {seconds * 1e6:,.0f} | {seconds * 1e6 / n:.3f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": jax.devices()[0].device_kind, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
