"""Timing of the environments: MJX batched, and C MuJoCo on one thread (control steps/s)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import l2r_jax
from l2r_jax import model as mdl


def mjx_rate(env: l2r_jax.RunEnv, num_envs: int, steps: int, repeats: int = 3):
    """(control steps/s, compile s, fraction of envs non-finite) of a jitted scan of ``steps`` batched steps."""
    @jax.jit
    def rollout(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (num_envs, env.action_size))
            s = jax.vmap(env.step)(s, a)
            return s, s.done
        return jax.lax.scan(body, state, jax.random.split(key, steps))

    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), num_envs))
    t = time.perf_counter()
    state, done = jax.block_until_ready(rollout(state, jax.random.PRNGKey(1)))
    compile_s = time.perf_counter() - t
    best = np.inf
    for r in range(repeats):
        t = time.perf_counter()
        state, done = jax.block_until_ready(rollout(state, jax.random.PRNGKey(2 + r)))
        best = min(best, time.perf_counter() - t)
    nonfinite = float(jnp.mean(state.info["nonfinite_sim"]))
    return num_envs * steps / best, compile_s, nonfinite


def c_mujoco_rate(seconds: float = 3.0):
    """Single-thread C MuJoCo control steps/s of the same MJCF, ligaments in numpy."""
    m = mdl.build(0)
    lay = mdl.layout(m)
    ligaments = mdl.LigamentReader(lay)
    d = mujoco.MjData(m)
    n_sub = round(0.01 / m.opt.timestep)
    rng = np.random.default_rng(0)
    steps, t0 = 0, time.perf_counter()
    mujoco.mj_resetDataKeyframe(m, d, 0)
    while time.perf_counter() - t0 < seconds:
        mdl.control_step(m, d, ligaments, rng.uniform(0, 1, m.nu), n_sub)
        steps += 1
        if d.qpos[lay.qpos[2]] < 0.65:
            mujoco.mj_resetDataKeyframe(m, d, 0)
    return steps / (time.perf_counter() - t0)
