"""The task of the graded 2017 environment, free of JAX: settings, observation, reward.

One definition shared by the MJX environment (``l2r_jax.envs.mjx_env``), the plain-MuJoCo environment
(``l2r_jax.envs.cpu_env``) and the OpenSim reference (``l2r_jax.opensim.reference``). Functions over arrays
take ``xp`` (``numpy`` or ``jax.numpy``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

CONTROL_DT = 0.01  # s, as graded
FALL_HEIGHT = 0.65  # m, pelvis y below which the episode ends
LIGAMENT_PENALTY = 1e-7
NO_OBSTACLE = (100.0, 0.0, 0.0)  # observation when no obstacle is ahead
OBS_SIZE = 41
# Muscles scaled by the (left, right) strengths: iliopsoas_r is 3; the 2017 grader scaled
# muscle 11 (glut_max_l) instead of iliopsoas_l (12).
RIGHT_PSOAS, LEFT_PSOAS_2017, LEFT_PSOAS = 3, 11, 12
MATMUL_PRECISIONS = {"float32": "float32", "default": None}  # -> jax.default_matmul_precision
PHYSICS = ("opensim", "mujoco")  # EnvConfig.physics


def check_matmul_precision(name: str, value) -> None:
    """Raise ValueError naming the setting ``name`` unless ``value`` is a key of MATMUL_PRECISIONS."""
    if value not in MATMUL_PRECISIONS:
        raise ValueError(f"{name} must be one of {sorted(MATMUL_PRECISIONS)}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Settings of ``RunEnv``; defaults are the graded environment's round 1."""

    difficulty: int = 0  # 0: flat; 1: 3 obstacles; 2: obstacles and random psoas strength
    max_obstacles: int = 3  # round 2 of the challenge used 10 (at difficulty 2)
    quirks_2017: bool = True  # reproduce the graded environment's two quirks (README)
    max_episode_steps: int = 1000
    auto_reset: bool = True
    solver_iterations: int | None = None  # override the MJCF's constraint solver iterations
    ls_iterations: int | None = None  # override the MJCF's line-search iterations
    model_path: str | None = None  # MJCF; default: models/gait9dof18musc.xml
    # MJX only: matrix products of the physics and observation in "float32" (exact), or JAX's
    # "default" (TensorFloat32 on recent NVIDIA GPUs, e.g. H100: 10-bit mantissas; README, Fidelity)
    physics_precision: str = "float32"
    # "opensim": OpenSim's Thelen muscles and Hunt-Crossley contact on MuJoCo's skeleton (l2r_jax.physics.step);
    # "mujoco": MuJoCo's own rigid-tendon muscles and soft contacts (the physics before 2026-12-24)
    physics: str = "opensim"
    # physics step (s), a divisor of the 10 ms control step; None: the physics' own (opensim: 2.5 ms,
    # l2r_jax.physics.step.TIMESTEP; mujoco: the MJCF's 1.25 ms)
    timestep: float | None = None

    def __post_init__(self):
        if self.difficulty not in (0, 1, 2):
            raise ValueError(f"difficulty must be 0, 1 or 2, got {self.difficulty!r}")
        if not isinstance(self.max_obstacles, int) or not 0 <= self.max_obstacles <= 20:
            raise ValueError(f"max_obstacles must be an int in [0, 20], got {self.max_obstacles!r}")
        if not isinstance(self.max_episode_steps, int) or self.max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be a positive int, got {self.max_episode_steps!r}")
        for name in ("solver_iterations", "ls_iterations"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise ValueError(f"{name} must be a positive int or None, got {v!r}")
        check_matmul_precision("physics_precision", self.physics_precision)
        if self.physics not in PHYSICS:
            raise ValueError(f"physics must be one of {PHYSICS}, got {self.physics!r}")
        if self.timestep is not None:
            substeps(self.timestep)
        if self.model_path is not None and not Path(self.model_path).is_file():
            raise ValueError(f"model_path {self.model_path!r} is not a file")


def substeps(timestep) -> int:
    """Physics steps per control step; ValueError unless ``timestep`` (s) divides CONTROL_DT."""
    if not isinstance(timestep, (int, float)) or isinstance(timestep, bool) or not 0 < timestep <= CONTROL_DT:
        raise ValueError(f"timestep must be a number of seconds in (0, {CONTROL_DT}], got {timestep!r}")
    n = round(CONTROL_DT / timestep)
    if abs(n * timestep - CONTROL_DT) > 1e-9:
        raise ValueError(f"timestep {timestep} s does not divide the control step {CONTROL_DT} s")
    return n


def observation(xp, qpos, qvel, xpos, com, com_vel, course_obstacles, course_active, strength, layout):
    """The 41-value observation (spec table), from MuJoCo arrays of one env.

    qpos, qvel: generalized coordinates; xpos: (nbody, 3) body origins (m); com, com_vel:
    (3,) centre of mass (m) and its velocity (m/s); course_*: the episode's obstacles;
    strength: (2,) left, right. ``xp`` is numpy or jax.numpy.
    """
    q = qpos[layout.qpos]  # pelvis tilt (rad), x, y (m), six joint angles (rad)
    qd = qvel[layout.qvel]
    bodies = xpos[layout.observed_bodies, :2].reshape(-1)  # (14,) head .. talus_r (x, y)
    pelvis_x = q[1]
    x, y, r = course_obstacles[:, 0], course_obstacles[:, 1], course_obstacles[:, 2]
    ahead = course_active & (x + r >= pelvis_x)
    if course_obstacles.shape[0]:
        first = xp.argmax(ahead)  # obstacles are x-sorted: the first one ahead
        nxt = xp.where(xp.any(ahead), xp.stack([x[first] - pelvis_x, y[first], r[first]]),
                       xp.asarray(NO_OBSTACLE, dtype=qpos.dtype))
    else:
        nxt = xp.asarray(NO_OBSTACLE, dtype=qpos.dtype)
    return xp.concatenate([
        q[:3], qd[:3], q[3:], qd[3:], com[:2], com_vel[:2], bodies,
        xp.asarray(strength, dtype=qpos.dtype), nxt,
    ]).astype(qpos.dtype)


def reward(xp, progress, ligament_torques):
    """(reward, ligament penalty): pelvis progress (m) - 1e-7 sqrt(sum of squared ligament torques (N m)).

    ligament_torques: (6,), one env's.
    """
    penalty = LIGAMENT_PENALTY * xp.sqrt(ligament_torques @ ligament_torques)
    return progress - penalty, penalty


def strength_scale(xp, nu: int, strength, quirks_2017: bool):
    """(nu,) multipliers of max isometric force for the (left, right) psoas strengths."""
    muscle = xp.arange(nu)
    left = LEFT_PSOAS_2017 if quirks_2017 else LEFT_PSOAS
    return xp.where(muscle == RIGHT_PSOAS, strength[1], xp.where(muscle == left, strength[0], 1.0))


PARKED_OBSTACLE = (0.0, -0.1, 0.0)  # (x, y, r) of an unused slot, as in the original
UNUSED_RADIUS = 1e-6  # m: an unused slot's collision radius when radii reach the physics
# The 2017 env's obstacle bodies (osim-rl run.py): mass 1e-4 kg, a contact sphere of radius 0.1 m
# (every obstacle collided with it: quirk 2), a HuntCrossleyForce against the four foot spheres:
# stiffness (N/m^2), dissipation (s/m), static, dynamic, viscous friction, transition velocity (m/s).
OBSTACLE_MASS = 1e-4
OBSTACLE_RADIUS_2017 = 0.1
OBSTACLE_HUNT_CROSSLEY = (1e7, 1e-5, 0.0, 0.0, 0.0, 0.01)  # stiffness 1e6 / r at r = 0.1 m


def fill_slots(xp, obstacles, n_slots: int):
    """(obstacles (n_slots, 3) x-sorted then parked, active (n_slots,)) from k <= n_slots rows."""
    k = obstacles.shape[0]
    if k > n_slots:
        raise ValueError(f"{k} obstacles given but this env has {n_slots} slots")
    parked = xp.tile(xp.asarray(PARKED_OBSTACLE, dtype=obstacles.dtype), (n_slots - k, 1))
    filled = xp.concatenate([obstacles[xp.argsort(obstacles[:, 0], stable=True)], parked])
    return filled, xp.arange(n_slots) < k


def collision_radii(xp, obstacles, active):
    """Per-slot collision radius (m) when the observed radius reaches the physics (quirks off)."""
    return xp.where(active, obstacles[:, 2], UNUSED_RADIUS)
