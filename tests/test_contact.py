"""Simbody's Hunt-Crossley contact as OpenSim 4.6 runs it (l2r_jax.physics.contact), against OpenSim."""

import numpy as np
import pytest

from l2r_jax.envs.cpu_env import CpuRunEnv
from l2r_jax.physics import contact

FOOT = contact.Material.combine(6e5, 1.5, 6e5, 1.5, (0.8, 0.8, 0.0), transition_velocity=0.1)


def test_simbody_stores_the_stiffness_to_the_two_thirds():
    """Two equal surfaces of E: k^(3/2) = E / 2^(3/2); 297 N on a heel 28 mm deep (OpenSim 4.6)."""
    assert FOOT.stiffness**1.5 == pytest.approx(6e5 / 2**1.5)
    assert contact.hertz_force(np, FOOT, 0.05, 0.02806) == pytest.approx(297.2, rel=2e-3)
    assert contact.hertz_force(np, FOOT, 0.05, -0.001) == 0.0
    assert FOOT.dissipation == 1.5 and FOOT.static_friction == pytest.approx(0.8)


def test_dissipation_and_friction_laws():
    np.testing.assert_allclose(
        contact.normal_force(np, FOOT, 0.05, 0.01, np.array([0.0, 0.2, -1 / 2.25])),
        contact.hertz_force(np, FOOT, 0.05, 0.01) * np.array([1.0, 1.45, 0.0]),
    )  # 1 + 1.5 c vn
    np.testing.assert_allclose(
        contact.friction_force(np, FOOT, 100.0, np.array([0.0, 0.05, 0.1, 2.0])), [0.0, 40.0, 80.0, 80.0]
    )  # mu min(v / 0.1, 1)
    np.testing.assert_allclose(contact.friction_slope(np, FOOT, 100.0, np.array([0.05, 0.5])), [800.0, 0.0])


def test_early_return_drops_the_rest_of_a_set():
    in_contact = np.array([[True, True], [True, True]])
    normal = np.array([[-1.0, 5.0], [5.0, -1.0]])  # a separating heel drops its toe; a toe, nothing after
    np.testing.assert_array_equal(
        contact.apply_early_return(np, in_contact, normal), [[False, False], [True, False]]
    )


@pytest.mark.parametrize(
    "q, qdot",
    [
        ({}, {}),
        (
            {"ankle_angle_r": 0.1, "knee_angle_l": -0.3},
            {"pelvis_tx": 0.3, "ankle_angle_r": -2.0},
        ),  # slip, rolling
        (
            {},
            {"pelvis_ty": 0.3, "ankle_angle_r": -20.0},
        ),  # right heel separating faster than 0.44 m/s: its toe gets nothing
        ({"pelvis_ty": 0.9}, {}),  # feet deeper: stiffer
    ],
)
def test_foot_forces_are_opensims(q, qdot):
    pytest.importorskip("opensim", reason="OpenSim 4.6 not installed: pip install -e '.[reference]'")
    from l2r_jax.opensim.reference import OsimStatics

    ref = OsimStatics().ground_contact(q, qdot)
    env = CpuRunEnv()
    env.reset(obstacles=np.zeros((0, 3)))
    d, lay = env.data, env.layout
    names = {
        "pelvis_tilt": 0,
        "pelvis_tx": 1,
        "pelvis_ty": 2,
        "hip_flexion_r": 3,
        "knee_angle_r": 4,
        "ankle_angle_r": 5,
        "hip_flexion_l": 6,
        "knee_angle_l": 7,
        "ankle_angle_l": 8,
    }
    for name, value in q.items():
        d.qpos[lay.qpos[names[name]]] = value
    for name, value in qdot.items():
        d.qvel[lay.qvel[names[name]]] = value
    # the knee slides follow the polynomial equalities, as OpenSim's knee follows its splines
    import mujoco

    for e in range(env.model.neq):
        slide, knee = (
            env.model.jnt_qposadr[env.model.eq_obj1id[e]],
            env.model.jnt_qposadr[env.model.eq_obj2id[e]],
        )
        poly = env.model.eq_data[e, :5]
        offset = d.qpos[knee] - env.model.qpos0[knee]
        d.qpos[slide] = env.model.qpos0[slide] + np.polynomial.polynomial.polyval(offset, poly)
        d.qvel[env.model.jnt_dofadr[env.model.eq_obj1id[e]]] = (
            np.polynomial.polynomial.polyval(offset, np.polynomial.polynomial.polyder(poly))
            * d.qvel[env.model.jnt_dofadr[env.model.eq_obj2id[e]]]
        )
    mujoco.mj_forward(env.model, d)
    ours = env.stepper.ground_forces(d)
    expected = np.concatenate([ref["r"]["force"], ref["l"]["force"]])
    np.testing.assert_allclose(ours, expected, rtol=0.02, atol=1.0)
