"""Shared, session-scoped environments and compiled functions (JAX compiles slowly on CPU)."""

import os
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import pytest
from brax.envs.base import Env, State

import l2r_jax
from l2r_jax.opensim import original

NUM_ENVS = 8
# tests/multidevice needs several devices, fixed when JAX starts: test_parallel.py runs it in a subprocess.
collect_ignore = [] if os.environ.get("L2R_MULTIDEVICE") else ["multidevice"]


class Compiled:
    """An env with its jitted batched reset/step and a jitted single-env rollout."""

    def __init__(self, env):
        self.env = env
        self.reset = jax.jit(jax.vmap(env.reset))
        self.step = jax.jit(jax.vmap(env.step))

        def rollout(state, actions):  # actions: [T, 18]
            def body(s, a):
                s = env.step(s, a)
                return s, s

            return jax.lax.scan(body, state, actions)

        self.rollout = jax.jit(rollout)

    def reset_batch(self, seed=0, n=NUM_ENVS):
        return self.reset(jax.random.split(jax.random.PRNGKey(seed), n))


@pytest.fixture(scope="session", autouse=True)
def compile_cache(tmp_path_factory):
    """A persistent XLA cache for the whole session (one per pytest-xdist worker), shared with the
    subprocesses and notebook kernels run with ``cache_env``, so that a program compiles once per
    worker (unless it holds host callbacks)."""
    path = tmp_path_factory.mktemp("xla_cache")
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return path


@pytest.fixture(scope="session")
def cache_env(compile_cache):
    """Environment variables for a subprocess that shares ``compile_cache``."""
    return {
        **os.environ,
        "JAX_COMPILATION_CACHE_DIR": str(compile_cache),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    }


@pytest.fixture(scope="session")
def flat():
    """Difficulty 0, the default env."""
    return Compiled(l2r_jax.RunEnv())


@pytest.fixture(scope="session")
def flat_no_reset():
    return Compiled(l2r_jax.RunEnv(auto_reset=False))


@pytest.fixture(scope="session")
def round2():
    """Round 2 of the challenge: difficulty 2, 10 obstacles, 2017 quirks."""
    return Compiled(l2r_jax.RunEnv(difficulty=2, max_obstacles=10))


@pytest.fixture(scope="session")
def osim_path():
    """The original gait9dof18musc.osim (``python -m l2r_jax.opensim.original`` fetches it; .ci/run does)."""
    path = original.cached_path()
    if not path.is_file():
        pytest.skip(
            f"original model not found at {path}: run `python -m l2r_jax.opensim.original` or set L2R_OSIM"
        )
    return path


def run_files(run_dir):
    """Every file under a run directory, by relative path, with its bytes."""
    return {p.relative_to(run_dir): p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}


def zeros_action(n=NUM_ENVS):
    return jnp.zeros((n, 18))


class Bandit(Env):
    """One-step episodes: observation all ones, reward -sum((a - 0.7)^2). A problem with a
    known answer (the best action is 0.7) for the training loops, without MJX; ``config``,
    ``auto_reset`` and ``dt`` as ``RunEnv``'s, so that the driver and brax accept it in its place."""

    backend = "none"
    dt = 0.01  # s, one control step
    observation_size = 3
    action_size = 2

    def __init__(self, observation_size=3, action_size=2, auto_reset=True):
        self.observation_size, self.action_size = observation_size, action_size
        self.auto_reset, self.config = auto_reset, SimpleNamespace(max_episode_steps=1)

    def reset(self, rng):
        del rng
        zero, obs = jnp.zeros(()), jnp.ones(self.observation_size)
        return State(
            None, obs, zero, zero, {"reward/progress": zero}, {"truncation": zero, "terminal_obs": obs}
        )

    def step(self, state, action):
        r = -jnp.sum((action - 0.7) ** 2)
        return state.replace(reward=r, done=jnp.ones(()), metrics={"reward/progress": r})


@pytest.fixture(scope="session")
def bandit():
    return Bandit()
