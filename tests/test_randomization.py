"""The training lever of randomized muscle strengths (``muscle_strength_sd``): drawn per episode
for the training env only, used by the physics, checked on input, off by default."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import l2r_jax
from l2r_jax.envs.task import MUSCLE_STRENGTH_BOUNDS, EnvConfig
from l2r_jax.physics import step as opensim_physics
from l2r_jax.training import loop
from l2r_jax.training.config import TrainConfig

SD = 0.2


@pytest.fixture(scope="module")
def randomized():
    env = l2r_jax.RunEnv(auto_reset=False, muscle_strength_sd=SD)
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


def test_off_by_default_the_course_holds_no_multipliers(flat_no_reset):
    state = flat_no_reset.reset_batch(n=2)
    assert state.info["course"].muscle is None  # no leaf: states and checkpoints keep their structure


def test_each_episode_draws_its_own_multipliers_within_bounds(randomized):
    env, reset, _ = randomized
    muscle = np.asarray(reset(jax.random.split(jax.random.PRNGKey(0), 256)).info["course"].muscle)
    assert muscle.shape == (256, 18)
    assert MUSCLE_STRENGTH_BOUNDS[0] <= muscle.min() and muscle.max() <= MUSCLE_STRENGTH_BOUNDS[1]
    assert abs(muscle.mean() - 1.0) < 0.01  # 4,608 draws of N(1, 0.2^2): standard error 0.003
    assert 0.18 < muscle.std() < 0.22
    inside = (muscle > MUSCLE_STRENGTH_BOUNDS[0]) & (muscle < MUSCLE_STRENGTH_BOUNDS[1])
    assert inside.mean() > 0.98  # 1.2 % of N(1, 0.2^2) lies beyond 2.5 sd
    assert len(np.unique(muscle, axis=0)) == 256  # every episode its own draw ...
    assert all(len(np.unique(row)) >= 16 for row in muscle)  # ... and every muscle (a clipped pair may tie)
    again = np.asarray(reset(jax.random.split(jax.random.PRNGKey(1), 256)).info["course"].muscle)
    assert not np.allclose(muscle, again)


def test_the_physics_uses_them_and_ones_give_the_graded_env(randomized, flat_no_reset):
    env, reset, step = randomized
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    drawn = reset(keys)
    impulse = drawn.pipeline_state.userdata[:, opensim_physics.PENDING_IMPULSE]  # the reset's, scaled
    np.testing.assert_allclose(
        impulse, drawn.info["course"].muscle @ env.physics.reset_impulse, rtol=1e-5, atol=1e-7
    )

    def with_muscle(state, muscle):
        return state.replace(info={**state.info, "course": state.info["course"].replace(muscle=muscle)})

    plain = flat_no_reset.reset(keys)
    ones, other = with_muscle(plain, jnp.ones((2, 18))), with_muscle(plain, drawn.info["course"].muscle)
    action = jnp.full((2, 18), 0.5)
    for _ in range(5):
        plain, ones, other = flat_no_reset.step(plain, action), step(ones, action), step(other, action)
    np.testing.assert_array_equal(np.asarray(ones.pipeline_state.qpos), np.asarray(plain.pipeline_state.qpos))
    assert np.abs(np.asarray(other.pipeline_state.qpos - plain.pipeline_state.qpos)).max() > 1e-4


def test_training_randomizes_its_env_and_evaluates_on_the_graded_one():
    cfg = TrainConfig(muscle_strength_sd=0.1)
    assert loop._env(cfg, auto_reset=True).unwrapped.muscle_strength_sd == 0.1
    assert loop._env(cfg, auto_reset=False).unwrapped.muscle_strength_sd == 0.0


@pytest.mark.parametrize("sd", [-0.1, 0.6, float("nan"), True, "0.1"])
def test_a_bad_sd_is_refused_by_name(sd):
    with pytest.raises(ValueError, match="muscle_strength_sd"):
        l2r_jax.RunEnv(muscle_strength_sd=sd)


def test_it_needs_the_opensim_physics():
    with pytest.raises(ValueError, match="muscle_strength_sd=0.1 needs env.physics=opensim"):
        TrainConfig(muscle_strength_sd=0.1, env=EnvConfig(physics="mujoco"))
