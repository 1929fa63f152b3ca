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


OBS_LAYOUTS = {"raw41": OBS_SIZE, "transformed57": 57}  # observation layout -> size (l2r_jax.envs.transform)
# Settings that runs and policy files made before them do not record, at the values they had then.
ENV_CONFIG_BEFORE = {"physics_precision": "default", "physics": "mujoco"}


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The settings of an environment: ``RunEnv``'s, ``CpuRunEnv``'s, training's ``env.*`` keys, a
    policy file's ``meta["env"]``, the CPU runner's and the Gymnasium env's. Defaults are the
    graded environment's round 1. Raises ValueError naming the first bad setting."""

    difficulty: int = 0  # 0: flat; 1: 3 obstacles; 2: obstacles and random psoas strength
    max_obstacles: int = 3  # round 2 of the challenge used 10 (at difficulty 2)
    quirks_2017: bool = True  # reproduce the graded environment's two quirks (docs/environment.md)
    max_episode_steps: int = 1000  # control steps of 10 ms
    # the agent's observation: "raw41" (the graded 41 values) or "transformed57" (l2r_jax.envs.transform);
    # RunEnv and CpuRunEnv always give raw41, wrappers.make_env and the CPU runner apply the layout
    obs: str = "raw41"
    frame_skip: int = 1  # control steps per action (wrappers.FrameSkip, the CPU runner)
    # "opensim": OpenSim's Thelen muscles and Hunt-Crossley contact on MuJoCo's skeleton (l2r_jax.physics);
    # "mujoco": MuJoCo's own rigid-tendon muscles and soft contacts (docs/physics.md)
    physics: str = "opensim"
    # MJX only: matrix products of the physics and observation in "float32" (exact), or JAX's
    # "default" (TensorFloat32 on recent NVIDIA GPUs, e.g. H100: 10-bit mantissas)
    physics_precision: str = "float32"
    # physics step (s), a divisor of the 10 ms control step; None: the physics' own (opensim: 2.5 ms,
    # l2r_jax.physics.step.TIMESTEP; mujoco: the MJCF's 1.25 ms)
    timestep: float | None = None
    solver_iterations: int | None = None  # override the MJCF's constraint solver iterations
    ls_iterations: int | None = None  # override the MJCF's line-search iterations
    model_path: str | None = None  # MJCF; default: models/gait9dof18musc.xml

    def __post_init__(self):
        if self.difficulty not in (0, 1, 2) or type(self.difficulty) is not int:
            raise ValueError(f"env.difficulty must be 0, 1 or 2, got {self.difficulty!r}")
        if type(self.max_obstacles) is not int or not 0 <= self.max_obstacles <= 20:
            raise ValueError(f"env.max_obstacles must be an int in [0, 20], got {self.max_obstacles!r}")
        if type(self.quirks_2017) is not bool:
            raise ValueError(f"env.quirks_2017 must be a bool, got {self.quirks_2017!r}")
        if type(self.max_episode_steps) is not int or self.max_episode_steps < 1:
            raise ValueError(f"env.max_episode_steps must be a positive int, got {self.max_episode_steps!r}")
        if self.obs not in OBS_LAYOUTS:
            raise ValueError(f"env.obs must be one of {sorted(OBS_LAYOUTS)}, got {self.obs!r}")
        check_frame_skip(self.frame_skip)
        if self.physics not in PHYSICS:
            raise ValueError(f"env.physics must be one of {PHYSICS}, got {self.physics!r}")
        check_matmul_precision("env.physics_precision", self.physics_precision)
        if self.timestep is not None:
            substeps(self.timestep)
        for name in ("solver_iterations", "ls_iterations"):
            v = getattr(self, name)
            if v is not None and (type(v) is not int or v < 1):
                raise ValueError(f"env.{name} must be a positive int or None, got {v!r}")
        if self.model_path is not None and not Path(self.model_path).is_file():
            raise ValueError(f"env.model_path {self.model_path!r} is not a file")

    @classmethod
    def of(cls, config: EnvConfig | None) -> EnvConfig:
        """``config``, or the defaults for None; TypeError naming anything else (e.g. a layout name)."""
        if config is None:
            return cls()
        if not isinstance(config, cls):
            raise TypeError(
                f"config must be an EnvConfig or None, got {config!r} (settings go as keywords: obs=...)"
            )
        return config

    @classmethod
    def from_saved(cls, saved: dict) -> EnvConfig:
        """The config of a saved settings dict (a policy file's ``meta["env"]``, a run's
        ``config.json`` ``env``), with ``ENV_CONFIG_BEFORE`` for what older ones do not record.
        Raises ValueError naming unknown or bad settings."""
        known = {f.name for f in dataclasses.fields(cls)}
        if unknown := sorted(set(saved) - known):
            raise ValueError(f"unknown env settings {unknown}; known: {sorted(known)}")
        return cls(**{**ENV_CONFIG_BEFORE, **saved})


def check_frame_skip(k, name: str = "env.frame_skip") -> int:
    """``k`` if it is a frame skip (an int >= 1: control steps per action), else ValueError naming ``name``."""
    if type(k) is not int or k < 1:
        raise ValueError(f"{name} must be an int >= 1, got {k!r}")
    return k


def substeps(timestep) -> int:
    """Physics steps per control step; ValueError unless ``timestep`` (s) divides CONTROL_DT."""
    if not isinstance(timestep, (int, float)) or isinstance(timestep, bool) or not 0 < timestep <= CONTROL_DT:
        raise ValueError(f"env.timestep must be a number of seconds in (0, {CONTROL_DT}], got {timestep!r}")
    n = round(CONTROL_DT / timestep)
    if abs(n * timestep - CONTROL_DT) > 1e-9:
        raise ValueError(f"env.timestep {timestep} s does not divide the control step {CONTROL_DT} s")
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
        nxt = xp.where(
            xp.any(ahead),
            xp.stack([x[first] - pelvis_x, y[first], r[first]]),
            xp.asarray(NO_OBSTACLE, dtype=qpos.dtype),
        )
    else:
        nxt = xp.asarray(NO_OBSTACLE, dtype=qpos.dtype)
    return xp.concatenate(
        [
            q[:3],
            qd[:3],
            q[3:],
            qd[3:],
            com[:2],
            com_vel[:2],
            bodies,
            xp.asarray(strength, dtype=qpos.dtype),
            nxt,
        ]
    ).astype(qpos.dtype)


def episode_end(xp, pelvis_y, steps, max_episode_steps, finite):
    """(fell, done, truncation) after a control step: the episode ends when the pelvis is below
    FALL_HEIGHT (``pelvis_y``, m), after ``max_episode_steps`` control steps (``steps``), or when
    the physics went non-finite (``finite`` false); ``truncation``: the step limit, not a fall or
    the physics, ended it. Booleans of ``xp`` (numpy or jax.numpy)."""
    fell = pelvis_y < FALL_HEIGHT
    timeout = steps >= max_episode_steps
    done = xp.logical_or(xp.logical_or(fell, timeout), xp.logical_not(finite))
    truncation = xp.logical_and(xp.logical_and(timeout, xp.logical_not(fell)), finite)
    return fell, done, truncation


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


# The training lever of per-muscle strengths (RunEnv's muscle_strength_sd): multipliers of max
# isometric force clip(1 + sd * N(0, 1), *MUSCLE_STRENGTH_BOUNDS), the psoas rule's floor of 0.5 and
# its mirror image above 1
MUSCLE_STRENGTH_BOUNDS = (0.5, 1.5)
MUSCLE_STRENGTH_SD_MAX = 0.5


def check_muscle_strength_sd(sd, physics: str, name: str = "muscle_strength_sd"):
    """Raise ValueError unless ``sd`` is a float in [0, MUSCLE_STRENGTH_SD_MAX], and 0 unless
    ``physics`` is "opensim" (the mujoco physics' muscles are MuJoCo's; not randomized)."""
    if isinstance(sd, bool) or not isinstance(sd, (int, float)) or not 0 <= sd <= MUSCLE_STRENGTH_SD_MAX:
        raise ValueError(f"{name} must be a number in [0, {MUSCLE_STRENGTH_SD_MAX}], got {sd!r}")
    if sd and physics != "opensim":
        raise ValueError(f"{name}={sd} needs env.physics=opensim (got {physics!r})")


PARKED_OBSTACLE = (0.0, -0.1, 0.0)  # (x, y, r) of an unused slot, as in the original
UNUSED_RADIUS = 1e-6  # m: an unused slot's collision radius when radii reach the physics
# The 2017 env's obstacle bodies (osim-rl run.py): mass 1e-4 kg, a contact sphere of radius 0.1 m
# (every obstacle collided with it: quirk 2), a HuntCrossleyForce against the four foot spheres:
# stiffness (N/m^2), dissipation (s/m), static, dynamic, viscous friction, transition velocity (m/s).
OBSTACLE_MASS = 1e-4
OBSTACLE_RADIUS_2017 = 0.1
OBSTACLE_HUNT_CROSSLEY = (1e7, 1e-5, 0.0, 0.0, 0.0, 0.01)  # stiffness 1e6 / r at r = 0.1 m


def course_ahead(obstacles, active) -> list[tuple[float, list[float]]]:
    """(x + radius, [x, y, radius]) of each active obstacle (m) of numpy ``obstacles`` (n_slots, 3)
    and ``active`` (n_slots,), in slot order (x order): what
    ``obstacles_ahead`` searches, computed once per course."""
    return [(x + r, [x, y, r]) for (x, y, r), on in zip(obstacles.tolist(), active.tolist()) if on]


def obstacles_ahead(course: list[tuple[float, list[float]]], pelvis_x: float, n: int) -> list[list[float]]:
    """The first ``n`` obstacles of ``course_ahead`` with x + radius >= ``pelvis_x``, in x order, as
    [x - pelvis_x, y, radius] (m): what the observations see ahead."""
    rows = []
    for end, (x, y, r) in course:
        if end >= pelvis_x:
            rows.append([x - pelvis_x, y, r])
            if len(rows) == n:
                break
    return rows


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
