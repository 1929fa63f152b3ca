"""Timing of the environments: MJX batched, C MuJoCo on one thread and OpenSim (control steps/s)."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

import l2r_jax


def device_header() -> tuple[str, str]:
    """(the default device's name, a line naming it with the backend, jax, mujoco and the host CPU)."""
    import mujoco

    from l2r_jax.training.system import cpu_model

    device = jax.devices()[0]
    name = getattr(device, "device_kind", str(device))
    versions = f"jax {jax.__version__}, mujoco {mujoco.__version__}"
    return name, f"device: {name} ({jax.default_backend()}), {versions}, {cpu_model()}"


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


def c_mujoco_rate(seconds: float = 3.0, physics: str = "opensim"):
    """Single-thread C MuJoCo control steps/s of ``CpuRunEnv`` (observation and reward included)."""
    from l2r_jax.envs.cpu_env import CpuRunEnv

    env = CpuRunEnv(physics=physics)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, done, _ = env.step(rng.uniform(0, 1, 18))
        steps += 1
        if done:
            env.reset(seed=steps)
    return steps / (time.perf_counter() - t0)


def nonfinite_count(env: l2r_jax.RunEnv, num_envs: int, steps: int, seed: int = 0) -> tuple[int, int]:
    """(control steps run, steps whose physics went non-finite) of ``steps`` batched random-excitation
    control steps of ``num_envs`` auto-resetting envs (a non-finite step ends its own episode)."""

    @jax.jit
    def rollout(state, key):
        def body(s, k):
            s = jax.vmap(env.step)(s, jax.random.uniform(k, (num_envs, env.action_size)))
            return s, jnp.sum(s.info["nonfinite_sim"] > 0)

        return jax.lax.scan(body, state, jax.random.split(key, steps))

    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), num_envs))
    _, counts = jax.block_until_ready(rollout(state, jax.random.PRNGKey(seed + 1)))
    return num_envs * steps, int(np.sum(counts))


def opensim_rate(steps: int = 100, accuracy: float = 1e-3) -> float:
    """Control steps/s of OpenSim 4.6 (``ReferenceEnv``, the 2017 semantics at ``accuracy``) under
    random excitations, resetting at each fall."""
    from l2r_jax.opensim.reference import ReferenceEnv

    env, rng = ReferenceEnv(accuracy=accuracy), np.random.default_rng(0)
    env.reset(obstacles=np.zeros((0, 3)))
    t = time.perf_counter()
    for _ in range(steps):
        if env.step(rng.uniform(0, 1, 18))[2]:
            env.reset(obstacles=np.zeros((0, 3)))
    return steps / (time.perf_counter() - t)
