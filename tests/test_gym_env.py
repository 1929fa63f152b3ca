"""The Gymnasium env ``L2R-v0`` over the CPU simulation."""

import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from l2r_jax.envs.cpu_env import CpuRunEnv  # noqa: E402
from l2r_jax.envs.obstacles import obstacles_2017  # noqa: E402
from l2r_jax.gym_env import ENV_ID, L2REnv  # noqa: E402  (registers L2R-v0)

ROOT = Path(__file__).resolve().parent.parent
# subprocess.run forks and execs at once: safe, though JAX (once initialized) warns of any fork.
pytestmark = pytest.mark.filterwarnings("ignore:os.fork\\(\\) was called:RuntimeWarning")
INFINITE_BOUNDS = "A Box observation space m"  # check_env's note on (-inf, inf) observation bounds


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {
            "difficulty": 2,
            "max_obstacles": 10,
            "obs_layout": "transformed57",
            "quirks_2017": False,
            "frame_skip": 4,
        },
    ],
)
def test_passes_the_env_checker(kwargs):
    env = gym.make("L2R-v0", **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)  # rendering: test_renders_rgb_array
    other = [str(w.message) for w in caught if INFINITE_BOUNDS not in str(w.message)]
    assert not other, other
    env.close()


def test_registration_passes_the_settings():
    assert ENV_ID == "L2R-v0" and gym.spec(ENV_ID).entry_point == "l2r_jax.gym_env:L2REnv"
    env = gym.make(
        "L2R-v0",
        difficulty=2,
        max_obstacles=10,
        quirks_2017=False,
        obs_layout="transformed57",
        frame_skip=2,
        episode_steps=500,
    )
    assert isinstance(env.unwrapped, L2REnv)
    sim = env.unwrapped.sim
    assert (sim.config.difficulty, sim.config.max_obstacles, sim.config.quirks_2017) == (2, 10, False)
    assert sim.config.max_episode_steps == 500 and env.unwrapped.frame_skip == 2
    assert env.observation_space.shape == (57,) and env.observation_space.dtype == np.float32
    assert (
        env.action_space.shape == (18,)
        and (env.action_space.low == 0).all()
        and (env.action_space.high == 1).all()
    )
    assert env.unwrapped.metadata["render_fps"] == 50
    with pytest.raises(ValueError, match="obs_layout"):
        gym.make("L2R-v0", obs_layout="raw42")


def test_reset_seed_is_the_graded_course_and_matches_the_cpu_env():
    env = gym.make("L2R-v0", difficulty=2, max_obstacles=10)
    obs, info = env.reset(seed=3)
    obstacles, (left, right) = obstacles_2017(3, 2, 10)
    np.testing.assert_allclose(obs[36:41], np.float32([left, right, *obstacles[0]]))
    cpu = CpuRunEnv(difficulty=2, max_obstacles=10)
    np.testing.assert_allclose(obs, cpu.reset(seed=3).astype(np.float32))
    action = np.random.default_rng(0).uniform(0, 1, 18).astype(np.float32)
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(action)
        expected, expected_reward, _, _ = cpu.step(action)
    np.testing.assert_array_equal(obs, expected.astype(np.float32))
    assert reward == expected_reward and info["course_seed"] == 3 and info["steps"] == 5
    options = {"obstacles": [[2.0, 0.0, 0.1]], "strength": [0.7, 0.9]}
    obs, info = env.reset(options=options)
    np.testing.assert_allclose(obs[36:41], [0.7, 0.9, 2.0, 0.0, 0.1], rtol=1e-6)


def test_terminated_on_a_fall_and_truncated_at_the_step_limit():
    env = gym.make("L2R-v0", frame_skip=3)
    env.reset(seed=0)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(np.zeros(18, np.float32))
        steps += 1
    assert terminated and not truncated and info["fell"] and steps < 100
    env = gym.make("L2R-v0", frame_skip=3, episode_steps=7)
    env.reset(seed=0)
    ends = [env.step(np.full(18, 0.1, np.float32))[2:4] for _ in range(3)]
    assert ends == [(False, False), (False, False), (False, True)]  # 3 + 3 + 1 control steps
    assert env.unwrapped.sim.steps == 7


RENDER_SCRIPT = """
import sys
import numpy as np
from l2r_jax import render
why = render.probe()
if why is not None:
    print("SKIP " + why)
    sys.exit(0)
import gymnasium as gym
from gymnasium.utils.env_checker import check_env
import l2r_jax.gym_env
env = gym.make("L2R-v0", render_mode="rgb_array", width=160, height=120)
check_env(env.unwrapped)  # with its render checks
env.reset(seed=1)
first = env.render()
for _ in range(10):
    env.step(np.full(18, 0.3, np.float32))
frame = env.render()
env.close()
assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8, frame.shape
assert frame.std() > 5 and not np.array_equal(first, frame)
loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "brax", "flax"))
assert not loaded, loaded
print("ok")
"""


def test_renders_rgb_array_without_jax():
    """In a fresh process: the headless GL backend is chosen before mujoco loads (see l2r_jax.render)."""
    r = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(RENDER_SCRIPT)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    if r.stdout.startswith("SKIP "):
        pytest.skip(f"no OpenGL backend renders here: {r.stdout[5:].strip()}")
    assert r.stdout.strip().endswith("ok")
