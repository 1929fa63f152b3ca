"""benchmarks/stages.py: the control step of the opensim physics cut into its stages, and its memory."""

import jax
import numpy as np
import pytest
from stages import (
    batch,
    batched_step,
    largest_num_envs,
    memory_per_env,
    stage_rows,
)  # benchmarks/stages.py (on pytest's pythonpath)

import l2r_jax

STAGES = ["kinematics", "muscles", "contacts", "dynamics", "integration"]


@pytest.fixture(scope="module")
def env():
    return l2r_jax.RunEnv()


@pytest.fixture(scope="module")
def step(env):
    return batched_step(env)


@pytest.fixture(scope="module")
def states(env, step):
    return batch(env, step, 4)


def test_the_physics_step_is_its_stages_in_order(env, states):
    """The env's substep is ``opensim_stages`` applied in order: one definition for both."""
    state, action = states
    one = jax.tree.map(lambda x: x[0], state)
    stages = env.opensim_stages(env.mjx_model, action[0], one.info["course"])
    assert [name for name, _ in stages] == STAGES
    carry = {"data": one.pipeline_state}
    for _, stage in stages:
        carry = stage(carry)
    substep = env.opensim_substep(env.mjx_model, action[0], one.info["course"])
    expected = substep(one.pipeline_state)
    for field in ("qpos", "qvel", "userdata", "qfrc_applied"):
        np.testing.assert_array_equal(getattr(carry["data"], field), getattr(expected, field))
    assert not np.array_equal(expected.qpos, one.pipeline_state.qpos)  # it moved


def test_the_profile_times_every_stage_and_splits_the_control_step(env, step, states):
    state, action = states
    rows = stage_rows(env, step, state, action, repeats=1)
    by_name = {r["stage"]: r["s"] for r in rows}
    assert [r["stage"] for r in rows[: len(STAGES)]] == STAGES
    assert all(r["s"] > 0 for r in rows[: len(STAGES)])
    physics = by_name[f"{env.n_substeps} physics steps and the kinematics after (RunEnv.simulate)"]
    rest = by_name["observation, reward, episode end, auto-reset (the rest)"]
    assert physics + rest == pytest.approx(by_name["control step (RunEnv.step)"])


def test_memory_is_xla_accounting_of_the_control_step_per_env(env, step, states):
    state, action = states
    memory = memory_per_env(step, state, action)
    assert memory["num_envs"] == 4 and memory["argument_bytes"] > 0
    assert memory["bytes_per_env"] == pytest.approx(memory["total_bytes"] / 4)
    assert memory["total_bytes"] == (
        memory["argument_bytes"] + memory["output_bytes"] - memory["alias_bytes"] + memory["temp_bytes"]
    )
    twice = memory_per_env(step, *batch(env, step, 8))
    assert twice["argument_bytes"] == 2 * memory["argument_bytes"]  # every argument is per env


def test_stages_are_the_opensim_physics_only(states):
    state, action = states
    env = l2r_jax.RunEnv(physics="mujoco")
    with pytest.raises(ValueError, match="this env's physics is 'mujoco', not 'opensim'"):
        env.opensim_stages(env.mjx_model, action[0], jax.tree.map(lambda x: x[0], state.info["course"]))


def test_the_largest_num_envs_is_the_last_doubling_before_the_device_runs_out(env, step):
    """A stand-in device that runs out of memory from 16 envs on: 4 and 8 ran (each timed), 16
    failed; other errors are not taken for running out."""

    def small_device(state, action):
        if action.shape[0] >= 16:
            raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory while trying to allocate 1.0GiB")
        return step(state, action)

    found = largest_num_envs(env, small_device, 4, repeats=1)
    assert (found["largest_num_envs"], found["failed_at"]) == (8, 16)
    assert sorted(found["control_steps_per_s"]) == [4, 8] and all(
        r > 0 for r in found["control_steps_per_s"].values()
    )

    def broken(state, action):
        raise RuntimeError("INVALID_ARGUMENT: shapes do not match")

    with pytest.raises(RuntimeError, match="INVALID_ARGUMENT"):
        largest_num_envs(env, broken, 4, repeats=1)
