"""OpenSim 4.6's Thelen2003Muscle (l2r_jax.physics.muscle): its curves, its fiber velocity, against OpenSim."""

import math

import numpy as np
import pytest

from l2r_jax.envs import model as mdl
from l2r_jax.names import MUSCLE_NAMES
from l2r_jax.physics import muscle
from l2r_jax.physics.step import Physics


@pytest.fixture(scope="module")
def p():
    return Physics.from_model(mdl.build(0)).muscles


def one(p, name):
    i = MUSCLE_NAMES.index(name)
    return muscle.Thelen2003.from_rows(p.rows()[i : i + 1])


def test_tendon_curve_is_c1_reaches_f_max_at_e0_and_uses_opensims_exact_toe(p):
    e0 = p.fmax_tendon_strain
    assert np.allclose(muscle.tendon_force_multiplier(np, p, e0)[0], 1.0)
    e3 = math.exp(3)
    np.testing.assert_allclose(p.toe_strain, 99 * e0 * e3 / (166 * e3 - 67))  # not Thelen's rounded 0.609 e0
    toe = p.toe_strain
    below, above = (
        muscle.tendon_force_multiplier(np, p, toe - 1e-9),
        muscle.tendon_force_multiplier(np, p, toe + 1e-9),
    )
    np.testing.assert_allclose(below[0], muscle.F_TOE, atol=1e-7)
    np.testing.assert_allclose(below[1], above[1], rtol=1e-6)  # C1 at the end of the toe
    np.testing.assert_array_equal(muscle.tendon_force_multiplier(np, p, np.full(18, -0.01))[0], 0.0)  # slack


def test_force_length_curves(p):
    np.testing.assert_allclose(muscle.active_force_length(np, p, np.ones(18))[0], 1.0)
    np.testing.assert_allclose(muscle.active_force_length(np, p, np.full(18, 1.3))[0], np.exp(-0.09 / 0.45))
    np.testing.assert_allclose(
        muscle.passive_force_length(np, p, 1 + p.fmax_muscle_strain)[0], 1.0
    )  # F_max at e0M
    np.testing.assert_array_equal(muscle.passive_force_length(np, p, np.full(18, 0.9))[0], 0.0)


def test_force_velocity_inverse_is_continuous_with_thelens_kink_at_isometric(p):
    fv = np.linspace(-0.5, 1.6, 2101)[:, None] * np.ones(18)
    g, dg = muscle.force_velocity_inverse(np, p, fv)
    assert np.abs(np.diff(g, axis=0)).max() < 0.01
    at = lambda f: muscle.force_velocity_inverse(np, p, np.full(18, f))
    np.testing.assert_allclose(at(1.0)[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(at(0.0)[0], -1.0)  # the maximum shortening velocity, in units of k_a v_max
    np.testing.assert_allclose(at(1.0 - 1e-9)[1], 0.2, rtol=1e-6)  # (1 + 1/Af) / (1 + 1/Af)^2 with Af = 0.25
    np.testing.assert_allclose(at(1.0 + 1e-9)[1], 0.1, rtol=1e-6)  # (Flen - 1) / ((2 + 2/Af) (Flen - 1)^2)
    end = p.fv_extrapolation_start  # 0.95 Flen: the linear extrapolation starts, C1
    np.testing.assert_allclose(at(end - 1e-9)[1], at(end + 1e-9)[1], rtol=1e-5)


def test_fiber_velocity_slope_is_the_derivative_of_the_velocity(p):
    rng = np.random.default_rng(0)
    for _ in range(300):
        a, fiber, length = rng.uniform(-0.1, 1.1, 18), rng.uniform(0.02, 0.25, 18), rng.uniform(0.15, 0.6, 18)
        _, slope = muscle.fiber_velocity(np, p, a, fiber, length)
        h = 1e-8
        numeric = (
            muscle.fiber_velocity(np, p, a, fiber + h, length)[0]
            - muscle.fiber_velocity(np, p, a, fiber - h, length)[0]
        ) / (2 * h)
        smooth = np.abs(numeric) < 1e9  # kinks straddled by the difference are rare
        np.testing.assert_allclose(slope[smooth], numeric[smooth], rtol=1e-4, atol=1e-3)


def test_a_fiber_at_its_minimum_length_does_not_shorten(p):
    fiber = p.min_fiber_length.copy()
    v, slope = muscle.fiber_velocity(
        np, p, np.full(18, 0.5), fiber, 0.5 * p.tendon_slack_length
    )  # tendon slack
    assert np.all(v[p.min_fiber_length > 0] == 0.0) and np.all(slope[p.min_fiber_length > 0] == 0.0)


def test_activation_dynamics_clamp_the_activation_not_the_state(p):
    rate = muscle.activation_rate(np, p, np.zeros(18), np.full(18, 0.01))
    np.testing.assert_allclose(rate, -0.01 / (0.04 / 0.515))  # the state drifts below 0.01 at u = 0
    rate = muscle.activation_rate(np, p, np.ones(18), np.full(18, -0.1))  # a = clamp(-0.1) = 0.01
    np.testing.assert_allclose(rate, 0.99 / (0.01 * 0.515))


def test_the_strength_scales_the_tension_not_the_fiber(p):
    fiber, length = np.full(18, 0.1), np.full(18, 0.35)
    np.testing.assert_allclose(
        muscle.tendon_force(np, p, fiber, length, 0.6), 0.6 * muscle.tendon_force(np, p, fiber, length)
    )


def test_bad_parameters_are_refused_by_name(p):
    rows = p.rows()
    bad = rows.copy()
    bad[0, muscle.PARAMETERS.index("optimal_fiber_length")] = -0.1
    with pytest.raises(ValueError, match="optimal_fiber_length must be positive"):
        muscle.Thelen2003.from_rows(bad)
    bad = rows.copy()
    bad[0, muscle.PARAMETERS.index("minimum_activation")] = 0.0
    with pytest.raises(ValueError, match="minimum_activation"):
        muscle.Thelen2003.from_rows(bad)
    with pytest.raises(ValueError, match="table must be"):
        muscle.Thelen2003.from_rows(rows[:, :5])


def test_the_2017_reset_transient_follows_opensim_one_muscle_alone(p):
    """glut_max from OpenSim's default fiber length 0.1 m at its default-pose path length, as the 2017
    reset leaves it: 147 kN at t = 0, relaxing within 0.1 ms (spec 2.10). The law, integrated by
    backward Euler on a geometric grid (as ``physics.reset_transient``), against OpenSim at 1e-8:
    measured within 0.7 % of the force at 10 us, 100 us, 1 ms and 10 ms."""
    pytest.importorskip("opensim", reason="OpenSim 4.6 not installed: pip install -e '.[reference]'")
    from l2r_jax.opensim.reference import muscle_response

    times = np.array([1e-5, 1e-4, 1e-3, 1e-2])
    glut = one(p, "glut_max_r")
    length = np.array([0.20950694767158407])  # OpenSim's path length at the default pose
    ref = muscle_response("glut_max_r", times, [(0.0, 0.05)], float(length[0]), equilibrate=False)
    assert (ref["fiber_length0"], ref["activation0"]) == (0.1, 0.05)
    assert muscle.tendon_force(np, glut, np.array([0.1]), length)[0] == pytest.approx(147038, rel=1e-3)
    grid = np.unique(np.concatenate([np.geomspace(1e-9, 1e-2, 6001), times]))
    fiber, a, forces, t0 = np.array([0.1]), np.array([0.05]), [], 0.0
    for t1 in grid:  # excitation 0.05 = activation: a stays 0.05
        fiber, _ = muscle.implicit_fiber_step(np, glut, a, fiber, length, t1 - t0, np.zeros(1), 8)
        t0 = t1
        if np.isclose(t1, times).any():
            forces.append(muscle.tendon_force(np, glut, fiber, length)[0])
    np.testing.assert_allclose(forces, ref["tendon_force"], rtol=1e-2)
