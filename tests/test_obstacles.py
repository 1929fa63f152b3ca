"""Obstacles and strengths: the graded numpy draw, and the jax sampler's distributions."""

import jax
import numpy as np
import pytest

from l2r_jax.envs.obstacles import num_obstacles, obstacles_2017, sample_course


def graded_draw(seed, difficulty, max_obstacles):
    """The spec's draw order, written out with the global numpy RNG as the 2017 grader used it."""
    np.random.seed(seed)
    xs, ys, rs = [], [], []
    if difficulty > 0:
        n = min(3, max_obstacles)
        xs = list(np.random.uniform(1, 5, n))
        us = list(np.random.uniform(-0.25, 0.25, n))
        rs = list(0.05 + np.random.exponential(0.05, n))
        if max_obstacles > 3:
            k = max(min(20, max_obstacles) - n, 0)
            xs += list(5 + np.cumsum(np.random.uniform(2, 4, k)))
            us += list(np.random.uniform(-0.05, 0.25, k))
            rs += list(0.05 + np.random.exponential(0.05, k))
        ys = [u * r for u, r in zip(us, rs)]
    left = right = 1.0
    if difficulty >= 2:
        right = max(0.5, 1 - np.random.normal(0, 0.1))
        left = max(0.5, 1 - np.random.normal(0, 0.1))
    return sorted(zip(xs, ys, rs)), (left, right)


@pytest.mark.parametrize("seed", [0, 1, 42, 2017, 123456])
@pytest.mark.parametrize("difficulty, max_obstacles", [(0, 3), (1, 3), (2, 3), (2, 10), (1, 25)])
def test_obstacles_2017_equals_the_graded_draw(seed, difficulty, max_obstacles):
    obstacles, strength = obstacles_2017(seed, difficulty, max_obstacles)
    expected, expected_strength = graded_draw(seed, difficulty, max_obstacles)
    assert obstacles.shape == (len(expected), 3)
    np.testing.assert_array_equal(obstacles, np.array(expected).reshape(-1, 3))
    assert strength == expected_strength


def test_obstacles_2017_leaves_the_global_rng_alone():
    np.random.seed(7)
    before = np.random.get_state()[1].copy()
    obstacles_2017(3, 2, 10)
    np.testing.assert_array_equal(np.random.get_state()[1], before)


def test_obstacle_counts():
    assert [
        num_obstacles(0, 10),
        num_obstacles(1, 3),
        num_obstacles(2, 10),
        num_obstacles(1, 2),
        num_obstacles(2, 50),
    ] == [0, 3, 10, 2, 20]


def test_sampler_distributions_match_the_spec():
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    obstacles, strength = jax.vmap(lambda k: sample_course(k, 2, 10))(keys)
    obstacles, strength = np.asarray(obstacles), np.asarray(strength)
    assert obstacles.shape == (4000, 10, 3) and strength.shape == (4000, 2)
    assert np.all(np.diff(obstacles[:, :, 0], axis=1) >= 0)  # sorted by x
    near, far = obstacles[:, :3], obstacles[:, 3:]
    x, r = near[..., 0], near[..., 2]
    assert x.min() >= 1 and x.max() <= 5 and abs(x.mean() - 3) < 0.03  # U(1, 5)
    assert r.min() >= 0.05 and abs(r.mean() - 0.1) < 0.002  # 0.05 + Exp(0.05)
    assert abs(np.std(r) - 0.05) < 0.002
    u = near[..., 1] / r
    assert u.min() >= -0.25 and u.max() <= 0.25 and abs(u.mean()) < 0.005  # y = U(-0.25, 0.25) r
    gaps = np.diff(far[..., 0], axis=1)
    assert gaps.min() >= 2 and gaps.max() <= 4 and abs(gaps.mean() - 3) < 0.02  # U(2, 4) spacing
    assert far[:, 0, 0].min() >= 7 and far[:, 0, 0].max() <= 9  # 5 + first gap
    u_far = far[..., 1] / far[..., 2]
    assert u_far.min() >= -0.05 and u_far.max() <= 0.25 and abs(u_far.mean() - 0.1) < 0.005
    assert strength.min() >= 0.5 and abs(strength.mean() - 1) < 0.005  # max(0.5, 1 - N(0, 0.1))
    assert abs(strength.std() - 0.1) < 0.005


def test_sampler_without_obstacles_or_strength_changes():
    obstacles, strength = sample_course(jax.random.PRNGKey(0), 0, 10)
    assert obstacles.shape == (0, 3)
    np.testing.assert_array_equal(strength, [1.0, 1.0])
    _, strength = sample_course(jax.random.PRNGKey(0), 1, 3)
    np.testing.assert_array_equal(strength, [1.0, 1.0])
