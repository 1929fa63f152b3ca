"""The transformed57 observation, the left/right mirror map and the env wrappers: the specification as tests."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs.base import Env, State
from conftest import NUM_ENVS, Compiled

from l2r_jax.envs import model as mdl
from l2r_jax.envs.mjx_env import RunEnv
from l2r_jax.envs.model import LEG_JOINTS, OBSERVED_BODIES
from l2r_jax.envs.task import NO_OBSTACLE, OBS_LAYOUTS, observation, strength_scale
from l2r_jax.envs.transform import (
    MIRROR_ACTION,
    MIRROR_PERMUTATIONS,
    RAW41_NAMES,
    TRANSFORMED57_NAMES,
    TRANSFORMED57_SLICES,
    mirror_action,
    mirror_observation,
    transformed_observation,
)
from l2r_jax.envs.wrappers import (
    FrameSkip,
    SurvivalShaping,
    TransformedObservation,
    make_env,
    survival_shaped,
)

HALF = NUM_ENVS // 2
MOVING = ("head", "torso", "toes_l", "toes_r", "talus_l", "talus_r")  # bodies with a velocity entry
NO_OBSTACLES = np.tile(NO_OBSTACLE, 3)


@pytest.fixture(scope="module")
def transformed(flat):
    return Compiled(TransformedObservation(flat.env))


@pytest.fixture(scope="module")
def round2_start(round2):
    """The transformed reset of 8 round-2 courses (difficulty 2, 10 obstacles), as numpy."""
    return jax.tree.map(np.asarray, Compiled(TransformedObservation(round2.env)).reset_batch(seed=2))


@pytest.fixture(scope="module")
def walk(transformed):
    """Reset and 3 steps of random excitations; envs HALF: take the mirrored excitations of envs :HALF."""
    states = [transformed.reset_batch(seed=1)]
    for key in jax.random.split(jax.random.PRNGKey(7), 3):
        a = jax.random.uniform(key, (HALF, 18))
        states.append(transformed.step(states[-1], jnp.concatenate([a, mirror_action(jnp, a)])))
    return states


# -- layouts --------------------------------------------------------------------------------


def test_layouts_have_41_and_57_named_entries():
    assert OBS_LAYOUTS == {"raw41": 41, "transformed57": 57}
    assert len(set(RAW41_NAMES)) == 41 and len(set(TRANSFORMED57_NAMES)) == 57
    blocks = list(TRANSFORMED57_SLICES.values())
    assert blocks[0].start == 0 and blocks[-1].stop == 57
    assert all(a.stop == b.start for a, b in zip(blocks, blocks[1:]))
    names = lambda block: TRANSFORMED57_NAMES[TRANSFORMED57_SLICES[block]]
    assert names("pelvis") == (
        "pelvis_tilt",
        "pelvis_ty",
        "pelvis_tilt_speed",
        "pelvis_tx_speed",
        "pelvis_ty_speed",
    )
    assert names("joint_angles") == LEG_JOINTS
    assert names("joint_speeds") == tuple(f"{j}_speed" for j in LEG_JOINTS)
    assert names("com") == ("com_x_rel", "com_y", "com_vx", "com_vy")
    assert names("body_positions") == (
        "head_x_rel",
        "head_y",
        "pelvis_y",
        "torso_x_rel",
        "torso_y",
        "toes_l_x_rel",
        "toes_l_y",
        "toes_r_x_rel",
        "toes_r_y",
        "talus_l_x_rel",
        "talus_l_y",
        "talus_r_x_rel",
        "talus_r_y",
    )
    assert names("body_velocities") == tuple(f"{b}_v{c}" for b in MOVING for c in "xy")
    assert names("strengths") == ("strength_l", "strength_r")
    assert names("obstacles") == tuple(f"obstacle{i}_{c}" for i in range(3) for c in ("x_rel", "y", "radius"))
    assert RAW41_NAMES[22:36] == tuple(f"{b}_{c}" for b in OBSERVED_BODIES for c in "xy")


def test_wrapped_envs_report_their_sizes(transformed):
    env = transformed.env
    assert isinstance(env, Env) and env.unwrapped is env.env
    assert (env.observation_size, env.action_size, env.dt, env.backend) == (57, 18, 0.01, "mjx")
    skipped = FrameSkip(env, 3)
    assert (skipped.observation_size, skipped.action_size, skipped.dt) == (57, 18, pytest.approx(0.03))


# -- transformed57 on RunEnv states ---------------------------------------------------------


def test_transformed_entries_are_the_raw_ones_with_x_relative_to_the_pelvis(walk, transformed):
    s = walk[-1]
    t, raw = np.asarray(s.obs), np.asarray(s.info["raw_obs"])
    lay = transformed.env.layout
    np.testing.assert_array_equal(
        raw[:, 22:36], s.pipeline_state.xpos[:, lay.observed_bodies, :2].reshape(-1, 14)
    )
    assert (raw[:, 1] != 0).all()  # the pelvis moved
    np.testing.assert_array_equal(t[:, 0], raw[:, 0])
    np.testing.assert_array_equal(t[:, 1], raw[:, 2])
    np.testing.assert_array_equal(t[:, 2:17], raw[:, 3:18])
    np.testing.assert_allclose(t[:, 17], raw[:, 18] - raw[:, 1], atol=1e-6)
    np.testing.assert_array_equal(t[:, 18:21], raw[:, 19:22])
    bodies = raw[:, 22:36].copy()
    bodies[:, 0::2] -= raw[:, 1:2]  # x relative to the pelvis
    np.testing.assert_allclose(
        t[:, 21:34], np.delete(bodies, 2, axis=1), atol=1e-6
    )  # without the pelvis's own x
    np.testing.assert_array_equal(t[:, 46:48], raw[:, 36:38])
    np.testing.assert_array_equal(
        t[:, 48:57], np.tile(NO_OBSTACLES, (NUM_ENVS, 1))
    )  # no slots on the flat course
    assert (t.shape, t.dtype) == ((NUM_ENVS, 57), np.float32)


def test_body_velocities_are_finite_differences_over_one_control_step(walk, transformed):
    ids = [transformed.env.layout.observed_bodies[OBSERVED_BODIES.index(b)] for b in MOVING]
    for prev, s in zip(walk[1:], walk[2:]):
        dx = (s.pipeline_state.xpos[:, ids, :2] - prev.pipeline_state.xpos[:, ids, :2]).reshape(-1, 12)
        np.testing.assert_allclose(s.obs[:, 34:46], dx / 0.01, atol=1e-4)
        assert np.abs(s.obs[:, 34:46]).max() > 0.05  # the bodies move


def test_velocities_are_zero_at_reset_and_terminal_obs_is_obs(walk):
    s = walk[0]
    np.testing.assert_array_equal(s.obs[:, 34:46], 0.0)
    np.testing.assert_array_equal(s.info["terminal_obs"], s.obs)


def test_auto_reset_restarts_the_velocities_and_keeps_the_terminal_step_transformed(walk, transformed):
    s = walk[-1]
    action = jnp.full((NUM_ENVS, 18), 0.3, jnp.float32)
    going = transformed.step(s, action)
    ending = transformed.step(s.replace(info={**s.info, "steps": s.info["steps"] + 996}), action)  # step 1000
    assert ending.done.all() and not going.done.any()
    np.testing.assert_allclose(ending.info["terminal_obs"], going.obs, atol=1e-6)
    assert np.abs(ending.info["terminal_obs"][:, 34:46]).max() > 0.05  # the finished episode's velocities
    np.testing.assert_array_equal(ending.obs[:, 34:46], 0.0)
    np.testing.assert_array_equal(ending.obs, walk[0].obs)  # the new episode's first observation
    np.testing.assert_array_equal(ending.info["raw_obs"], walk[0].info["raw_obs"])


# -- obstacles ahead -------------------------------------------------------------------------


def brute_force_ahead(obstacles, active, pelvis_x):
    """(9,) the first three (x - pelvis x, y, r) with active and x + r >= pelvis x, by x, padded."""
    rows = sorted((x - pelvis_x, y, r) for (x, y, r), a in zip(obstacles, active) if a and x + r >= pelvis_x)
    return np.array(rows[:3] + [NO_OBSTACLE] * (3 - len(rows[:3]))).reshape(9)


def test_three_obstacles_ahead_match_a_brute_force_on_round2_courses(round2, round2_start):
    """The whole body moved to pelvis x = shift over round-2 courses (10 obstacles), some slots off."""
    s = round2_start
    lay, rng, counts = round2.env.layout, np.random.default_rng(0), set()
    px = lay.qpos[1]
    for i in range(NUM_ENVS):
        d = jax.tree.map(lambda x: x[i], s.pipeline_state)
        obstacles, strength, com = (
            s.info["course"].obstacles[i],
            s.info["course"].strength[i],
            s.info["raw_obs"][i, 18:22],
        )
        for shift in (0.0, 2.0, 4.5, 12.0, 25.0, 33.0, 40.0, 80.0):
            qpos, xpos = d.qpos.copy(), d.xpos.copy()
            qpos[px] += shift
            xpos[:, 0] += shift
            for active in (s.info["course"].active[i], rng.random(10) < 0.6):
                raw = observation(
                    np, qpos, d.qvel, xpos, com[:2] + [shift, 0], com[2:], obstacles, active, strength, lay
                )
                t = transformed_observation(np, raw, raw, obstacles, active)
                np.testing.assert_allclose(
                    t[48:57], brute_force_ahead(obstacles, active, qpos[px]), atol=1e-5
                )
                np.testing.assert_array_equal(t[48:51], raw[38:41])  # the first equals the raw observation's
                counts.add(int(np.sum(active & (obstacles[:, 0] + obstacles[:, 2] >= qpos[px]))))
    assert {0, 1, 2, 3} <= counts  # padded with 3, 2, 1 and no NO_OBSTACLE rows


def test_wrapped_round2_reset_reports_the_first_three_obstacles(round2_start):
    t, raw, course = round2_start.obs, round2_start.info["raw_obs"], round2_start.info["course"]
    np.testing.assert_array_equal(t[:, 48:51], raw[:, 38:41])
    np.testing.assert_allclose(t[:, 48:57], course.obstacles[:, :3].reshape(-1, 9), atol=1e-6)


def test_courses_without_obstacle_slots_pad_with_no_obstacle(walk):
    raw = np.asarray(walk[-1].info["raw_obs"])
    t = transformed_observation(
        np, raw, raw, np.zeros((NUM_ENVS, 0, 3), np.float32), np.zeros((NUM_ENVS, 0), bool)
    )
    np.testing.assert_array_equal(t[:, 48:57], np.tile(NO_OBSTACLES, (NUM_ENVS, 1)))
    one = transformed_observation(np, raw[0], raw[0], np.zeros((0, 3), np.float32), np.zeros(0, bool))
    np.testing.assert_array_equal(one, t[0])  # one env, no batch dimension


# -- mirror map -----------------------------------------------------------------------------


def swap(n, pairs):
    perm = np.arange(n)
    for right, left in pairs:
        perm[list(right)], perm[list(left)] = list(left), list(right)
    return perm


RAW41_SWAPS = [
    (range(6, 9), range(9, 12)),
    (range(12, 15), range(15, 18)),
    ((28, 29), (30, 31)),
    ((32, 33), (34, 35)),
    ((36,), (37,)),
]  # joints, speeds, toes, talus, strengths
T57_SWAPS = [
    (range(5, 8), range(8, 11)),
    (range(11, 14), range(14, 17)),
    ((26, 27), (28, 29)),
    ((30, 31), (32, 33)),
    ((38, 39), (40, 41)),
    ((42, 43), (44, 45)),
    ((46,), (47,)),
]


@pytest.mark.parametrize("layout, swaps", [("raw41", RAW41_SWAPS), ("transformed57", T57_SWAPS)])
def test_mirror_observation_swaps_the_legs_and_is_an_involution(layout, swaps):
    n = OBS_LAYOUTS[layout]
    np.testing.assert_array_equal(MIRROR_PERMUTATIONS[layout], swap(n, swaps))
    x = np.random.default_rng(0).normal(size=(5, n)).astype(np.float32)
    m = mirror_observation(np, x, layout)
    names = RAW41_NAMES if layout == "raw41" else TRANSFORMED57_NAMES
    index = {name: i for i, name in enumerate(names)}
    np.testing.assert_array_equal(m[:, index["hip_flexion_r"]], x[:, index["hip_flexion_l"]])
    np.testing.assert_array_equal(m[:, index["strength_l"]], x[:, index["strength_r"]])
    np.testing.assert_array_equal(m[:, index["com_vx"]], x[:, index["com_vx"]])
    np.testing.assert_array_equal(mirror_observation(np, m, layout), x)
    np.testing.assert_array_equal(mirror_observation(jnp, jnp.asarray(x), layout), m)


def test_mirror_action_swaps_the_right_and_left_muscles():
    np.testing.assert_array_equal(MIRROR_ACTION, np.r_[9:18, 0:9])
    a = np.random.default_rng(1).random((3, 18))
    np.testing.assert_array_equal(mirror_action(np, a)[:, :9], a[:, 9:])
    np.testing.assert_array_equal(
        mirror_action(jnp, mirror_action(jnp, jnp.asarray(a))), a.astype(np.float32)
    )


def test_mirror_observation_names_the_valid_layouts():
    with pytest.raises(ValueError, match="raw41.*transformed57"):
        mirror_observation(np, np.zeros(41), "raw")


def test_transforming_commutes_with_mirroring(walk):
    for prev, s in zip(walk[:-1], walk[1:]):
        raw, before = np.asarray(s.info["raw_obs"]), np.asarray(prev.info["raw_obs"])
        empty = np.zeros((0, 3), np.float32), np.zeros(0, bool)
        mirrored = transformed_observation(
            np, mirror_observation(np, raw, "raw41"), mirror_observation(np, before, "raw41"), *empty
        )
        np.testing.assert_array_equal(
            mirrored,
            mirror_observation(np, transformed_observation(np, raw, before, *empty), "transformed57"),
        )


def test_the_default_pose_is_its_own_mirror_image(walk, round2_start):
    raw, t = np.asarray(walk[0].info["raw_obs"]), np.asarray(walk[0].obs)
    np.testing.assert_array_equal(mirror_observation(np, raw, "raw41"), raw)
    np.testing.assert_array_equal(mirror_observation(np, t, "transformed57"), t)
    raw = round2_start.info["raw_obs"]  # difficulty 2: the strengths differ, and swap
    expected = raw.copy()
    expected[:, [36, 37]] = raw[:, [37, 36]]
    assert (raw[:, 36] != raw[:, 37]).all()
    np.testing.assert_array_equal(mirror_observation(np, raw, "raw41"), expected)


def c_observation(m, lay, qpos, qvel):
    """raw41 of a flat-course pose, in C MuJoCo."""
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(m, d)
    b = lay.human_bodies
    com = d.subtree_com[lay.human_root]
    com_vel = mdl.com_velocity(np, d.cvel[b], d.xipos[b], com, m.body_mass[b])
    return observation(
        np, d.qpos, d.qvel, d.xpos, com, com_vel, np.zeros((0, 3)), np.zeros(0, bool), np.ones(2), lay
    )


def test_a_mirrored_pose_is_observed_as_the_mirrored_observation(walk, transformed):
    """Any pose with its right and left leg coordinates swapped (knee translations included)."""
    m, lay = transformed.env.mj_model, transformed.env.layout
    joints = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)]
    right = [j for j, n in enumerate(joints) if "_r" in n]
    left = [joints.index(joints[j].replace("_r", "_l")) for j in right]
    qpos_perm, qvel_perm = np.arange(m.nq), np.arange(m.nv)
    for p, adr in ((qpos_perm, m.jnt_qposadr), (qvel_perm, m.jnt_dofadr)):
        p[adr[right]], p[adr[left]] = adr[left], adr[right]
    d = walk[-1].pipeline_state
    for i in range(NUM_ENVS):
        qpos, qvel = np.asarray(d.qpos[i], float), np.asarray(d.qvel[i], float)
        np.testing.assert_allclose(
            mirror_observation(np, c_observation(m, lay, qpos, qvel), "raw41"),
            c_observation(m, lay, qpos[qpos_perm], qvel[qvel_perm]),
            atol=1e-9,
        )


def test_mirrored_excitations_from_the_symmetric_default_pose_give_the_mirrored_motion(walk):
    for s in walk[1:]:
        obs = np.asarray(s.obs)
        # up to float32 round-off, which the finite-difference velocities scale by 1/0.01
        np.testing.assert_allclose(mirror_observation(np, obs[:HALF], "transformed57"), obs[HALF:], atol=2e-4)


def test_the_model_is_mirror_symmetric_but_for_the_ankle_ranges_and_the_2017_strength_quirk(flat):
    m = flat.env.mj_model
    ids = lambda kind, names: [mujoco.mj_name2id(m, kind, n) for n in names]
    body = mujoco.mjtObj.mjOBJ_BODY
    r = ids(body, ["femur_r", "tibia_r", "talus_r", "calcn_r", "toes_r"])
    left = ids(body, ["femur_l", "tibia_l", "talus_l", "calcn_l", "toes_l"])
    flip = np.array([1, 1, -1])
    np.testing.assert_array_equal(m.body_mass[r], m.body_mass[left])
    np.testing.assert_array_equal(m.body_pos[r], m.body_pos[left] * flip)
    np.testing.assert_array_equal(m.body_ipos[r], m.body_ipos[left] * flip)
    feet_r, feet_l = (
        ids(mujoco.mjtObj.mjOBJ_GEOM, ["r_heel", "r_toe"]),
        ids(mujoco.mjtObj.mjOBJ_GEOM, ["l_heel", "l_toe"]),
    )
    np.testing.assert_array_equal(m.geom_pos[feet_r], m.geom_pos[feet_l] * flip)
    np.testing.assert_array_equal(m.geom_size[feet_r], m.geom_size[feet_l])
    for field in ("actuator_gainprm", "actuator_biasprm", "actuator_dynprm", "actuator_lengthrange"):
        np.testing.assert_array_equal(getattr(m, field)[:9], getattr(m, field)[9:], err_msg=field)
    lig = flat.env.layout.ligament_params
    np.testing.assert_array_equal(lig[:3], lig[3:])
    joint = mujoco.mjtObj.mjOBJ_JOINT
    jr, jl = ids(joint, LEG_JOINTS[:3]), ids(joint, LEG_JOINTS[3:])
    np.testing.assert_array_equal(m.jnt_range[jr[:2]], m.jnt_range[jl[:2]])
    np.testing.assert_allclose(m.jnt_range[[jr[2], jl[2]], 1], [np.pi / 2, np.pi / 3])  # as in the .osim file
    assert not m.jnt_limited[jr + jl].any()  # ranges are not enforced: the ligaments limit the joints
    strength = np.array([0.7, 0.9])  # (left, right)
    for quirks, symmetric in ((False, True), (True, False)):
        scale = strength_scale(np, 18, strength, quirks)
        assert (
            np.array_equal(mirror_action(np, scale), strength_scale(np, 18, strength[::-1], quirks))
            == symmetric
        )


# -- FrameSkip and make_env -----------------------------------------------------------------


class Counter(Env):
    """A stub env: obs = steps so far; reward = steps * sum(action); ends at step 2 and restarts."""

    def reset(self, rng):
        z = jnp.zeros(())
        return State(
            None,
            jnp.zeros(1),
            z,
            z,
            {"reward/a": z, "last": z},
            {"steps": jnp.zeros((), jnp.int32), "terminal_obs": jnp.zeros(1)},
        )

    def step(self, state, action):
        n = state.info["steps"] + 1
        done, obs = n >= 2, n[None].astype(jnp.float32)
        r = n * action.sum()
        return State(
            None,
            jnp.where(done, 0.0, obs),
            r,
            done.astype(jnp.float32),
            {"reward/a": r, "last": obs[0]},
            {"steps": jnp.where(done, 0, n), "terminal_obs": obs},
        )

    observation_size, action_size, backend = 1, 2, "stub"


def test_frame_skip_1_is_the_wrapped_env():
    env, action = Counter(), jnp.array([0.5, 1.0])
    s = env.reset(None)
    for _ in range(3):
        expected = env.step(s, action)
        jax.tree.map(np.testing.assert_array_equal, jax.jit(FrameSkip(env, 1).step)(s, action), expected)
        s = expected


def test_frame_skip_sums_rewards_and_freezes_once_the_episode_ended():
    s = jax.jit(FrameSkip(Counter(), 3).step)(Counter().reset(None), jnp.array([0.5, 1.0]))
    assert (float(s.reward), float(s.done), float(s.metrics["reward/a"]), float(s.metrics["last"])) == (
        4.5,
        1,
        4.5,
        2,
    )
    assert (float(s.obs[0]), float(s.info["terminal_obs"][0]), int(s.info["steps"])) == (0, 2, 0)


def test_frame_skip_3_equals_three_steps_of_the_same_action(walk, transformed):
    """Envs HALF: end their episode at the second sub-step: the third is not applied."""
    s = walk[-1]
    s = s.replace(info={**s.info, "steps": s.info["steps"].at[HALF:].set(998)})
    action = jax.random.uniform(jax.random.PRNGKey(11), (NUM_ENVS, 18))
    out = jax.tree.map(np.asarray, jax.jit(jax.vmap(FrameSkip(transformed.env, 3).step))(s, action))
    plain = [s]
    for _ in range(3):
        plain.append(jax.tree.map(np.asarray, transformed.step(plain[-1], action)))
    pick = lambda f: np.concatenate([f(plain[3])[:HALF], f(plain[2])[HALF:]])
    summed = lambda f: np.concatenate(
        [sum(f(p) for p in plain[1:])[:HALF], sum(f(p) for p in plain[1:3])[HALF:]]
    )
    np.testing.assert_array_equal(out.done, [0] * HALF + [1] * HALF)
    np.testing.assert_allclose(out.reward, summed(lambda p: p.reward), atol=1e-6)
    np.testing.assert_allclose(
        out.metrics["reward/progress"], summed(lambda p: p.metrics["reward/progress"]), atol=1e-6
    )
    np.testing.assert_allclose(out.metrics["pelvis_x"], pick(lambda p: p.metrics["pelvis_x"]), atol=1e-6)
    for key in (
        "terminal_obs",
        "raw_obs",
        "steps",
    ):  # two XLA programs, float32: velocities differ by up to 8e-5 rad/s
        np.testing.assert_allclose(out.info[key], pick(lambda p: p.info[key]), atol=2e-4, err_msg=key)
    np.testing.assert_allclose(out.obs, pick(lambda p: p.obs), atol=2e-4)
    np.testing.assert_allclose(out.pipeline_state.qpos, pick(lambda p: p.pipeline_state.qpos), atol=1e-6)


@pytest.mark.parametrize("k", [0, -1, 2.0])
def test_frame_skip_must_be_a_positive_int(k):
    with pytest.raises(ValueError, match="frame_skip"):
        FrameSkip(Counter(), k)
    with pytest.raises(ValueError, match="frame_skip"):
        make_env(frame_skip=k)


class Scripted(Env):
    """A stub env whose step reward is 0.25 m of progress and whose action is (done, truncation)."""

    def reset(self, rng):
        z = jnp.zeros(())
        return State(None, jnp.zeros(1), z, z, {"reward/progress": z}, {"truncation": z})

    def step(self, state, action):
        r = jnp.asarray(0.25)
        return State(None, jnp.zeros(1), r, action[0], {"reward/progress": r}, {"truncation": action[1]})

    observation_size, action_size, backend = 1, 2, "stub"


@pytest.mark.parametrize(
    "done, truncation, shaping",
    [(0, 0, 0.01), (1, 1, 0.01), (1, 0, -0.5)],
    ids=["going_on", "step_limit", "fall"],
)
def test_survival_shaping_pays_every_step_but_a_fall_charges_the_fall_and_leaves_progress_alone(
    done, truncation, shaping
):
    env = SurvivalShaping(Scripted(), alive_bonus=0.01, fall_penalty=0.5)
    assert float(env.reset(None).metrics["reward/shaping"]) == 0
    s = jax.jit(env.step)(env.reset(None), jnp.array([done, truncation], jnp.float32))
    assert float(s.reward) == pytest.approx(0.25 + shaping)
    assert float(s.metrics["reward/shaping"]) == pytest.approx(shaping)
    assert float(s.metrics["reward/progress"]) == 0.25


def test_survival_shaping_wraps_frame_skip_paying_per_env_step():
    env = SurvivalShaping(FrameSkip(Scripted(), 3), alive_bonus=0.01)
    s = jax.jit(env.step)(env.reset(None), jnp.zeros(2))
    assert float(s.metrics["reward/shaping"]) == pytest.approx(0.01) and float(s.reward) == pytest.approx(
        0.76
    )


def test_survival_shaped_wraps_only_when_a_bonus_or_penalty_is_set():
    env = Scripted()
    assert survival_shaped(env) is env and survival_shaped(env, 0.0, 0.0) is env
    shaped = survival_shaped(env, fall_penalty=0.5)
    assert isinstance(shaped, SurvivalShaping) and (shaped.alive_bonus, shaped.fall_penalty) == (0.0, 0.5)


def test_make_env_composes_the_wrappers_and_names_the_valid_observations():
    with pytest.raises(ValueError, match="'raw41', 'transformed57'.*'pixels'"):
        make_env(obs="pixels")
    env = make_env(obs="transformed57", frame_skip=2, difficulty=1)
    assert isinstance(env, FrameSkip) and isinstance(env.env, TransformedObservation)
    assert isinstance(env.unwrapped, RunEnv) and env.unwrapped.config.difficulty == 1
    assert (env.observation_size, env.dt) == (57, pytest.approx(0.02))
