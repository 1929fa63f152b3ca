"""The OpenSim-like physics on MuJoCo's skeleton (l2r_jax.physics.step): the 2017 reset, the step, its settings."""

import numpy as np
import pytest

from l2r_jax.envs import model as mdl
from l2r_jax.envs.cpu_env import CpuRunEnv
from l2r_jax.names import MUSCLE_NAMES
from l2r_jax.physics import step as physics


@pytest.fixture(scope="module")
def env():
    return CpuRunEnv()


def test_the_reset_starts_every_fiber_at_opensims_default_and_relaxes_it_apart(env):
    """The 2017 reset leaves every fiber at 0.1 m (not equilibrated); the state after reset holds
    the fibers TRANSIENT_SECONDS into their relaxation and the impulse of it, applied once."""
    p = env.stepper.physics
    np.testing.assert_allclose(p.muscles.default_fiber_length, 0.1)
    np.testing.assert_allclose(p.muscles.default_activation, 0.05)
    env.reset(seed=0)
    ud = env.data.userdata
    np.testing.assert_allclose(ud[physics.ACTIVATION], 0.05)
    glut = MUSCLE_NAMES.index("glut_max_r")
    assert 0.155 < ud[physics.FIBER_LENGTH][glut] < 0.161  # from 0.1 m towards its 0.1606 m equilibrium
    impulse = ud[physics.PENDING_IMPULSE].copy()
    assert impulse[0] == pytest.approx(impulse[3]) and impulse[0] < -0.1  # both hips, glut_max's extension
    env.step(np.zeros(18))
    np.testing.assert_array_equal(env.data.userdata[physics.PENDING_IMPULSE], 0.0)


def test_fibers_after_the_first_step_are_opensims(env):
    """Spec 2.10, measured in OpenSim 4.6: after the first 10 ms at zero excitation the fibers are
    hamstrings 0.0782, bifemsh 0.1344, glut_max 0.1606, ... m. Here within 0.24 % of l_opt for the
    muscles whose tendons carry force, and within 2.4 % for the four whose tendons are slack
    (hamstrings, gastroc, soleus, tib_ant: shortening fast for their first 10-30 ms, with no force
    on the skeleton), the backward Euler step's error (half at half the step)."""
    opensim = np.array([0.0782, 0.1344, 0.1606, 0.1302, 0.0901, 0.0958, 0.0612, 0.0503, 0.0771])
    env.reset(obstacles=np.zeros((0, 3)))
    env.step(np.zeros(18))
    fiber = env.data.userdata[physics.FIBER_LENGTH]
    lopt = env.stepper.physics.muscles.optimal_fiber_length
    slack = np.isin(np.arange(9), [0, 6, 7, 8])
    error = np.abs(fiber[:9] - opensim) / lopt[:9]
    assert np.all(error[~slack] < 0.005) and np.all(error[slack] < 0.03), (
        error
    )  # and 1e-4 m rounding of the spec
    np.testing.assert_allclose(fiber[9:], fiber[:9], rtol=1e-9)  # left as right


def test_fibers_after_the_first_step_against_the_reference_env(env):
    pytest.importorskip("opensim", reason="OpenSim 4.6 not installed: pip install -e '.[reference]'")
    from l2r_jax.opensim.reference import ReferenceEnv

    ref = ReferenceEnv()
    ref.reset(obstacles=np.zeros((0, 3)))
    muscles = ref._model.getMuscles()
    assert [muscles.get(i).getFiberLength(ref._state) for i in range(18)] == [0.1] * 18
    rng = np.random.default_rng(4)
    actions = rng.uniform(0, 1, (3, 18))
    env.reset(obstacles=np.zeros((0, 3)))
    lopt = env.stepper.physics.muscles.optimal_fiber_length
    for a in actions:  # measured at most 2.7 % of l_opt (soleus, slack), 1.4 % for the others
        ref.step(a)
        env.step(a)
        theirs = np.array([muscles.get(i).getFiberLength(ref._state) for i in range(18)])
        np.testing.assert_allclose(env.data.userdata[physics.FIBER_LENGTH], theirs, atol=0.03 * lopt.min())
        np.testing.assert_allclose(
            env.activations(), [muscles.get(i).getActivation(ref._state) for i in range(18)], atol=5e-3
        )  # measured 7.2e-4 (a Runge-Kutta step of 2.5 ms)


def test_settings_are_checked():
    m = mdl.build(0)
    with pytest.raises(ValueError, match="newton_iterations"):
        physics.Physics.from_model(m, newton_iterations=0)
    with pytest.raises(ValueError, match="transient_seconds"):
        physics.Physics.from_model(m, transient_seconds=0.01)
    with pytest.raises(ValueError, match="does not divide"):
        CpuRunEnv(timestep=0.003)
    with pytest.raises(ValueError, match="physics must be one of"):
        CpuRunEnv(physics="bullet")
    assert CpuRunEnv().n_substeps == 4 and CpuRunEnv(timestep=0.00125).n_substeps == 8  # 2.5 ms by default


@pytest.mark.parametrize("physics_name", ["opensim", "mujoco"])
def test_both_physics_stand_and_step(physics_name):
    env = CpuRunEnv(physics=physics_name, difficulty=2, max_obstacles=10)
    obs = env.reset(seed=1)
    for _ in range(20):
        obs, reward, done, info = env.step(np.full(18, 0.05))
    assert not done and np.isfinite(obs).all() and obs[2] > 0.85
    assert env.activations().shape == (18,)
