"""Per-episode obstacles and psoas strengths of the 2017 challenge.

Two samplers of the same distributions (``runenv-2017`` spec):

- ``obstacles_2017(seed, ...)`` replays the graded generator's numpy draw exactly, so that
  users can evaluate on the original seeds;
- ``sample_course(key, ...)`` draws from the same distributions with ``jax.random`` inside
  jit, one course per env, without recompiling.

Obstacles are (x, y_centre, r) rows in m, sorted by x. Strengths are (left, right): the
multipliers of max isometric force that the observation reports at indices 36 and 37.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import jax

MAX_OBSTACLES_CAP = 20


def num_obstacles(difficulty: int, max_obstacles: int) -> int:
    """Number of obstacles the 2017 generator draws."""
    if difficulty <= 0:
        return 0
    n = min(3, max_obstacles)
    if max_obstacles > 3:
        n += max(min(MAX_OBSTACLES_CAP, max_obstacles) - n, 0)
    return n


def obstacles_2017(seed: int, difficulty: int, max_obstacles: int = 3):
    """The graded generator's draw: ``(obstacles (n, 3), (left, right))``, numpy.

    Uses its own ``RandomState(seed)``, whose stream equals ``np.random.seed(seed)`` followed by
    the global ``np.random`` calls of the original, without touching the global state.
    """
    rs = np.random.RandomState(seed)
    xs, us, radii = np.zeros(0), np.zeros(0), np.zeros(0)
    if difficulty > 0:
        n = min(3, max_obstacles)
        xs = rs.uniform(1, 5, n)
        us = rs.uniform(-0.25, 0.25, n)
        radii = 0.05 + rs.exponential(0.05, n)
        if max_obstacles > 3:
            k = max(min(MAX_OBSTACLES_CAP, max_obstacles) - n, 0)
            xs = np.concatenate([xs, 5 + np.cumsum(rs.uniform(2, 4, k))])
            us = np.concatenate([us, rs.uniform(-0.05, 0.25, k)])
            radii = np.concatenate([radii, 0.05 + rs.exponential(0.05, k)])
    ys = us * radii
    right = left = 1.0
    if difficulty >= 2:
        right = max(0.5, 1 - rs.normal(0, 0.1))
        left = max(0.5, 1 - rs.normal(0, 0.1))
    obstacles = np.stack([xs, ys, radii], axis=1)
    return obstacles[np.argsort(obstacles[:, 0], kind="stable")], (left, right)


def sample_course(key: jax.Array, difficulty: int, max_obstacles: int):
    """Same distributions as ``obstacles_2017``, drawn with ``jax.random``.

    Returns ``(obstacles (n, 3), strength (2,) left/right)`` with n = ``num_obstacles``.
    ``difficulty`` and ``max_obstacles`` are static.
    """
    import jax  # here, so that the numpy half of this module needs no JAX
    import jax.numpy as jnp

    key_near, key_far, key_strength = jax.random.split(key, 3)
    n_near = min(3, max_obstacles) if difficulty > 0 else 0
    n_far = num_obstacles(difficulty, max_obstacles) - n_near
    kx, ku, kr = jax.random.split(key_near, 3)
    xs = jax.random.uniform(kx, (n_near,), minval=1.0, maxval=5.0)
    us = jax.random.uniform(ku, (n_near,), minval=-0.25, maxval=0.25)
    radii = 0.05 + 0.05 * jax.random.exponential(kr, (n_near,))
    if n_far:
        kx, ku, kr = jax.random.split(key_far, 3)
        xs = jnp.concatenate([xs, 5.0 + jnp.cumsum(jax.random.uniform(kx, (n_far,), minval=2.0, maxval=4.0))])
        us = jnp.concatenate([us, jax.random.uniform(ku, (n_far,), minval=-0.05, maxval=0.25)])
        radii = jnp.concatenate([radii, 0.05 + 0.05 * jax.random.exponential(kr, (n_far,))])
    obstacles = jnp.stack([xs, us * radii, radii], axis=1)
    obstacles = obstacles[jnp.argsort(obstacles[:, 0])]
    if difficulty >= 2:
        right, left = jnp.maximum(0.5, 1.0 - 0.1 * jax.random.normal(key_strength, (2,)))
        strength = jnp.stack([left, right])
    else:
        strength = jnp.ones(2)
    return obstacles, strength
