"""The graded 2017 ``RunEnv`` on plain C MuJoCo, numpy only (no JAX): one env, one thread.

    env = CpuRunEnv(difficulty=2, max_obstacles=10)
    obs = env.reset(seed=3)                     # (41,) float64: the graded course of seed 3
    obs, reward, done, info = env.step(np.full(18, 0.5))

The same MJCF and physics step (``model.control_step``) as the MJX ``RunEnv``; the observation
(gathered from MuJoCo's arrays in one numpy call) and the reward (on Python floats) are tested
equal to ``l2r_jax.envs.task``'s, and a test checks the two envs agree. Without ``seed`` or
``obstacles``, ``reset`` draws a seed; courses follow ``obstacles_2017``, the grader's numpy draw.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from l2r_jax.envs import model as mdl
from l2r_jax.envs.obstacles import num_obstacles, obstacles_2017
from l2r_jax.envs.task import (
    LIGAMENT_PENALTY,
    NO_OBSTACLE,
    EnvConfig,
    collision_radii,
    course_ahead,
    episode_end,
    fill_slots,
    obstacles_ahead,
    strength_scale,
    substeps,
)
from l2r_jax.names import MUSCLE_NAMES
from l2r_jax.physics import step as opensim_physics

_UNSTABLE = np.array(
    [mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC],
    dtype=int,
)


def _observation_gather(m: mujoco.MjModel, lay: mdl.Layout) -> np.ndarray:
    """(41,) indices into concatenate(qpos, qvel, xpos.ravel(), com (3,), com velocity (3,),
    strength (2,), next obstacle (3,)) that give ``task.observation``'s layout."""
    v, com = m.nq, m.nq + m.nv + 3 * m.nbody
    bodies = m.nq + m.nv + (3 * lay.observed_bodies[:, None] + np.arange(2)).ravel()
    return np.concatenate(
        [
            lay.qpos[:3],
            v + lay.qvel[:3],
            lay.qpos[3:],
            v + lay.qvel[3:],
            com + np.array([0, 1, 3, 4]),
            bodies,
            com + 6 + np.arange(5),
        ]
    )


class CpuRunEnv:
    """``CpuRunEnv(difficulty=0, max_obstacles=3, quirks_2017=True, max_episode_steps=1000)``."""

    def __init__(self, config: EnvConfig | None = None, **overrides):
        self.config = config = dataclasses.replace(EnvConfig.of(config), **overrides)
        self.n_slots = num_obstacles(config.difficulty, config.max_obstacles)
        self.model = m = mdl.build(
            self.n_slots,
            config.model_path,
            config.solver_iterations,
            config.ls_iterations,
            config.physics,
            config.timestep,
        )
        self.data = mujoco.MjData(m)
        self.layout = mdl.layout(m)
        self.n_substeps = substeps(m.opt.timestep)
        self._force0 = m.actuator_gainprm[:, 2].copy()
        self._ligaments = mdl.LigamentReader(self.layout)
        # the OpenSim-like physics' C MuJoCo stepper (l2r_jax.physics.step); None for the MuJoCo physics
        self.stepper = mdl.OpenSimStepper(m, self.layout) if config.physics == "opensim" else None
        self.strength_scale = np.ones(len(MUSCLE_NAMES))  # this episode's multipliers of max isometric force
        self.obstacles = np.zeros((self.n_slots, 3))
        self.active = np.zeros(self.n_slots, bool)
        self.strength = np.ones(2)
        self.steps = 0
        self._obs = None
        self._gather = _observation_gather(m, self.layout)
        self._ahead = []

    def reset(self, seed: int | None = None, obstacles=None, strength=None) -> np.ndarray:
        """Default pose at rest; the course of ``seed`` (graded draw) or the given one."""
        if obstacles is None:
            if seed is None:
                seed = int(np.random.default_rng().integers(2**31))
            obstacles, drawn_strength = obstacles_2017(
                seed, self.config.difficulty, self.config.max_obstacles
            )
            strength = drawn_strength if strength is None else strength
        self.obstacles, self.active = fill_slots(
            np, np.asarray(obstacles, dtype=float).reshape(-1, 3), self.n_slots
        )
        self.strength = np.ones(2) if strength is None else np.asarray(strength, dtype=float).reshape(2)
        self._apply_course()
        self._ahead = course_ahead(self.obstacles, self.active)
        mocap_pos = np.zeros((self.model.nmocap, 3))
        mocap_pos[self.layout.obstacle_mocap, :2] = self.obstacles[:, :2]
        userdata = (
            None if self.stepper is None else self.stepper.physics.initial_userdata(self.strength_scale)
        )
        mdl.at_rest(self.model, self.data, userdata=userdata, mocap_pos=mocap_pos)
        self.steps = 0
        self._obs = self._observe()
        return self._obs.copy()

    def _apply_course(self):
        m = self.model
        scale = np.ones(len(MUSCLE_NAMES))
        if self.config.difficulty >= 2:
            scale = strength_scale(np, len(MUSCLE_NAMES), self.strength, self.config.quirks_2017)
        self.strength_scale = scale
        if self.config.physics == "mujoco":
            m.actuator_gainprm[:, 2] = m.actuator_biasprm[:, 2] = self._force0 * scale
        if self.n_slots and not self.config.quirks_2017:
            m.geom_size[self.layout.obstacle_geoms, 0] = collision_radii(np, self.obstacles, self.active)
        self._obstacle_radius = m.geom_size[self.layout.obstacle_geoms, 0].copy()

    def _observe(self) -> np.ndarray:
        """``task.observation`` (a test checks the two equal), as one gather from MuJoCo's arrays."""
        m, d, root = self.model, self.data, self.layout.human_root
        mujoco.mj_subtreeVel(m, d)  # subtree_linvel[pelvis] is mdl.com_velocity of the human (a test checks)
        nxt = self.obstacles_ahead(float(d.qpos[self.layout.qpos[1]]), 1) or [NO_OBSTACLE]
        return np.concatenate(
            (
                d.qpos,
                d.qvel,
                d.xpos.ravel(),
                d.subtree_com[root],
                d.subtree_linvel[root],
                self.strength,
                nxt[0],
            )
        )[self._gather]

    def obstacles_ahead(self, pelvis_x: float, n: int) -> list[list[float]]:
        """``task.obstacles_ahead`` of this episode's course: what the observations see ahead."""
        return obstacles_ahead(self._ahead, pelvis_x, n)

    def activations(self) -> np.ndarray:
        """(18,) the muscles' activation states (a copy), action order."""
        if self.stepper is None:
            return self.data.act.copy()
        return self.data.userdata[opensim_physics.ACTIVATION].copy()

    def ligament_torques(self) -> np.ndarray:
        """(6,) N m, hip, knee, ankle right then left."""
        return np.array(self._ligaments(self.data))

    def coordinates(self) -> dict[str, float]:
        """The 9 independent coordinates by name (rad, m)."""
        return {n: float(self.data.qpos[i]) for n, i in zip(mdl.PELVIS + mdl.LEG_JOINTS, self.layout.qpos)}

    def _resets(self) -> int:
        """How often MuJoCo has reset the data for bad (NaN or > 1e10) positions, velocities or
        accelerations: it does so silently, so a count that grew is the MJX env's non-finite end."""
        return int(self.data.warning.number[_UNSTABLE].sum())

    def step(self, action):
        """One 10 ms control step: (obs, reward, done, info)."""
        return step_many([self], [action])[0]

    def _prepare(self, action) -> tuple[np.ndarray, int]:
        """(the action made safe: a float copy, NaN and inf -> 0, clipped to [0, 1]; how many entries were not finite)."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        action = np.array(action, dtype=float)  # a copy, made safe in place
        if action.shape != (len(MUSCLE_NAMES),):
            raise ValueError(f"action must have shape ({len(MUSCLE_NAMES)},), got {action.shape}")
        n_bad = 0
        if not math.isfinite(np.add.reduce(action)):  # the common case in one test
            ok = np.isfinite(action)
            n_bad = action.size - np.count_nonzero(ok)
            action[~ok] = 0.0
        np.minimum(np.maximum(action, 0.0, out=action), 1.0, out=action)
        return action, n_bad

    def _finish(self, x_before: float, resets: int, n_bad: int):
        """(obs, reward, done, info) of the control step just simulated."""
        d, lay = self.data, self.layout
        self.steps += 1
        # A sum is non-finite iff a term is (MuJoCo keeps |qpos|, |qvel| < 1e10): one test for all of them
        finite = self._resets() == resets and math.isfinite(
            np.add.reduce(d.qpos) + np.add.reduce(d.qvel) + np.add.reduce(d.act) + np.add.reduce(d.userdata)
        )
        if finite:
            self._obs = self._observe()
            # task.reward on Python floats (a test checks the two equal): progress - 1e-7 |torques|
            rew = float(d.qpos[lay.qpos[1]] - x_before) - LIGAMENT_PENALTY * math.hypot(*self._ligaments(d))
        else:
            rew = 0.0
        fell, done, truncation = episode_end(
            np, self._obs[2], self.steps, self.config.max_episode_steps, finite
        )
        info = {
            "steps": self.steps,
            "fell": bool(fell),
            "truncation": bool(truncation),
            "nonfinite_actions": n_bad,
            "nonfinite_sim": not finite,
        }
        return self._obs.copy(), rew, bool(done), info


def step_many(envs: list[CpuRunEnv], actions) -> list[tuple]:
    """``env.step(action)`` for each env and its action, the OpenSim-like physics' laws evaluated for
    all of them at once (the same results as one by one; envs of one config, OpenSim-like or not)."""
    if len({env.config for env in envs}) > 1:
        raise ValueError("step_many needs envs of one EnvConfig")
    prepared = [env._prepare(a) for env, a in zip(envs, actions)]
    before = [(float(env.data.qpos[env.layout.qpos[1]]), env._resets()) for env in envs]
    first = envs[0]
    if first.stepper is None:
        for env, (action, _) in zip(envs, prepared):
            mdl.control_step(env.model, env.data, env._ligaments, action, env.n_substeps)
    else:
        first.stepper.step(
            [env.data for env in envs],
            [a for a, _ in prepared],
            first.n_substeps,
            [env.strength_scale for env in envs],
            np.stack([env.obstacles[:, :2] for env in envs]),
            np.stack([env._obstacle_radius for env in envs]),
        )
    return [env._finish(x, resets, n_bad) for env, (x, resets), (_, n_bad) in zip(envs, before, prepared)]
