"""Musculotendon paths: the .osim's geometry as OpenSim evaluates it, and the piecewise polynomials fitted to it."""

import numpy as np
import pytest

from l2r_jax.envs import model as mdl
from l2r_jax.names import LEG_JOINTS, MUSCLE_NAMES
from l2r_jax.opensim import osim, pathfit
from l2r_jax.physics import paths
from l2r_jax.physics.step import Physics


@pytest.fixture(scope="module")
def model(osim_path):
    return osim.load(osim_path)


@pytest.fixture(scope="module")
def stored():
    return Physics.from_model(mdl.build(0)).paths


def grid(model, muscle, n, beyond=0.0):
    """Poses over the muscle's crossed coordinates: the ligaments' ranges widened by ``beyond`` rad."""
    coords = pathfit.crossed_coordinates(model, muscle)
    ranges = pathfit.joint_ranges(model)
    axes = np.meshgrid(
        *(np.linspace(ranges[c][0] - beyond + 1.1e-3, ranges[c][1] + beyond - 2.3e-3, n) for c in coords),
        indexing="ij",
    )
    return {c: a.ravel() for c, a in zip(coords, axes)}


def leg_pose(q: dict) -> np.ndarray:
    out = np.zeros((len(next(iter(q.values()))), len(LEG_JOINTS)))
    for c, v in q.items():
        out[:, LEG_JOINTS.index(c)] = v
    return out


def test_numpy_geometry_is_opensims_beyond_the_ranges_too(model):
    """Lengths and moment arms as OpenSim computes them (conditional points within +-1e-5 of their
    range, moving points clamped for the length, unclamped for the arm): measured to 1e-10."""
    pytest.importorskip("opensim", reason="OpenSim 4.6 not installed: pip install -e '.[reference]'")
    from l2r_jax.opensim.reference import OsimStatics

    statics = OsimStatics()
    for mus in model.muscles[:9]:
        q = grid(model, mus, 9, beyond=0.1)
        np.testing.assert_allclose(
            osim.path_length(model, mus, q), statics.path_lengths(mus.name, q), atol=1e-9
        )
        arms = statics.moment_arms(mus.name, q)
        for c in q:
            np.testing.assert_allclose(
                osim.path_moment_arm(model, mus, q, c), arms[c], atol=1e-8, err_msg=mus.name
            )


def test_the_vasti_arm_beyond_the_knee_range_is_not_the_length_slope(model):
    """MovingPathPoint: clamped location, unclamped slope; below -120 deg the arm is OpenSim's own."""
    vasti = next(m for m in model.muscles if m.name == "vasti_r")
    q = {"knee_angle_r": np.array([-2.3])}
    h = 1e-6
    slope = (
        osim.path_length(model, vasti, {"knee_angle_r": q["knee_angle_r"] + h})
        - osim.path_length(model, vasti, {"knee_angle_r": q["knee_angle_r"] - h})
    ) / (2 * h)
    assert abs(osim.path_moment_arm(model, vasti, q, "knee_angle_r")[0] + slope[0]) > 0.01


def test_stored_polynomials_follow_the_geometry(model, stored):
    """Over the ligaments' ranges (15 poses per joint): lengths within 0.05 mm, moment arms within
    2 % RMS of the peak (measured: 0.016 mm, 0.44 % gastroc about the knee)."""
    for i, name in enumerate(MUSCLE_NAMES):
        mus = next(m for m in model.muscles if m.name == name)
        q = grid(model, mus, 15)
        length, arms = paths.lengths_and_arms(np, stored, leg_pose(q))
        np.testing.assert_allclose(length[:, i], osim.path_length(model, mus, q), atol=5e-5, err_msg=name)
        for slot, c in enumerate(pathfit.crossed_coordinates(model, mus)):
            assert list(stored.variable[i]).index(LEG_JOINTS.index(c)) == slot
            ref = osim.path_moment_arm(model, mus, q, c)
            assert np.sqrt(np.mean((arms[:, i, slot] - ref) ** 2)) < 0.02 * np.abs(ref).max(), (name, c)


def test_conditional_points_switch_the_piece(model, stored):
    """hamstrings: its conditional point joins the path for knee in [-0.5585, 0.1745] +- 1e-5: the
    switch at 10 deg (3.3 mm) is kept, as OpenSim has it."""
    i = MUSCLE_NAMES.index("hamstrings_r")
    knee = np.array([0.17453293 + 0.9e-5, 0.17453293 + 1.1e-5])
    pose = leg_pose({"knee_angle_r": knee})
    length, _ = paths.lengths_and_arms(np, stored, pose)
    ham = next(m for m in model.muscles if m.name == "hamstrings_r")
    np.testing.assert_allclose(length[:, i], osim.path_length(model, ham, {"knee_angle_r": knee}), atol=5e-5)
    assert length[0, i] - length[1, i] > 3e-3


def test_lengths_extend_linearly_beyond_the_fitted_box(stored):
    i = MUSCLE_NAMES.index("soleus_r")
    ankle = np.array([2.0, 2.5, 3.0])  # far beyond the 20 deg ligament limit + 5 deg
    length, arms = paths.lengths_and_arms(np, stored, leg_pose({"ankle_angle_r": ankle}))
    np.testing.assert_allclose(np.diff(length[:, i]), -arms[0, i, 0] * 0.5, rtol=1e-9)  # dL = -r dq
    np.testing.assert_allclose(arms[:, i, 0], arms[0, i, 0])


def test_batched_evaluation_equals_one_pose_at_a_time(stored):
    q = np.random.default_rng(0).uniform(-1.5, 1.0, (5, 6))
    length, arms = paths.lengths_and_arms(np, stored, q)
    for k in range(5):
        one = paths.lengths_and_arms(np, stored, q[k])
        np.testing.assert_allclose(one[0], length[k], rtol=1e-12)
        np.testing.assert_allclose(one[1], arms[k], rtol=1e-12, atol=1e-15)


def test_generalized_forces_are_tension_times_moment_arm(stored):
    tension = np.zeros(18)
    tension[MUSCLE_NAMES.index("vasti_l")] = 1000.0
    q = np.zeros(6)
    _, arms = paths.lengths_and_arms(np, stored, q)
    tau = paths.generalized_forces(np, stored, tension, arms)
    expected = np.zeros(6)
    expected[LEG_JOINTS.index("knee_angle_l")] = 1000.0 * arms[MUSCLE_NAMES.index("vasti_l"), 0]
    np.testing.assert_allclose(tau, expected)
    assert tau[LEG_JOINTS.index("knee_angle_l")] > 0  # vasti extend the knee (positive knee angle)


def test_stored_data_round_trips_and_bad_data_is_refused(model):
    mus = next(m for m in model.muscles if m.name == "gastroc_r")
    path = pathfit.fit_muscle_path(model, mus, 6)
    again = paths.MusclePath.parse(path.coordinates, path.switch, path.numerics())
    np.testing.assert_array_equal(again.length, path.length)
    np.testing.assert_array_equal(again.breaks, path.breaks)
    assert all(d.size <= 500 for d in path.numerics())  # MuJoCo's XML reader takes 500 values per numeric
    with pytest.raises(ValueError, match="do not hold"):
        paths.MusclePath.parse(path.coordinates, path.switch, path.numerics()[:-1])
    with pytest.raises(ValueError, match="must be among"):
        paths.PathPolynomials.from_paths(
            [
                paths.MusclePath(
                    ("lumbar_extension",),
                    None,
                    2,
                    np.zeros(0),
                    np.zeros((1, 1)),
                    np.ones((1, 1)),
                    np.zeros((1, 3)),
                    np.zeros((1, 1, 3)),
                )
            ]
        )
