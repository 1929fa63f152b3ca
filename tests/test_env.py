"""RunEnv, the graded 2017 environment in MJX: the specification as tests."""

import subprocess
import sys
from pathlib import Path

import brax.envs.base
import jax
import jax.extend
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import NUM_ENVS, zeros_action

import l2r_jax
from l2r_jax.envs import model as mdl
from l2r_jax.envs.cpu_env import CpuRunEnv
from l2r_jax.envs.obstacles import obstacles_2017
from l2r_jax.physics import contact
from l2r_jax.physics import step as physics_module


def first(tree, i=0):
    return jax.tree.map(lambda x: x[i], tree)


def test_implements_brax_env(flat):
    env = flat.env
    assert isinstance(env, brax.envs.base.Env)
    assert (env.observation_size, env.action_size, env.backend, env.dt) == (41, 18, "mjx", 0.01)
    assert env.n_substeps * env.mj_model.opt.timestep == pytest.approx(0.01)


def dot_precisions(jaxpr, skip=()) -> list:
    """The ``precision`` of every matrix product in a jaxpr, sub-jaxprs (scan, cond, ...) included,
    but for those inside the primitives named in ``skip``."""
    out = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            out.append(eqn.params["precision"])
        if eqn.primitive.name not in skip:
            for sub in jax.extend.core.jaxprs_in_params(eqn.params):
                out += dot_precisions(sub, skip)
    return out


def test_physics_matrix_products_are_exact_float32_unless_asked_otherwise(flat):
    """On an H100 JAX's default precision multiplies float32 matrices in TensorFloat32 (10-bit
    mantissas); RunEnv asks for full float32 in reset and step, auto-reset included. With
    "default", only ``jnp.linalg.solve``'s own products (its custom_linear_solve) stay exact."""
    highest = (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)
    state = flat.env.reset(jax.random.PRNGKey(0))
    step = dot_precisions(jax.make_jaxpr(flat.env.step)(state, jnp.zeros(18)).jaxpr)
    reset = dot_precisions(jax.make_jaxpr(flat.env.reset)(jax.random.PRNGKey(0)).jaxpr)
    assert len(step) > 10 and set(step) == {highest} and set(reset) <= {highest}
    fast = l2r_jax.RunEnv(physics_precision="default")
    fast_step = dot_precisions(
        jax.make_jaxpr(fast.step)(state, jnp.zeros(18)).jaxpr, skip=("custom_linear_solve",)
    )
    assert len(fast_step) > 10 and highest not in fast_step
    with pytest.raises(ValueError, match="physics_precision must be one of"):
        l2r_jax.RunEnv(physics_precision="tf32")


@pytest.mark.parametrize("name", ["flat", "round2"])
def test_jitted_reset_and_step_over_a_batch_have_shapes_and_no_nans(name, request):
    c = request.getfixturevalue(name)
    state = c.reset_batch()
    key = jax.random.PRNGKey(3)
    for _ in range(3):
        key, k = jax.random.split(key)
        state = c.step(state, jax.random.uniform(k, (NUM_ENVS, 18)))
    assert state.obs.shape == (NUM_ENVS, 41) and state.obs.dtype == jnp.float32
    assert state.reward.shape == state.done.shape == (NUM_ENVS,)
    assert np.isfinite(state.obs).all() and np.isfinite(state.reward).all()
    assert not state.done.any()


def test_reset_observation_equals_mujoco_data_and_the_spec(flat):
    obs = np.asarray(flat.reset_batch().obs[0])
    m = flat.env.mj_model
    d = mdl.at_rest(m)
    mujoco.mj_subtreeVel(m, d)
    joint = lambda n: d.joint(n).qpos[0]
    pelvis = d.body("pelvis").id
    expected = np.concatenate(
        [
            [joint("pelvis_tilt"), joint("pelvis_tx"), joint("pelvis_ty")],
            np.zeros(3),
            [
                joint(n)
                for n in (
                    "hip_flexion_r",
                    "knee_angle_r",
                    "ankle_angle_r",
                    "hip_flexion_l",
                    "knee_angle_l",
                    "ankle_angle_l",
                )
            ],
            np.zeros(6),
            d.subtree_com[pelvis][:2],
            d.subtree_linvel[pelvis][:2],
            *[
                d.body(b).xpos[:2]
                for b in ("head", "pelvis", "torso", "toes_l", "toes_r", "talus_l", "talus_r")
            ],
            [1.0, 1.0],
            [100.0, 0.0, 0.0],
        ]
    )
    np.testing.assert_allclose(obs, expected, atol=1e-6)
    # OpenSim 4.6 at reset: pelvis (x, y) = (0, 0.91), tilt -0.05; centre of mass; head.
    np.testing.assert_allclose(
        obs[[0, 1, 2, 18, 19, 22, 23]], [-0.05, 0, 0.91, -0.0697, 0.9708, 0.0072, 1.5366], atol=5e-4
    )


def test_reward_is_pelvis_progress_minus_ligament_penalty(flat):
    state = flat.reset_batch()
    nxt = flat.step(state, jax.random.uniform(jax.random.PRNGKey(0), (NUM_ENVS, 18)))
    lay = flat.env.layout
    for i in range(NUM_ENVS):
        q0 = np.asarray(state.pipeline_state.qpos[i], float)
        q1, qd1 = np.asarray(nxt.pipeline_state.qpos[i], float), np.asarray(nxt.pipeline_state.qvel[i], float)
        tau = mdl.ligament_torques(np, q1[lay.qpos[3:]], qd1[lay.qvel[3:]], lay.ligament_params)
        expected = (q1[lay.qpos[1]] - q0[lay.qpos[1]]) - 1e-7 * np.sqrt(np.sum(tau**2))
        assert float(nxt.reward[i]) == pytest.approx(expected, abs=1e-6)
        assert float(nxt.metrics["reward/progress"][i]) == pytest.approx(
            q1[lay.qpos[1]] - q0[lay.qpos[1]], abs=1e-6
        )


@pytest.fixture(scope="module")
def passive_fall(flat_no_reset):
    """Zero excitation for 2 s from the default pose, no auto-reset."""
    state = first(flat_no_reset.reset_batch(n=1))
    _, traj = flat_no_reset.rollout(state, jnp.zeros((200, 18)))
    return traj


def test_episode_ends_when_the_pelvis_drops_below_065(passive_fall):
    pelvis_y = np.asarray(passive_fall.obs[:, 2])
    done = np.asarray(passive_fall.done)
    below = np.flatnonzero(pelvis_y < 0.65)
    assert below.size, "the passive model should fall within 2 s"
    t = below[0]
    assert done[t] == 1 and not done[:t].any()
    assert np.asarray(passive_fall.info["truncation"])[t] == 0


def random_excitations(steps):
    return np.random.default_rng(0).uniform(0, 1, (steps, 18))


def c_mujoco_qpos(env, actions):
    """qpos after each control step of C MuJoCo (float64, ``CpuRunEnv`` of ``env``'s settings) from
    the 2017 reset without obstacles, the fall included."""
    cpu = CpuRunEnv(env.config)
    cpu.reset(obstacles=np.zeros((0, 3)))
    qpos = []
    for a in actions:
        cpu.step(a)
        qpos.append(cpu.data.qpos.copy())
    return np.array(qpos)


FLOAT64_SCRIPT = """
import sys, jax, numpy as np
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import l2r_jax
env = l2r_jax.RunEnv(auto_reset=False)
def body(s, a):
    s = env.step(s, a)
    return s, s.pipeline_state.qpos
_, qpos = jax.jit(lambda s, a: jax.lax.scan(body, s, a))(env.reset(jax.random.PRNGKey(0)), jnp.asarray(np.load(sys.argv[1])))
np.save(sys.argv[2], np.asarray(qpos))
"""


def test_mjx_agrees_with_c_mujoco_over_130_control_steps_in_float64(tmp_path, flat_no_reset):
    """Same model, same law: in float64 MJX follows C MuJoCo to rounding over 1.3 s of random
    excitation, the fall at 1.18 s included (in a subprocess: x64 is fixed when JAX starts)."""
    actions = random_excitations(130)
    np.save(tmp_path / "actions.npy", actions)
    subprocess.run(
        [sys.executable, "-c", FLOAT64_SCRIPT, str(tmp_path / "actions.npy"), str(tmp_path / "qpos.npy")],
        check=True,
        cwd=Path(__file__).parent.parent,
    )
    qpos_c = c_mujoco_qpos(flat_no_reset.env, actions)
    err = np.abs(qpos_c - np.load(tmp_path / "qpos.npy")).max(axis=1)
    assert (qpos_c[:, 1] < 0.65).any()  # the run includes the fall and the contacts it makes
    assert err.max() < 1e-9, err.max()


def test_mjx_in_float32_stays_close_to_c_mujoco_until_the_fall(flat_no_reset):
    """float32 rounding only: measured 1.0e-6 (m or rad) at most before the fall (step 118; seeds
    1, 2: 1.4e-6, 1.1e-6), the OpenSim-like physics having no stiff constraint but the knees'.
    200 steps: the shape of the passive fall's rollout, so that its compiled program serves."""
    actions = random_excitations(200)
    _, traj = flat_no_reset.rollout(first(flat_no_reset.reset_batch(n=1)), jnp.asarray(actions, jnp.float32))
    qpos_c = c_mujoco_qpos(flat_no_reset.env, actions)
    err = np.abs(qpos_c - np.asarray(traj.pipeline_state.qpos, float)).max(axis=1)
    fall = np.argmax(qpos_c[:, 1] < 0.65)
    assert fall > 100
    assert err[:10].max() < 1e-5 and err[:fall].max() < 1e-4, err[:fall].max()


def test_step_limit_truncates_the_episode(flat, flat_no_reset):
    """The 1000th step ends every episode as a truncation (not a fall): with auto-reset a new
    episode starts; without, the count stays at 1000 (the passive fall's compiled rollout)."""
    state = flat.reset_batch()
    state = state.replace(info={**state.info, "steps": jnp.full(NUM_ENVS, 999, jnp.int32)})
    nxt = flat.step(state, zeros_action())
    assert nxt.done.all() and (nxt.info["truncation"] == 1).all()
    assert (nxt.info["steps"] == 0).all()
    one = first(flat_no_reset.reset_batch(n=1))
    _, traj = flat_no_reset.rollout(
        one.replace(info={**one.info, "steps": jnp.int32(999)}), jnp.zeros((200, 18))
    )
    assert traj.done[0] == 1 and traj.info["truncation"][0] == 1 and traj.info["steps"][0] == 1000


def test_auto_reset_starts_a_new_episode_inside_step(round2):
    state = round2.reset_batch()
    state = state.replace(info={**state.info, "steps": state.info["steps"].at[2].set(999)})
    nxt = round2.step(state, zeros_action())
    assert np.asarray(nxt.done).tolist() == [0, 0, 1, 0, 0, 0, 0, 0]
    fresh = round2.reset(state.info["key"])  # the new episode comes from the stored key
    np.testing.assert_array_equal(nxt.obs[2], fresh.obs[2])
    np.testing.assert_array_equal(nxt.pipeline_state.qpos[2], fresh.pipeline_state.qpos[2])
    np.testing.assert_array_equal(nxt.info["course"].obstacles[2], fresh.info["course"].obstacles[2])
    assert int(nxt.info["steps"][2]) == 0 and int(nxt.info["steps"][0]) == 1
    assert not np.array_equal(nxt.info["terminal_obs"][2], nxt.obs[2])  # the finished episode's end
    np.testing.assert_array_equal(nxt.info["terminal_obs"][0], nxt.obs[0])


def test_same_key_same_course_and_trajectory(round2):
    actions = jax.random.uniform(jax.random.PRNGKey(5), (NUM_ENVS, 18))
    a = round2.step(round2.reset_batch(seed=1), actions)
    b = round2.step(round2.reset_batch(seed=1), actions)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    c = round2.reset_batch(seed=2)
    assert not np.array_equal(a.info["course"].obstacles, c.info["course"].obstacles)


def test_each_env_of_a_batch_has_its_own_course(round2):
    state = round2.reset_batch()
    obstacles = np.asarray(state.info["course"].obstacles)
    assert obstacles.shape == (NUM_ENVS, 10, 3)
    assert len({tuple(o[0]) for o in obstacles}) == NUM_ENVS
    np.testing.assert_array_equal(
        state.pipeline_state.qpos, np.broadcast_to(state.pipeline_state.qpos[0], (NUM_ENVS, 13))
    )


def test_observation_reports_the_next_obstacle_and_the_strengths(round2):
    state = round2.reset_batch()
    obs = np.asarray(state.obs)
    course = state.info["course"]
    for i in range(NUM_ENVS):
        x, y, r = np.asarray(course.obstacles[i, 0])  # x-sorted; all lie ahead of x = 0 at reset
        np.testing.assert_allclose(obs[i, 38:41], [x - obs[i, 1], y, r], atol=1e-6)
        np.testing.assert_array_equal(obs[i, 36:38], course.strength[i])
    assert (obs[:, 36:38] >= 0.5).all() and len(np.unique(obs[:, 36])) == NUM_ENVS


def test_next_obstacle_is_the_first_whose_far_edge_is_ahead():
    env = l2r_jax.RunEnv(difficulty=1, max_obstacles=3)
    course = env.make_course(obstacles=[[1.0, 0.0, 0.1], [2.0, 0.01, 0.2], [3.0, 0.0, 0.05]])
    lay = env.layout
    data = env._data0

    def obs_at(pelvis_x):
        d = data.replace(qpos=data.qpos.at[lay.qpos[1]].set(pelvis_x))
        return np.asarray(
            l2r_jax.observation(
                jnp,
                d.qpos,
                d.qvel,
                d.xpos,
                d.subtree_com[1],
                jnp.zeros(3),
                course.obstacles,
                course.active,
                course.strength,
                lay,
            )
        )

    np.testing.assert_allclose(obs_at(1.05)[38:41], [-0.05, 0.0, 0.1], atol=1e-6)  # 1 + 0.1 >= 1.05
    np.testing.assert_allclose(obs_at(1.2)[38:41], [0.8, 0.01, 0.2], atol=1e-6)
    np.testing.assert_allclose(obs_at(3.1)[38:41], [100, 0, 0])


def test_reset_accepts_the_graded_obstacles_and_strengths(round2):
    obstacles, strength = obstacles_2017(3, 2, 10)
    state = jax.jit(round2.env.reset)(jax.random.PRNGKey(0), obstacles, strength)
    np.testing.assert_allclose(state.info["course"].obstacles, obstacles, rtol=1e-6)
    assert state.info["course"].active.all()
    np.testing.assert_allclose(state.obs[36:38], strength, rtol=1e-6)
    np.testing.assert_allclose(
        state.obs[38:41], [obstacles[0, 0], obstacles[0, 1], obstacles[0, 2]], rtol=1e-6
    )


def test_fewer_obstacles_than_slots_park_the_rest(round2):
    course = round2.env.make_course(obstacles=[[2.0, 0.0, 0.1]])
    assert course.active.tolist() == [True] + [False] * 9
    np.testing.assert_allclose(course.obstacles[1:], np.tile([0.0, -0.1, 0.0], (9, 1)))
    with pytest.raises(ValueError, match="slots"):
        round2.env.make_course(obstacles=np.zeros((11, 3)))


@pytest.mark.parametrize("quirks, left_muscle", [(True, 11), (False, 12)])
@pytest.mark.parametrize("physics", ["opensim", "mujoco"])
def test_left_psoas_strength_goes_to_muscle_11_under_the_2017_quirk(quirks, left_muscle, physics):
    env = l2r_jax.RunEnv(difficulty=2, max_obstacles=3, quirks_2017=quirks, physics=physics)
    course = env.make_course(obstacles=np.zeros((3, 3)), strength=[0.6, 0.8])
    expected = np.ones(18)
    expected[left_muscle], expected[3] = 0.6, 0.8
    if physics == "mujoco":
        f0 = env.mjx_model.actuator_gainprm[:, 2]
        scaled = np.asarray(env._model_for(course).actuator_gainprm[:, 2] / f0)
    else:  # the scale the muscles' tendon force gets, and the reset impulse's
        scaled = np.asarray(env._strength_scale(course))
        state = env.reset(jax.random.PRNGKey(0), obstacles=np.zeros((3, 3)), strength=[0.6, 0.8])
        np.testing.assert_allclose(
            state.pipeline_state.userdata[physics_module.PENDING_IMPULSE],
            scaled @ env.physics.reset_impulse,
            rtol=1e-5,
        )
    np.testing.assert_allclose(scaled, expected, rtol=1e-6)


@pytest.mark.parametrize("quirks, radius", [(True, 0.1), (False, 0.03)])
def test_obstacles_collide_as_r01_under_the_2017_quirk(quirks, radius):
    env = l2r_jax.RunEnv(difficulty=1, max_obstacles=3, quirks_2017=quirks)
    course = env.make_course(obstacles=[[2.0, 0.0, 0.03]])
    sizes = np.asarray(env._model_for(course).geom_size[env.layout.obstacle_geoms, 0])
    assert sizes[0] == pytest.approx(radius)


def test_parked_obstacle_slot_just_touches_the_toes():
    """Spec: a slot parked at (0, -0.1) colliding as r = 0.1 touches the toes by about 0.07 mm: in
    the MuJoCo physics a contact of that depth; in the OpenSim-like one its Hertz force (< 1 N)."""
    m = mdl.build(1, physics="mujoco")
    d = mdl.at_rest(m, mocap_pos=[[0.0, -0.1, 0.0]])
    obstacle = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "obstacle_0")
    dists = [d.contact[i].dist for i in range(d.ncon) if obstacle in (d.contact[i].geom1, d.contact[i].geom2)]
    assert len(dists) == 2  # both toes, nothing else
    assert all(-2e-4 < x < 0 for x in dists), dists
    cpu = CpuRunEnv(difficulty=1, max_obstacles=1)
    cpu.reset(obstacles=np.zeros((0, 3)))  # the slot parked
    centres = cpu.data.geom_xpos[cpu.stepper.physics.sphere_geoms]
    depth = 0.1 + cpu.stepper.physics.sphere_radius - np.linalg.norm(centres - [0.0, -0.1, 0.0], axis=1)
    assert (depth > 0).tolist() == [False, True, False, True] and np.all(depth[[1, 3]] < 2e-4), depth
    force, _, _ = contact.obstacle_contacts(
        np,
        cpu.stepper.physics.obstacle,
        centres,
        cpu.stepper.physics.sphere_radius,
        cpu.stepper.sphere_jacobians(cpu.data),
        np.zeros(cpu.model.nv),
        np.array([[0.0, -0.1]]),
        np.array([0.1]),
    )
    assert 0 < np.abs(force).max() < 1.0


def test_nan_actions_are_zero_and_counted(flat):
    state = flat.reset_batch()
    bad = zeros_action().at[1, 4].set(jnp.nan).at[1, 7].set(jnp.inf).at[2, 0].set(-jnp.inf)
    a = flat.step(state, bad)
    b = flat.step(state, zeros_action())
    np.testing.assert_array_equal(a.obs, b.obs)
    assert np.asarray(a.info["nonfinite_actions"]).tolist() == [0, 2, 1, 0, 0, 0, 0, 0]


def test_non_finite_simulation_ends_only_that_episode(flat):
    state = flat.reset_batch()
    state = flat.step(state, jnp.full((NUM_ENVS, 18), 0.3, jnp.float32))  # not weak-typed: no new compile
    poisoned = state.replace(
        pipeline_state=state.pipeline_state.replace(qvel=state.pipeline_state.qvel.at[3, 0].set(jnp.nan))
    )
    a = flat.step(poisoned, zeros_action())
    b = flat.step(state, zeros_action())
    assert np.asarray(a.done).tolist() == [0, 0, 0, 1, 0, 0, 0, 0]
    assert np.asarray(a.info["nonfinite_sim"]).tolist() == [0, 0, 0, 1, 0, 0, 0, 0]
    assert np.isfinite(a.obs).all() and np.isfinite(a.reward).all()
    others = np.array([0, 1, 2, 4, 5, 6, 7])
    np.testing.assert_array_equal(a.obs[others], b.obs[others])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(difficulty=3), "difficulty"),
        (dict(max_obstacles=21), "max_obstacles"),
        (dict(max_obstacles=2.5), "max_obstacles"),
        (dict(max_episode_steps=0), "max_episode_steps"),
        (dict(solver_iterations=0), "solver_iterations"),
        (dict(model_path="/nonexistent.xml"), "model_path"),
    ],
)
def test_bad_settings_fail_with_a_clear_message(kwargs, match):
    with pytest.raises(ValueError, match=match):
        l2r_jax.RunEnv(**kwargs)


def test_unknown_setting_is_refused():
    with pytest.raises(TypeError):
        l2r_jax.RunEnv(dificulty=1)
