"""CpuRunEnv: the same task on plain C MuJoCo, without JAX."""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import NUM_ENVS

from l2r_jax.envs import model as mdl
from l2r_jax.envs.cpu_env import CpuRunEnv, step_many
from l2r_jax.envs.obstacles import obstacles_2017
from l2r_jax.envs.task import observation, reward
from l2r_jax.physics.step import PENDING_IMPULSE


def test_imports_no_jax():  # system: the CPU runner's benchmark names the host CPU with it
    code = "import sys, l2r_jax.envs.cpu_env, l2r_jax.training.system; assert 'jax' not in sys.modules, 'jax imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).parent.parent)


def test_follows_the_mjx_env_on_a_graded_course(round2):
    obstacles, strength = obstacles_2017(3, 2, 10)
    cpu = CpuRunEnv(difficulty=2, max_obstacles=10)
    obs_cpu = [cpu.reset(seed=3)]
    actions = np.random.default_rng(0).uniform(0, 1, (20, 18)).astype(np.float32)
    rewards_cpu = []
    for a in actions:
        obs, r, done, _ = cpu.step(a)
        obs_cpu.append(obs)
        rewards_cpu.append(r)
        assert not done
    state = jax.jit(round2.env.reset)(jax.random.PRNGKey(0), obstacles, strength)
    np.testing.assert_allclose(obs_cpu[0], state.obs, atol=1e-5)
    # test_env's batched step, on copies of this env: one program fewer to compile
    batch = jax.tree.map(lambda x: jnp.broadcast_to(x, (NUM_ENVS, *jnp.shape(x))), state)
    mjx, rewards_mjx = [], []
    for a in actions[:10]:
        batch = round2.step(batch, jnp.broadcast_to(a, (NUM_ENVS, 18)))
        mjx.append(np.asarray(batch.obs[0]))
        rewards_mjx.append(float(batch.reward[0]))
    # float64 here, float32 in MJX: positions agree to 2 mm / 2 mrad, velocities to 0.2 (rad or m)/s.
    velocity = np.zeros(41, bool)
    velocity[[3, 4, 5, *range(12, 18), 20, 21]] = True
    cpu, mjx = np.array(obs_cpu[1:11]), np.array(mjx)
    np.testing.assert_allclose(cpu[:, ~velocity], mjx[:, ~velocity], atol=2e-3)
    np.testing.assert_allclose(cpu[:, velocity], mjx[:, velocity], atol=0.2)
    np.testing.assert_allclose(rewards_cpu[:10], rewards_mjx, atol=1e-4)


@pytest.mark.parametrize("physics", ["opensim", "mujoco"])
def test_strength_and_radius_follow_the_course(physics):
    env = CpuRunEnv(difficulty=2, max_obstacles=3, quirks_2017=False, physics=physics)
    force0 = env.model.actuator_gainprm[:, 2].copy()
    env.reset(obstacles=[[2.0, 0.0, 0.03]], strength=[0.6, 0.8])
    expected = np.ones(18)
    expected[12], expected[3] = 0.6, 0.8  # iliopsoas_l, iliopsoas_r without the 2017 quirk
    np.testing.assert_allclose(env.strength_scale, expected)
    if physics == "mujoco":
        np.testing.assert_allclose(env.model.actuator_gainprm[:, 2] / force0, expected)
    else:
        np.testing.assert_allclose(
            env.data.userdata[PENDING_IMPULSE], expected @ env.stepper.physics.reset_impulse
        )
    assert env.model.geom_size[env.layout.obstacle_geoms[0], 0] == pytest.approx(0.03)
    env.reset(obstacles=[[2.0, 0.0, 0.03]], strength=[1.0, 1.0])  # a new course restores the forces
    np.testing.assert_allclose(env.strength_scale, 1.0)
    np.testing.assert_allclose(env.model.actuator_gainprm[:, 2], force0)


def test_bad_use_fails_clearly():
    env = CpuRunEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(18))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(17))
    _, _, _, info = env.step(np.full(18, np.nan))
    assert info["nonfinite_actions"] == 18


@pytest.mark.parametrize("field, value", [("qpos", np.nan), ("qvel", 1e11)])
def test_a_simulation_that_goes_bad_ends_the_episode_flagged(field, value):
    """MuJoCo silently resets data with NaN or huge values (warning counters); the MJX env ends
    such an episode with nonfinite_sim, and so must the CPU runner."""
    env = CpuRunEnv()
    env.reset(seed=0)
    getattr(env.data, field)[3] = value
    obs, reward, done, info = env.step(np.full(18, 0.5))
    assert done and info["nonfinite_sim"] and not info["truncation"] and reward == 0.0
    assert np.isfinite(obs).all()


def test_observed_centre_of_mass_velocity_is_the_shared_definition():
    """The observation takes MuJoCo's subtree velocity; ``model.com_velocity`` is what MJX observes."""
    env = CpuRunEnv(difficulty=2, max_obstacles=10)
    env.reset(seed=1)
    for a in np.random.default_rng(1).uniform(0, 1, (15, 18)):
        obs, *_ = env.step(a)
    m, d, lay = env.model, env.data, env.layout
    b = lay.human_bodies
    com_vel = mdl.com_velocity(np, d.cvel[b], d.xipos[b], d.subtree_com[lay.human_root], m.body_mass[b])
    assert np.abs(com_vel[:2]).max() > 0.05
    np.testing.assert_allclose(obs[20:22], com_vel[:2], rtol=0, atol=1e-12)


@pytest.mark.parametrize("difficulty, max_obstacles", [(0, 3), (2, 10)])
def test_observation_equals_the_shared_definition(difficulty, max_obstacles):
    """CpuRunEnv gathers the observation from MuJoCo's arrays in one step; it is ``task.observation``
    bit for bit, while walking and with the pelvis moved before, among and past the obstacles."""
    env = CpuRunEnv(difficulty=difficulty, max_obstacles=max_obstacles)
    obs = env.reset(seed=3)
    m, d, lay = env.model, env.data, env.layout

    def shared():
        return observation(
            np,
            d.qpos,
            d.qvel,
            d.xpos,
            d.subtree_com[lay.human_root],
            d.subtree_linvel[lay.human_root],
            env.obstacles,
            env.active,
            env.strength,
            lay,
        )

    seen = []
    for a in np.random.default_rng(3).uniform(0, 1, (20, 18)):
        np.testing.assert_array_equal(obs, shared())
        seen.append(obs[38:])
        obs, *_ = env.step(a)
    for x in np.linspace(-1.0, env.obstacles[:, 0].max(initial=0.0) + 1.0, 60):
        d.qpos[lay.qpos[1]] = x
        mujoco.mj_forward(m, d)
        obs = env._observe()
        np.testing.assert_array_equal(obs, shared())
        seen.append(obs[38:])
    next_obstacles = {tuple(s[1:]) for s in seen}  # (y, radius) of the next obstacle, or (0, 0) for none
    assert len(next_obstacles) == (1 if difficulty == 0 else env.active.sum() + 1)


def test_reward_is_the_shared_definition():
    """Progress of the pelvis (m) less 1e-7 times the ligament torques' norm (N m), as ``task.reward``."""
    env = CpuRunEnv()
    env.reset(seed=2)
    penalties = []
    for a in np.random.default_rng(2).uniform(0, 1, (60, 18)):
        x_before = env.data.qpos[env.layout.qpos[1]]
        _, r, done, _ = env.step(a)
        expected, penalty = reward(np, env.data.qpos[env.layout.qpos[1]] - x_before, env.ligament_torques())
        assert r == pytest.approx(float(expected), rel=0, abs=1e-15)
        penalties.append(penalty)
        if done:
            break
    assert max(penalties) > 1e-6  # ligaments engaged: > 10 N m


def test_envs_stepped_together_step_as_alone_and_a_bad_one_ends_only_itself():
    """``step_many``: the OpenSim-like physics' laws for a batch at once, MuJoCo env by env."""
    alone, together = (
        [CpuRunEnv(difficulty=2, max_obstacles=10) for _ in range(3)],
        [CpuRunEnv(difficulty=2, max_obstacles=10) for _ in range(3)],
    )
    for i, (a, b) in enumerate(zip(alone, together)):
        a.reset(seed=i)
        b.reset(seed=i)
    together[1].data.qvel[3] = np.nan  # goes bad in the next step
    alone[1].data.qvel[3] = np.nan
    actions = np.random.default_rng(0).uniform(0, 1, (3, 18))
    expected = [env.step(u) for env, u in zip(alone, actions)]
    got = step_many(together, actions)
    for (obs_a, r_a, done_a, info_a), (obs_b, r_b, done_b, info_b) in zip(expected, got):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert (r_a, done_a, info_a) == (r_b, done_b, info_b)
    assert [g[3]["nonfinite_sim"] for g in got] == [False, True, False]
    with pytest.raises(ValueError, match="one EnvConfig"):
        step_many([CpuRunEnv(), CpuRunEnv(difficulty=1)], np.zeros((2, 18)))
