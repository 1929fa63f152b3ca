"""The graded 2017 Learning-to-Run ``RunEnv``, batched in MJX.

``RunEnv`` implements Brax's ``Env``: ``reset(key)`` and ``step(state, action)`` are pure,
jit- and vmap-able, over an immutable ``brax.envs.base.State``:

- ``obs``: the 41-value observation (see ``observation``), float32;
- ``reward``: change of pelvis x over the step (m) - 1e-7 sqrt(sum of squared ligament torques);
- ``done``: pelvis y < 0.65 m, or ``max_episode_steps`` steps, or a non-finite simulation;
- ``info``: ``course`` (this episode's obstacles and strengths), ``steps`` (in this episode),
  ``key`` (for the next auto-reset), ``terminal_obs`` (the observation at the end of this step,
  before any auto-reset), ``truncation`` (1 when the step limit, not a fall, ended it),
  ``nonfinite_actions`` (how many action entries were NaN/inf and replaced by 0),
  ``nonfinite_sim`` (1 when the physics went non-finite and the episode was ended);
- ``metrics``: ``reward/progress`` (m), ``reward/ligaments``, ``pelvis_x`` (m).

With ``auto_reset=True`` (the default) an env whose episode ended starts a new one inside ``step``:
the returned ``obs`` and ``pipeline_state`` are the new episode's, ``reward`` and ``done`` the
finished step's. Auto-reset draws the new course from ``info["key"]``; to evaluate on given
courses (``reset(key, obstacles, strength)``, e.g. the graded seeds) use ``auto_reset=False``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from flax import struct
from mujoco import mjx

from l2r_jax.envs import model as mdl
from l2r_jax.envs.obstacles import num_obstacles, sample_course
from l2r_jax.envs.task import (
    CONTROL_DT,
    MATMUL_PRECISIONS,
    MUSCLE_STRENGTH_BOUNDS,
    OBS_SIZE,
    OBSTACLE_RADIUS_2017,
    EnvConfig,
    check_muscle_strength_sd,
    collision_radii,
    episode_end,
    fill_slots,
    observation,
    reward,
    strength_scale,
    substeps,
)
from l2r_jax.names import MUSCLE_NAMES
from l2r_jax.physics import step as opensim_physics


@struct.dataclass
class Course:
    """One episode's obstacles and strengths."""

    obstacles: jax.Array  # (n, 3) x, y_centre, observed radius (m), sorted by x
    active: jax.Array  # (n,) bool; inactive slots are parked at (0, -0.1)
    strength: jax.Array  # (2,) left, right multipliers of max isometric force
    # (18,) this episode's multipliers of every muscle's max isometric force, drawn by an env with
    # muscle_strength_sd > 0 (a training lever); None: the graded env's (no leaf: states and
    # checkpoints keep their structure)
    muscle: jax.Array | None = None


class RunEnv(Env):
    """``RunEnv(config=None, auto_reset=True, muscle_strength_sd=0.0, **settings)``: ``config`` (an
    ``EnvConfig``, default the graded round 1) with ``settings`` (its fields, e.g. ``difficulty=2``)
    replaced. The observation is always raw41 and each step one control step: ``wrappers.make_env``
    applies ``config.obs`` and ``config.frame_skip``.

    ``muscle_strength_sd`` (a training lever, not part of the graded env, so not an ``EnvConfig``
    field): each episode multiplies every muscle's max isometric force by its own
    ``clip(1 + sd * N(0, 1), 0.5, 1.5)`` (on top of difficulty 2's psoas strengths), unobserved;
    ``opensim`` physics only."""

    def __init__(
        self,
        config: EnvConfig | None = None,
        *,
        auto_reset: bool = True,
        muscle_strength_sd: float = 0.0,
        **settings,
    ):
        config = dataclasses.replace(EnvConfig.of(config), **settings)
        check_muscle_strength_sd(muscle_strength_sd, config.physics)
        self.config, self.auto_reset = config, auto_reset
        self.muscle_strength_sd = float(muscle_strength_sd)
        self.n_slots = num_obstacles(config.difficulty, config.max_obstacles)
        m = mdl.build(
            self.n_slots,
            config.model_path,
            config.solver_iterations,
            config.ls_iterations,
            config.physics,
            config.timestep,
        )
        self.mj_model = m
        self.layout = mdl.layout(m)
        self.n_substeps = substeps(m.opt.timestep)
        self.mjx_model = mjx.put_model(m)
        self.physics = opensim_physics.Physics.from_model(m) if config.physics == "opensim" else None
        userdata = (
            None if self.physics is None else self.physics.initial_userdata(np.zeros(len(MUSCLE_NAMES)))
        )
        d = mdl.at_rest(m, userdata=userdata)  # the muscles' start impulse: _reset adds it
        self._data0 = mjx.put_data(m, d)
        self._lig_params = jnp.asarray(self.layout.ligament_params)

    @property
    def observation_size(self) -> int:
        return OBS_SIZE

    @property
    def action_size(self) -> int:
        return len(MUSCLE_NAMES)

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return CONTROL_DT

    # -- episode set-up ------------------------------------------------------------------

    def make_course(self, key: jax.Array | None = None, obstacles=None, strength=None) -> Course:
        """A course drawn from ``key``, or the given obstacles ((k, 3), k <= slots) and strengths."""
        n = self.n_slots
        if obstacles is None:
            drawn, drawn_strength = sample_course(key, self.config.difficulty, self.config.max_obstacles)
            active = jnp.ones(n, bool)
        else:
            drawn, active = fill_slots(jnp, jnp.asarray(obstacles, dtype=jnp.float32).reshape(-1, 3), n)
            drawn_strength = jnp.ones(2)
        if strength is not None:
            drawn_strength = jnp.asarray(strength, dtype=jnp.float32).reshape(2)
        muscle = None
        if self.muscle_strength_sd > 0 and key is not None:
            noise = jax.random.normal(jax.random.fold_in(key, 1), (len(MUSCLE_NAMES),))
            muscle = jnp.clip(1.0 + self.muscle_strength_sd * noise, *MUSCLE_STRENGTH_BOUNDS)
        return Course(drawn.astype(jnp.float32), active, drawn_strength.astype(jnp.float32), muscle)

    def reset(self, rng: jax.Array, obstacles=None, strength=None) -> State:
        """Default pose at rest, activations 0.05, a new course (see ``make_course``)."""
        with jax.default_matmul_precision(MATMUL_PRECISIONS[self.config.physics_precision]):
            return self._reset(rng, obstacles, strength)

    def _reset(self, rng: jax.Array, obstacles=None, strength=None) -> State:
        key_course, key_next = jax.random.split(rng)
        course = self.make_course(key_course, obstacles, strength)
        data = self._place_obstacles(self._data0, course)
        if self.physics is not None:
            impulse = self._strength_scale(course) @ self.physics.reset_impulse
            userdata = data.userdata.at[opensim_physics.PENDING_IMPULSE].set(
                impulse.astype(data.userdata.dtype)
            )
            data = data.replace(userdata=userdata)
        obs = self._observe(data, course)
        zero = jnp.zeros((), jnp.float32)
        info = {
            "course": course,
            "steps": jnp.zeros((), jnp.int32),
            "key": key_next,
            "terminal_obs": obs,
            "truncation": zero,
            "nonfinite_actions": jnp.zeros((), jnp.int32),
            "nonfinite_sim": zero,
        }
        metrics = {
            "reward/progress": zero,
            "reward/ligaments": zero,
            "pelvis_x": data.qpos[self.layout.qpos[1]],
        }
        return State(data, obs, zero, zero, metrics, info)

    def _place_obstacles(self, data: mjx.Data, course: Course) -> mjx.Data:
        if not self.n_slots:
            return data
        pos = jnp.stack([course.obstacles[:, 0], course.obstacles[:, 1], jnp.zeros(self.n_slots)], axis=1)
        mocap_pos = data.mocap_pos.at[self.layout.obstacle_mocap].set(pos.astype(data.mocap_pos.dtype))
        return data.replace(mocap_pos=mocap_pos)

    def _strength_scale(self, course: Course) -> jax.Array:
        """(18,) multipliers of max isometric force: the course's strengths at difficulty 2, times
        its per-muscle draw where the env randomizes them (``muscle_strength_sd``)."""
        if self.config.difficulty < 2:
            scale = jnp.ones(len(MUSCLE_NAMES))
        else:
            scale = strength_scale(jnp, len(MUSCLE_NAMES), course.strength, self.config.quirks_2017)
        return scale if course.muscle is None else scale * course.muscle

    def _obstacle_radius(self, course: Course) -> jax.Array:
        """(n_slots,) the radius each slot collides with: 0.1 m under the 2017 quirk, else the observed one."""
        if self.config.quirks_2017:
            return jnp.full(self.n_slots, OBSTACLE_RADIUS_2017)
        return collision_radii(jnp, course.obstacles, course.active)

    def _model_for(self, course: Course) -> mjx.Model:
        """The MJX model of the MuJoCo physics with this course's strengths and obstacle radii."""
        m = self.mjx_model
        if self.config.difficulty >= 2:
            scale = self._strength_scale(course)
            m = m.replace(
                actuator_gainprm=m.actuator_gainprm.at[:, 2].multiply(scale),
                actuator_biasprm=m.actuator_biasprm.at[:, 2].multiply(scale),
            )
        if self.n_slots and not self.config.quirks_2017:
            m = m.replace(
                geom_size=m.geom_size.at[self.layout.obstacle_geoms, 0].set(self._obstacle_radius(course))
            )
        return m

    # -- dynamics ------------------------------------------------------------------------

    def simulate(self, data: mjx.Data, excitation: jax.Array, course: Course) -> mjx.Data:
        """One control step: ``n_substeps`` physics steps, then kinematics for the observation."""
        if self.physics is None:
            m = self._model_for(course)
            substep, data = self._mujoco_substep(m), data.replace(ctrl=excitation)
        else:
            m = self.mjx_model
            substep = self.opensim_substep(m, excitation, course)
        # mjx's stages return some integer fields in the default int dtype (int64 under x64).
        cast = lambda new, old: jax.tree.map(lambda a, b: a.astype(b.dtype), new, old)
        data, _ = jax.lax.scan(lambda d, _: (cast(substep(d), d), None), data, None, length=self.n_substeps)
        # the physics steps leave positions of the pre-integration state: refresh them for the observation.
        data = mjx.kinematics(m, data)
        data = mjx.com_pos(m, data)
        return mjx.com_vel(m, data)

    def _mujoco_substep(self, m: mjx.Model):
        """One ``mjx.step`` of MuJoCo's muscles and contacts, with the ligaments' torques."""
        lay = self.layout

        def substep(d):
            tau = mdl.ligament_torques(jnp, d.qpos[lay.qpos[3:]], d.qvel[lay.qvel[3:]], self._lig_params)
            return mjx.step(
                m, d.replace(qfrc_applied=jnp.zeros_like(d.qfrc_applied).at[lay.ligament_dofs].set(tau))
            )

        return substep

    def opensim_substep(self, m: mjx.Model, excitation: jax.Array, course: Course):
        """One physics step of ``l2r_jax.physics.step`` on MJX's stages: ``opensim_stages`` in order."""
        stages = self.opensim_stages(m, excitation, course)

        def substep(d):
            carry = {"data": d}
            for _, stage in stages:
                carry = stage(carry)
            return carry["data"]

        return substep

    def opensim_stages(self, m: mjx.Model, excitation: jax.Array, course: Course) -> list:
        """The physics step of the ``opensim`` physics as ``[(name, stage)]`` in order, each stage a
        function of a dict holding ``data`` (mjx.Data) and what earlier stages computed:
        ``kinematics`` (MuJoCo's position and velocity stages), ``muscles`` (the muscle states and
        their generalized forces), ``contacts`` (the foot spheres' Jacobians and Hunt-Crossley
        forces, with damping and stiffness), ``dynamics`` (applied forces, MuJoCo's acceleration and
        the knee's equality constraints), ``integration`` (the linearly implicit Euler step).
        One definition for the env's substep and the stage profile (``benchmarks/stages.py``)."""
        if self.physics is None:
            raise ValueError(f"opensim_stages: this env's physics is {self.config.physics!r}, not 'opensim'")
        phys = self.physics
        strength = self._strength_scale(course)
        obstacles, radius = course.obstacles[:, :2], self._obstacle_radius(course)

        def kinematics(c):
            d = mjx.fwd_velocity(m, mjx.fwd_position(m, c["data"]))
            return {**c, "data": d, "q": d.qpos[phys.leg_qpos], "qd": d.qvel[phys.leg_dofs]}

        def muscles(c):
            userdata, leg_force = opensim_physics.muscle_step(
                jnp, phys, excitation, c["data"].userdata, c["q"], c["qd"], strength
            )
            return {**c, "userdata": userdata, "leg_force": leg_force}

        def contacts(c):
            d = c["data"]
            centres = d.geom_xpos[phys.sphere_geoms]
            jac = opensim_physics.sphere_jacobians(jnp, phys, d.cdof, d.subtree_com[phys.root_body], centres)
            force, damping, stiffness = opensim_physics.contact_forces(
                jnp, phys, centres, jac, d.qvel, obstacles, radius
            )
            return {**c, "contact_force": force, "damping": damping, "stiffness": stiffness}

        def dynamics(c):
            ligaments = mdl.ligament_torques(jnp, c["q"], c["qd"], self._lig_params)
            force = c["contact_force"].at[phys.leg_dofs].add(c["leg_force"] + ligaments)
            d = c["data"].replace(qfrc_applied=force, userdata=c["userdata"])
            d = mjx.solve(m, mjx.fwd_acceleration(m, mjx.fwd_actuation(m, d)))
            return {**c, "data": d}

        def integration(c):
            d = c["data"]
            qpos, qvel = opensim_physics.integrate(
                jnp, phys.timestep, mjx.full_m(m, d), c["damping"], c["stiffness"], d.qacc, d.qpos, d.qvel
            )
            d = d.replace(qpos=qpos, qvel=qvel, time=d.time + phys.timestep, qacc_warmstart=d.qacc)
            return {**c, "data": d}

        return [
            ("kinematics", kinematics),
            ("muscles", muscles),
            ("contacts", contacts),
            ("dynamics", dynamics),
            ("integration", integration),
        ]

    def _observe(self, data: mjx.Data, course: Course) -> jax.Array:
        lay = self.layout
        com = data.subtree_com[lay.human_root]
        bodies = lay.human_bodies
        com_vel = mdl.com_velocity(
            jnp, data.cvel[bodies], data.xipos[bodies], com, self.mjx_model.body_mass[bodies]
        )
        return observation(
            jnp,
            data.qpos,
            data.qvel,
            data.xpos,
            com,
            com_vel,
            course.obstacles,
            course.active,
            course.strength,
            lay,
        ).astype(jnp.float32)

    def ligament_torques(self, data: mjx.Data) -> jax.Array:
        """(6,) ligament generalized forces (N m) at ``data``."""
        lay = self.layout
        return mdl.ligament_torques(jnp, data.qpos[lay.qpos[3:]], data.qvel[lay.qvel[3:]], self._lig_params)

    def step(self, state: State, action: jax.Array) -> State:
        """One 10 ms control step; matrix products at ``config.physics_precision``. ``action``: the
        18 excitations, of shape ``state.obs.shape[:-1] + (18,)`` (``(18,)`` for one env, under
        ``jax.vmap`` too); another shape raises ValueError when traced, never broadcasts."""
        self._check_action(state, action)
        with jax.default_matmul_precision(MATMUL_PRECISIONS[self.config.physics_precision]):
            return self._step(state, action)

    def _check_action(self, state: State, action) -> None:
        """ValueError naming both shapes unless ``action`` is the state's batch shape + (18,)."""
        batch, got = tuple(jnp.shape(state.obs))[:-1], tuple(jnp.shape(action))
        want = (*batch, self.action_size)
        if got != want:
            of_batch = f" (the state's batch shape {batch} + ({self.action_size},))" if batch else ""
            raise ValueError(f"action must have shape {want}{of_batch}, got {got}")

    def _step(self, state: State, action: jax.Array) -> State:
        lay = self.layout
        info = state.info
        course = info["course"]
        bad = ~jnp.isfinite(action)
        action = jnp.clip(jnp.where(bad, 0.0, action), 0.0, 1.0)
        data = self.simulate(state.pipeline_state, action, course)

        finite = (
            jnp.all(jnp.isfinite(data.qpos))
            & jnp.all(jnp.isfinite(data.qvel))
            & jnp.all(jnp.isfinite(data.act))
            & jnp.all(jnp.isfinite(data.userdata))
        )
        data = jax.tree.map(lambda new, old: jnp.where(finite, new, old), data, state.pipeline_state)
        obs = self._observe(data, course)
        progress = data.qpos[lay.qpos[1]] - state.pipeline_state.qpos[lay.qpos[1]]
        rew, penalty = reward(jnp, progress, self.ligament_torques(data))
        rew = jnp.where(finite, rew, 0.0)
        steps = info["steps"] + 1
        _, done, truncation = episode_end(
            jnp, data.qpos[lay.qpos[2]], steps, self.config.max_episode_steps, finite
        )
        new_info = {
            **info,
            "steps": steps,
            "terminal_obs": obs,
            "truncation": truncation.astype(jnp.float32),
            "nonfinite_actions": jnp.sum(bad).astype(jnp.int32),
            "nonfinite_sim": (~finite).astype(jnp.float32),
        }
        f32 = lambda x: x.astype(jnp.float32)
        metrics = {
            "reward/progress": f32(jnp.where(finite, progress, 0.0)),
            "reward/ligaments": f32(-penalty),
            "pelvis_x": data.qpos[lay.qpos[1]],
        }
        stepped = State(data, obs, rew.astype(jnp.float32), done.astype(jnp.float32), metrics, new_info)
        if not self.auto_reset:
            return stepped
        fresh = self.reset(info["key"])
        fresh_info = {
            **fresh.info,
            **{k: new_info[k] for k in ("terminal_obs", "truncation", "nonfinite_actions", "nonfinite_sim")},
        }
        pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(done, x, y), a, b)
        return stepped.replace(
            pipeline_state=pick(fresh.pipeline_state, data),
            obs=pick(fresh.obs, obs),
            info=pick(fresh_info, new_info),
        )
