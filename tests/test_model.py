"""The MJCF model: structure, kinematics, ligaments, contact, and its conversion from the .osim.

Most of it is physics-independent (skeleton, ligaments); ``mj`` builds it for the MuJoCo physics,
whose muscles, tendons and contact pairs the MJCF also holds; the OpenSim-like physics' build
drops those (tests at the end)."""

import mujoco
import numpy as np
import pytest
from mujoco import mjx

from l2r_jax.envs import model as mdl
from l2r_jax.names import MUSCLE_NAMES
from l2r_jax.opensim import convert, osim
from l2r_jax.physics import step as physics

# Default-pose body origins and centre of mass measured in OpenSim 4.6 (runenv-2017 spec), m.
OPENSIM_DEFAULT = {
    "pelvis": (0.0, 0.91),
    "head": (0.0072, 1.5366),
    "torso": (-0.0965, 0.9964),
    "toes_r": (0.008, -0.0274),
    "talus_r": (-0.1197, 0.023),
}
OPENSIM_COM = (-0.0697, 0.9708)


@pytest.fixture(scope="module")
def mj():
    m = mdl.build(0, physics="mujoco")
    return m, mdl.at_rest(m)


def simulate(m, actions):
    """C MuJoCo from the keyframe through control steps of the given excitations."""
    ligaments = mdl.LigamentReader(mdl.layout(m))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    for a in actions:
        mdl.control_step(m, d, ligaments, a, round(0.01 / m.opt.timestep))
    return d


def test_loads_in_mujoco_and_mjx(mj):
    m, _ = mj
    mx = mjx.put_model(m)
    assert mx.nq == m.nq == 13 and mx.nu == 18


def test_actuators_are_the_18_muscles_in_challenge_order(mj):
    m, _ = mj
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu)]
    assert names == list(MUSCLE_NAMES)
    assert names[:9] == [
        "hamstrings_r",
        "bifemsh_r",
        "glut_max_r",
        "iliopsoas_r",
        "rect_fem_r",
        "vasti_r",
        "gastroc_r",
        "soleus_r",
        "tib_ant_r",
    ]
    assert all(m.actuator_dyntype == mujoco.mjtDyn.mjDYN_MUSCLE)
    assert all(m.actuator_gaintype == mujoco.mjtGain.mjGAIN_MUSCLE)
    assert all(m.actuator_biastype == mujoco.mjtBias.mjBIAS_MUSCLE)
    np.testing.assert_allclose(m.actuator_dynprm[:, :2], np.tile([0.01, 0.04], (18, 1)))


def test_nine_independent_degrees_of_freedom(mj):
    m, _ = mj
    # 13 dofs, of which the 4 knee slides are each tied to a knee angle by a joint equality.
    assert m.nv == 13
    assert m.neq == 4 and all(m.eq_type == mujoco.mjtEq.mjEQ_JOINT)
    coupled = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in m.eq_obj1id}
    assert coupled == {"knee_angle_r_tx", "knee_angle_r_ty", "knee_angle_l_tx", "knee_angle_l_ty"}
    assert m.nv - m.neq == 9
    assert not any(m.jnt_limited)  # OpenSim does not clamp coordinates; ligaments resist


def test_default_pose_matches_opensim(mj):
    m, d = mj
    for body, xy in OPENSIM_DEFAULT.items():
        np.testing.assert_allclose(d.body(body).xpos[:2], xy, atol=5e-4, err_msg=body)
    np.testing.assert_allclose(d.subtree_com[d.body("pelvis").id][:2], OPENSIM_COM, atol=5e-4)
    assert m.body_subtreemass[d.body("pelvis").id] == pytest.approx(79.6646, abs=1e-3)
    np.testing.assert_allclose(m.opt.gravity, [0, -9.80665, 0])


def test_ankle_ranges_differ_left_and_right_as_in_the_file(mj):
    m, _ = mj
    np.testing.assert_allclose(m.joint("ankle_angle_r").range, [-1.5708, 1.5708], atol=1e-4)
    np.testing.assert_allclose(m.joint("ankle_angle_l").range, [-1.0472, 1.0472], atol=1e-4)


def test_knee_translation_follows_the_spline_during_motion(mj, osim_path):
    m, _ = mj
    d = simulate(m, np.random.default_rng(0).uniform(0, 1, (30, 18)))
    tibia = osim.load(osim_path).body("tibia_r")
    q = d.joint("knee_angle_r").qpos[0]
    sx, sy = tibia.translation_splines
    assert d.joint("knee_angle_r_tx").qpos[0] == pytest.approx(float(sx(q)), abs=1e-3)
    assert d.joint("knee_angle_r_ty").qpos[0] == pytest.approx(float(sy(q)), abs=1e-3)


DEG = np.pi / 180


@pytest.mark.parametrize(
    "q_deg, qdot, expected",
    [
        (0.0, 0.0, 0.0),  # inside the limits: no torque
        (120.0, 5.0, 0.0),  # at the upper limit the ramp is 0
        (135.0, 0.0, -20 * 15),  # past the transition: full stiffness, 20 N m/deg * 15 deg
        (125.0, 0.0, -20 * 5 * 0.5),  # halfway through the transition: quintic step = 0.5
        (-45.0, 0.0, 20 * 15),  # past the lower limit
        (135.0, 2.0, -20 * 15 - 0.25 / DEG * 2.0),  # damping 0.25 N m s/deg at full ramp
    ],
)
def test_ligament_law_is_opensims_coordinate_limit_force(mj, q_deg, qdot, expected):
    m, _ = mj
    lay = mdl.layout(m)
    q = np.full(6, q_deg * DEG)
    tau = mdl.ligament_torques(np, q, np.full(6, qdot), lay.ligament_params)
    assert tau[0] == pytest.approx(expected, rel=1e-6, abs=1e-9)  # hip_flexion_r: [-30, 120] deg


def test_ligament_law_on_floats_equals_the_array_law(mj):
    """The C MuJoCo loops' float path: inside the limits, through the transitions, beyond them."""
    lay = mdl.layout(mj[0])
    params = lay.ligament_params
    low, up, transition = params[:, 1], params[:, 2], params[:, 4]
    s = np.linspace(-0.5, 2.5, 121)[:, None]  # transitions beyond each limit: 0 at it, 1 full stiffness
    q = np.concatenate([low - s * transition, up + s * transition, np.linspace(low, up, 41)])  # (283, 6)
    for qdot in (-10.0, -0.3, 0.0, 2.0, 25.0):
        qd = np.full_like(q, qdot)
        expected = mdl.ligament_torques(np, q, qd, params)
        floats = [mdl.ligament_torques_floats(a, b, params.tolist()) for a, b in zip(q.tolist(), qd.tolist())]
        np.testing.assert_array_equal(floats, expected)
    assert (
        np.abs(expected).max() > 500 and (expected == 0).mean() > 0.25
    )  # 25 deg beyond: > 20 N m/deg * 25 deg


def test_ligament_reader_reads_the_coordinates_of_mujoco_data(mj):
    m, _ = mj
    lay = mdl.layout(m)
    d = simulate(m, np.random.default_rng(2).uniform(0, 1, (30, 18)))
    d.qpos[lay.qpos[3:]] = lay.ligament_params[:, 2] + [
        0.05,
        0.1,
        0.2,
        -0.3,
        0.15,
        0.01,
    ]  # some beyond their limits
    d.qvel[lay.qvel[3:]] = [1.0, -2.0, 3.0, -4.0, 5.0, -6.0]
    expected = mdl.ligament_torques(np, d.qpos[lay.qpos[3:]], d.qvel[lay.qvel[3:]], lay.ligament_params)
    assert (expected != 0).sum() == 5
    np.testing.assert_array_equal(mdl.LigamentReader(lay)(d), expected)


def test_knee_and_ankle_ligament_limits(mj):
    lay = mdl.layout(mj[0])
    np.testing.assert_allclose(lay.ligament_params[1, 1:3] / DEG, [-140, 10])
    np.testing.assert_allclose(lay.ligament_params[2, 1:3] / DEG, [-40, 20])


def test_standing_vertical_force_per_foot_close_to_opensim(mj):
    m, d = mj
    per_foot = {"r": 0.0, "l": 0.0}
    force = np.zeros(6)
    for i in range(d.ncon):
        mujoco.mj_contactForce(m, d, i, force)
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, d.contact[i].geom2)
        per_foot[name[0]] += force[0]
    for side, f in per_foot.items():
        assert f == pytest.approx(784.2, rel=0.1), side  # OpenSim 4.6: 297 heel + 487 toe


def test_default_start_is_stable_without_excitation(mj):
    m, _ = mj
    lay = mdl.layout(m)
    d = simulate(m, np.zeros((50, 18)))  # 0.5 s
    assert np.isfinite(d.qpos).all() and d.qpos[lay.qpos[2]] > 0.65


def test_obstacles_collide_only_with_the_feet():
    m = mdl.build(3, physics="mujoco")
    lay = mdl.layout(m)
    assert len(lay.obstacle_mocap) == 3
    pairs = {
        frozenset(
            (
                mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, a),
                mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, b),
            )
        )
        for a, b in zip(m.pair_geom1, m.pair_geom2)
    }
    feet = ("r_heel", "r_toe", "l_heel", "l_toe")
    assert pairs == {frozenset((f"obstacle_{i}", f)) for i in range(3) for f in feet} | {
        frozenset(("ground", f)) for f in feet
    }
    assert not any(m.geom_contype) and not any(m.geom_conaffinity)  # explicit pairs only
    np.testing.assert_allclose(m.geom_size[lay.obstacle_geoms, 0], 0.1)


def test_build_rejects_too_many_obstacles():
    with pytest.raises(ValueError, match="max_obstacles"):
        mdl.build(21)


# Values set by the converter's least-squares fits. Some of those optima are flat (the vasti's
# via point and wrapping cylinder trade off), so their digits move with numpy, scipy and OpenSim
# builds; they are checked by what they give, the paths' moment arms and length changes.
FITTED = {
    ("site", "pos"),
    ("geom", "pos"),
    ("geom", "size"),
    ("muscle", "lengthrange"),
    ("muscle", "lmin"),
    ("muscle", "lmax"),
    ("muscle", "fpmax"),
}


def test_converter_regenerates_the_committed_mjcf(osim_path, tmp_path):
    """The same elements, names and attributes; every value that is not fitted within 0.1 %; the
    fitted paths as good as the committed ones (moment arms within 0.5 % of their peak RMS,
    length changes within 0.2 mm, against the original model's paths)."""
    import xml.etree.ElementTree as ET

    out = tmp_path / "gait.xml"
    convert.main([str(osim_path), "-o", str(out)])
    made, committed = list(ET.parse(out).getroot().iter()), list(ET.parse(mdl.MODEL_PATH).getroot().iter())
    assert [(e.tag, e.get("name"), e.keys()) for e in made] == [
        (e.tag, e.get("name"), e.keys()) for e in committed
    ]
    for a, b in zip(made, committed):
        for key in a.keys():
            if (a.tag, key) in FITTED or a.get(key) == b.get(key):
                continue
            np.testing.assert_allclose(
                np.array(a.get(key).split(), float),
                np.array(b.get(key).split(), float),
                rtol=1e-3,
                atol=1e-9,
                err_msg=f"{a.tag} {a.get('name')} {key}",
            )
    model = osim.load(osim_path)
    quality = [
        convert.measure_paths(model, mujoco.MjModel.from_xml_path(str(p))) for p in (out, mdl.MODEL_PATH)
    ]
    for name, fit in quality[0].items():
        ref = quality[1][name]
        assert fit["length_change_max_error_m"] == pytest.approx(
            ref["length_change_max_error_m"], abs=2e-4
        ), name
        for coord, arm in fit["moment_arm"].items():
            assert arm["rms_rel"] == pytest.approx(ref["moment_arm"][coord]["rms_rel"], abs=5e-3), (
                name,
                coord,
            )


def test_simm_spline_passes_through_knots_and_extends_linearly():
    x = np.array([0.0, 1.0, 2.0, 3.0, 5.0])
    y = np.array([0.0, 1.0, 0.0, 2.0, 1.0])
    s = osim.SimmSpline(x, y)
    np.testing.assert_allclose(s(x), y, atol=1e-12)
    slope = (s(5.0) - s(5.0 - 1e-6)) / 1e-6
    assert s(6.0) == pytest.approx(1.0 + slope, rel=1e-4)
    with pytest.raises(ValueError):
        osim.SimmSpline([0, 1, 2], [0, 1, 0])


def test_converter_refuses_a_file_that_is_not_a_model(tmp_path):
    bad = tmp_path / "bad.osim"
    bad.write_text("<OpenSimDocument/>")
    with pytest.raises(ValueError, match="no <Model>"):
        osim.load(bad)


def test_muscle_paths_against_the_original_geometry(osim_path):
    """Measured path approximation (convert.measure_paths, 7 poses per joint): exact where the
    original has only fixed points; length changes within 6 mm (a constant offset goes into the
    muscle's length map; measured 5.5 mm) and moment arms within 10 % RMS of peak everywhere (measured 9.2 %,
    gastroc about the knee), wrapping cylinders included."""
    report = convert.measure_paths(
        osim.load(osim_path), mujoco.MjModel.from_xml_path(str(mdl.MODEL_PATH)), n=7
    )
    for name in ("glut_max_r", "soleus_r", "tib_ant_l"):
        assert report[name]["length_max_error_m"] < 1e-6, name
    for name, r in report.items():
        assert r["length_change_max_error_m"] < 0.006, name
        for coordinate, arm in r["moment_arm"].items():
            assert arm["rms_rel"] < 0.10, (name, coordinate, arm)
    assert report["hamstrings_r"]["moment_arm"]["hip_flexion_r"]["rms_rel"] < 0.02
    assert report["iliopsoas_l"]["moment_arm"]["hip_flexion_l"]["rms_rel"] < 0.02  # wrapped


def test_wrapping_cylinders_replace_the_conditional_points_they_stand_for(mj):
    m, _ = mj
    for muscle, wrap in convert.WRAPS.items():
        for side in "rl":
            name = f"{muscle}_{side}"
            assert m.geom(f"{name}-wrap").type == mujoco.mjtGeom.mjGEOM_CYLINDER
            assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{name}-{wrap.point}") == -1


def test_com_velocity_equals_mujocos_subtree_velocity(mj):
    m, _ = mj
    lay = mdl.layout(m)
    d = simulate(m, np.random.default_rng(1).uniform(0, 1, (20, 18)))
    mujoco.mj_subtreeVel(m, d)
    b, root = lay.human_bodies, lay.human_root
    v = mdl.com_velocity(np, d.cvel[b], d.xipos[b], d.subtree_com[root], m.body_mass[b])
    assert np.linalg.norm(d.subtree_linvel[root]) > 0.05
    np.testing.assert_allclose(v, d.subtree_linvel[root], atol=1e-10)


def test_opensim_physics_build_leaves_muscles_tendons_and_contacts_to_l2r_jax():
    m = mdl.build(3)  # physics="opensim", the default
    assert (m.nu, m.na, m.ntendon, m.npair) == (0, 0, 0, 0)
    assert m.nuserdata == physics.USERDATA_SIZE
    assert m.nv == 13 and m.neq == 4  # the skeleton and the knee equalities stay MuJoCo's
    assert len(mdl.layout(m).obstacle_mocap) == 3
    with pytest.raises(ValueError, match="physics must be one of"):
        mdl.build(0, physics="bullet")


def test_custom_data_holds_the_opensim_physics(mj):
    """The converter's Thelen parameters, polynomial paths and contact materials, as read back."""
    p = physics.Physics.from_model(mdl.build(0))
    assert p.muscles.size == 18 and p.paths.size == 18
    np.testing.assert_allclose(
        p.muscles.max_isometric_force[:9],
        [
            4105.465574,
            557.11475409836,
            3337.583607,
            2697.344262,
            2191.74098360656,
            9593.95082,
            4690.57377,
            7924.996721,
            2116.818162,
        ],
        rtol=1e-8,
    )
    np.testing.assert_allclose(p.muscles.default_fiber_length, 0.1)  # the Muscle default, not l_opt
    np.testing.assert_allclose(p.muscles.fmax_tendon_strain[6:8], 0.1)  # gastroc, soleus
    assert p.ground.static_friction == p.ground.dynamic_friction == pytest.approx(0.8)
    assert p.ground.transition_velocity == pytest.approx(0.1)
    assert p.obstacle.dissipation == pytest.approx(1e-5) and p.obstacle.dynamic_friction == 0.0
