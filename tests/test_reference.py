"""``ReferenceEnv``, the 2017 environment on OpenSim 4.6, reproduces the spec's measurements.

Skipped where OpenSim is not installed (`pip install -e ".[reference]"`) or the original model
is not fetched (`python -m l2r_jax.opensim.original`).
"""

import sys

import numpy as np
import pytest

from l2r_jax.envs.obstacles import obstacles_2017
from l2r_jax.opensim import reference
from l2r_jax.opensim.reference import OsimStatics, ReferenceEnv

# The spec's initial observation, measured in OpenSim 4.6 (m, rad; velocities 0).
INITIAL_OBS = np.array(
    [
        -0.05,
        0.0,
        0.91,
        0.0,
        0.0,
        0.0,  # pelvis tilt, x, y; their speeds
        *[0.0] * 12,  # hip, knee, ankle angles (r, l) and their speeds
        -0.0697,
        0.9708,
        0.0,
        0.0,  # centre of mass and its velocity
        0.0072,
        1.5366,
        0.0,
        0.91,
        -0.0965,
        0.9964,  # head, pelvis, torso
        0.008,
        -0.0274,
        0.008,
        -0.0274,
        -0.1197,
        0.023,
        -0.1197,
        0.023,  # toes l, r; talus l, r
        1.0,
        1.0,
        100.0,
        0.0,
        0.0,  # strengths left, right; no obstacle ahead
    ]
)
ZEROS = np.zeros(18)


@pytest.fixture(scope="module")
def opensim():
    return pytest.importorskip(
        "opensim", reason="OpenSim 4.6 is the reference: pip install -e '.[reference]'"
    )


@pytest.fixture(scope="module")
def flat(opensim, osim_path):
    return ReferenceEnv(osim_path=osim_path)


@pytest.fixture(scope="module")
def fall(flat):
    """Zero excitations from reset until done: the last step's (obs, info). About 3 s."""
    flat.reset()
    done = False
    while not done:
        obs, _, done, info = flat.step(ZEROS)
    return obs, info


def rollout(env, action, steps):
    env.reset()
    for _ in range(steps):
        obs, *_ = env.step(action)
    return obs


@pytest.fixture(scope="module")
def statics(opensim, osim_path):
    return OsimStatics(osim_path)


@pytest.mark.parametrize("make", [ReferenceEnv, OsimStatics])
def test_missing_opensim_raises_an_import_error_naming_the_extra(monkeypatch, make):
    monkeypatch.setitem(sys.modules, "opensim", None)
    with pytest.raises(ImportError, match=r'pip install -e "\.\[reference\]"'):
        make()


def test_reset_observation_is_the_measured_initial_pose(flat):
    obs = flat.reset()
    assert obs.shape == (41,) and obs.dtype == np.float64
    np.testing.assert_allclose(obs, INITIAL_OBS, atol=1e-3)
    assert flat.coordinates()["pelvis_ty"] == pytest.approx(0.91)
    np.testing.assert_array_equal(flat.ligament_torques(), np.zeros(6))  # every joint inside its range


def test_zero_excitations_fall_forwards_at_the_measured_time(fall):
    obs, info = fall
    assert obs[2] < 0.65 and not info["integrator_failed"] and not info["truncation"]
    assert info["time"] == pytest.approx(1.24, abs=0.03)  # s
    assert obs[1] == pytest.approx(0.41, abs=0.05)  # m
    assert info["steps"] == round(info["time"] / 0.01)


def test_nan_excitations_act_as_zero(flat):
    flat.reset()
    with_nan = flat.step([np.nan] * 18)
    flat.reset()
    with_zeros = flat.step(ZEROS)
    np.testing.assert_array_equal(with_nan[0], with_zeros[0])
    assert with_nan[1:3] == with_zeros[1:3]


def test_integrator_failure_ends_the_episode_with_minus_500(opensim, osim_path):
    env = ReferenceEnv(accuracy=100.0, osim_path=osim_path)  # so loose that Simbody cannot advance
    before = env.step(np.ones(18))[0]
    obs, reward, done, info = env.step(np.ones(18))
    assert (reward, done, info["integrator_failed"]) == (-500.0, True, True)
    np.testing.assert_array_equal(obs, before)  # the last good state


def test_action_order_right_leg_then_left(flat):
    """Exciting iliopsoas (3 right, 12 left) flexes that hip most, and the two mirror each other."""
    hips = {}
    for j in (3, 12):
        action = np.zeros(18)
        action[j] = 1.0
        hips[j] = rollout(flat, action, 10)[[6, 9]] - rollout(flat, ZEROS, 10)[[6, 9]]  # hip r, l (rad)
    assert hips[3][0] > 2 * hips[3][1] > 0
    np.testing.assert_allclose(hips[3], hips[12][::-1], atol=0.01)


@pytest.mark.parametrize("difficulty, max_obstacles", [(1, 3), (2, 10)])
def test_observed_obstacle_and_strengths_are_the_graded_draw(opensim, osim_path, difficulty, max_obstacles):
    env = ReferenceEnv(difficulty=difficulty, max_obstacles=max_obstacles, osim_path=osim_path)
    obs = env.reset(seed=0)
    obstacles, strength = obstacles_2017(0, difficulty, max_obstacles)
    x, y, r = obstacles[0]
    np.testing.assert_allclose(obs[38:41], [x - obs[1], y, r])
    np.testing.assert_allclose(obs[36:38], strength)
    np.testing.assert_array_equal(env.obstacles, obstacles)


def test_more_obstacles_than_slots_is_refused(flat):
    with pytest.raises(ValueError, match="0 slots"):
        flat.reset(obstacles=[[1.0, 0.0, 0.1]])


# -- statics of the bare model ---------------------------------------------------------------


def test_standing_contact_is_the_spec_measurement(statics):
    """297 N heel + 487 N toe per foot, 2.8 / 3.9 cm deep; Hertz: F = 4/3 k sqrt(R) d^1.5 at rest."""
    contact = statics.standing_contact()
    k = 6e5 / 2**1.5  # N/m: two surfaces of stiffness 6e5 in series, Simbody's Hunt-Crossley rule
    for side in "rl":
        np.testing.assert_allclose(contact[side]["force"], [297.0, 487.0], rtol=0.02)
        np.testing.assert_allclose(contact[side]["penetration"], [0.028, 0.039], atol=5e-4)
        np.testing.assert_allclose(
            contact[side]["force"], 4 / 3 * k * 0.05**0.5 * contact[side]["penetration"] ** 1.5, rtol=1e-6
        )


def test_ligament_torques_follow_the_spec_formula(statics, osim_path):
    """20 N m/deg beyond the range and its 10 deg transition, 0 inside; 0.25 N m s/deg damping."""
    q = np.deg2rad([135.0, 60.0, -45.0])
    np.testing.assert_allclose(
        statics.ligament_torques("hip_flexion_r", q, 0.0), [-300.0, 0.0, 300.0], rtol=0.01
    )
    damped = statics.ligament_torques("knee_angle_l", np.deg2rad([-160.0, -160.0]), [0.0, 1.0])
    assert damped[0] - damped[1] == pytest.approx(0.25 * np.rad2deg(1.0), rel=0.01)  # N m at 1 rad/s
    assert reference.ligament_torques("ankle_angle_r", 0.0, 0.0, osim_path=osim_path) == 0.0  # shared model


def test_hamstrings_moment_arm_is_minus_the_path_length_slope(statics):
    knee = np.linspace(-2.0, 0.0, 21)
    arms = statics.moment_arms("hamstrings_r", {"knee_angle_r": knee, "hip_flexion_r": 0.5})
    assert set(arms) == {"knee_angle_r", "hip_flexion_r"} and arms["knee_angle_r"].shape == (21,)
    assert np.all(arms["knee_angle_r"] < 0) and np.all(arms["hip_flexion_r"] < 0)  # knee flexor, hip extensor
    h = 1e-5
    slope = (
        statics.path_lengths("hamstrings_r", {"knee_angle_r": knee + h, "hip_flexion_r": 0.5})
        - statics.path_lengths("hamstrings_r", {"knee_angle_r": knee - h, "hip_flexion_r": 0.5})
    ) / (2 * h)
    np.testing.assert_allclose(arms["knee_angle_r"], -slope, atol=1e-6)


def test_isometric_soleus_force_grows_with_activation(statics):
    force = statics.isometric_tendon_force("soleus_r", {}, activation=[0.1, 1.0])  # default pose
    assert np.all(np.isfinite(force)) and 0 < force[0] < force[1] < 7925.0 * 1.5  # N, vs max isometric force
    assert statics.isometric_tendon_force("soleus_r", {}).shape == ()


def test_unknown_names_are_refused(statics):
    with pytest.raises(KeyError, match="no muscle 'soleus'"):
        statics.path_lengths("soleus", {})
    with pytest.raises(KeyError, match="no coordinate 'knee'"):
        statics.moment_arms("vasti_r", {"knee": 0.0})
