"""Observation layouts and the left/right mirror map, free of JAX.

``raw41`` is the graded 41-value observation (``l2r_jax.envs.task.observation``). ``transformed57``
is computed from the raw observations of this step and the previous one and from the course:
positions relative to the pelvis, body velocities by finite difference, three obstacles ahead.

=========  ==================================================================================
index      transformed57 entry (m, rad, m/s, rad/s)
=========  ==================================================================================
0          pelvis tilt (rad)
1          pelvis y (m)
2:5        pelvis tilt rate (rad/s), vx, vy (m/s): raw 3:6
5:11       joint angles (rad), ``LEG_JOINTS`` order: hip, knee, ankle right, then left
11:17      their velocities (rad/s)
17:19      centre of mass x - pelvis x, centre of mass y (m)
19:21      centre of mass vx, vy (m/s)
21:34      body origins, x - pelvis x and y (m): head x, y; pelvis y; torso, toes_l, toes_r,
           talus_l, talus_r x, y
34:46      velocities (m/s) of head, torso, toes_l, toes_r, talus_l, talus_r (vx, vy each):
           (raw - previous raw) / dt of the absolute positions
46:48      strengths (left, right)
48:57      the three nearest obstacles ahead (active, x + r >= pelvis x), in x order:
           x - pelvis x, y, radius (m) each; ``NO_OBSTACLE`` (100, 0, 0) where fewer
=========  ==================================================================================

Pelvis x is 0 after the shift, so it is left out of both places (raw 1 and 24) it appears.
``RAW41_NAMES`` and ``TRANSFORMED57_NAMES`` name every entry; the left/right mirror maps
(``mirror_observation``, ``mirror_action``) are index permutations that swap the names' ``_l``
and ``_r``, hence exact involutions. Functions over arrays take ``xp`` (``numpy`` or
``jax.numpy``) and leading batch dimensions.
"""

from __future__ import annotations

import numpy as np

from l2r_jax.envs.model import LEG_JOINTS, OBSERVED_BODIES, PELVIS
from l2r_jax.envs.task import CONTROL_DT, NO_OBSTACLE, OBS_SIZE
from l2r_jax.names import MUSCLE_NAMES

N_OBSTACLES_AHEAD = 3
_SPEEDS = tuple(f"{n}_speed" for n in PELVIS + LEG_JOINTS)
RAW41_NAMES = (
    "pelvis_tilt",
    "pelvis_tx",
    "pelvis_ty",
    *_SPEEDS[:3],
    *LEG_JOINTS,
    *_SPEEDS[3:],
    "com_x",
    "com_y",
    "com_vx",
    "com_vy",
    *(f"{b}_{c}" for b in OBSERVED_BODIES for c in "xy"),
    "strength_l",
    "strength_r",
    "obstacle_x",
    "obstacle_y",
    "obstacle_radius",
)
_INDEX = {n: i for i, n in enumerate(RAW41_NAMES)}
_MOVING = tuple(b for b in OBSERVED_BODIES if b != "pelvis")  # bodies given a velocity
_KEPT = [n for n in RAW41_NAMES[: _INDEX["strength_l"]] if n not in ("pelvis_tx", "pelvis_x")]
_RELATIVE = ("com_x",) + tuple(f"{b}_x" for b in _MOVING)  # x made relative to the pelvis
KEPT_INDEX = np.array([_INDEX[n] for n in _KEPT])  # (34,) raw indices of transformed57 0:34
RELATIVE_MASK = np.isin(np.arange(OBS_SIZE), [_INDEX[n] for n in _RELATIVE])  # (41,) raw x to shift
VELOCITY_INDEX = np.array([_INDEX[f"{b}_{c}"] for b in _MOVING for c in "xy"])  # (12,) raw positions
TRANSFORMED57_NAMES = (
    *(f"{n}_rel" if n in _RELATIVE else n for n in _KEPT),
    *(f"{b}_v{c}" for b in _MOVING for c in "xy"),
    "strength_l",
    "strength_r",
    *(f"obstacle{i}_{c}" for i in range(N_OBSTACLES_AHEAD) for c in ("x_rel", "y", "radius")),
)
TRANSFORMED57_SLICES = {  # the blocks of the table above
    "pelvis": slice(0, 5),
    "joint_angles": slice(5, 11),
    "joint_speeds": slice(11, 17),
    "com": slice(17, 21),
    "body_positions": slice(21, 34),
    "body_velocities": slice(34, 46),
    "strengths": slice(46, 48),
    "obstacles": slice(48, 57),
}
_STRENGTHS = slice(_INDEX["strength_l"], _INDEX["strength_r"] + 1)


def transformed_observation(xp, obs, prev_obs, obstacles, active, dt=CONTROL_DT):
    """(..., 57) transformed57 from raw observations (..., 41) of this step and the previous one.

    prev_obs: equal to ``obs`` on an episode's first step (zero body velocities); obstacles:
    (..., n, 3) x, y, radius (m), sorted by x, n >= 0, and active: (..., n) bool, broadcast
    to the observations' batch; dt: s between the two observations.
    """
    batch = obs.shape[:-1]
    obstacles = xp.broadcast_to(obstacles, batch + obstacles.shape[-2:])  # one course for a batch, too
    active = xp.broadcast_to(active, batch + active.shape[-1:])
    pelvis_x = obs[..., 1:2]
    kept = xp.where(RELATIVE_MASK, obs - pelvis_x, obs)[..., KEPT_INDEX]
    velocity = (obs[..., VELOCITY_INDEX] - prev_obs[..., VELOCITY_INDEX]) / dt
    x, y, r = obstacles[..., 0], obstacles[..., 1], obstacles[..., 2]
    rows = xp.stack([x - pelvis_x, y, r], axis=-1)
    pad = xp.broadcast_to(xp.asarray(NO_OBSTACLE, dtype=obs.dtype), batch + (N_OBSTACLES_AHEAD, 3))
    rows = xp.concatenate([rows.astype(obs.dtype), pad], axis=-2)
    ahead = xp.concatenate(
        [active & (x + r >= pelvis_x), xp.ones(batch + (N_OBSTACLES_AHEAD,), bool)], axis=-1
    )
    first = xp.argsort(xp.where(ahead, 0, 1), axis=-1, stable=True)[
        ..., :N_OBSTACLES_AHEAD
    ]  # slot order = x order
    nearest = xp.take_along_axis(rows, first[..., None], axis=-2).reshape(batch + (3 * N_OBSTACLES_AHEAD,))
    return xp.concatenate([kept, velocity, obs[..., _STRENGTHS], nearest], axis=-1)


def transformed57_one(
    obs: np.ndarray, prev_obs: np.ndarray, ahead: list, dt: float = CONTROL_DT
) -> np.ndarray:
    """``transformed_observation`` of one (41,) numpy observation in a few numpy calls (the CPU
    runner's, where each call counts; a test checks the two equal): ``ahead``, up to three rows
    [x - pelvis x, y, radius] (m) of the obstacles ahead in x order (``CpuRunEnv.obstacles_ahead``)."""
    rows = ahead[:N_OBSTACLES_AHEAD] + [NO_OBSTACLE] * (N_OBSTACLES_AHEAD - len(ahead))
    return np.concatenate(
        (
            np.where(RELATIVE_MASK, obs - obs[1], obs)[KEPT_INDEX],
            (obs[VELOCITY_INDEX] - prev_obs[VELOCITY_INDEX]) / dt,
            obs[_STRENGTHS],
            np.ravel(rows),
        )
    )


def _mirror_name(name: str) -> str:
    return "_".join({"l": "r", "r": "l"}.get(t, t) for t in name.split("_"))


def _mirror_permutation(names) -> np.ndarray:
    index = {n: i for i, n in enumerate(names)}
    return np.array([index[_mirror_name(n)] for n in names])


MIRROR_PERMUTATIONS = {
    "raw41": _mirror_permutation(RAW41_NAMES),
    "transformed57": _mirror_permutation(TRANSFORMED57_NAMES),
}
MIRROR_ACTION = _mirror_permutation(MUSCLE_NAMES)  # (18,) the 9 right and 9 left muscles swapped


def mirror_observation(xp, obs, layout_name: str):
    """(..., size) ``obs`` of ``layout_name`` with left and right legs, feet and strengths swapped."""
    if layout_name not in MIRROR_PERMUTATIONS:
        raise ValueError(f"layout_name must be one of {sorted(MIRROR_PERMUTATIONS)}, got {layout_name!r}")
    return xp.take(obs, MIRROR_PERMUTATIONS[layout_name], axis=-1)


def mirror_action(xp, action):
    """(..., 18) excitations with the 9 right and the 9 left muscles swapped.

    Mirrors the dynamics exactly only where strengths do not break the symmetry: with
    ``quirks_2017`` at difficulty 2 the left strength scales glut_max_l, not iliopsoas_l.
    """
    return xp.take(action, MIRROR_ACTION, axis=-1)
