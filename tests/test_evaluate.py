"""Evaluation episodes: deterministic copies without excitation noise, distinct ones with it, on
the bandit (one-step episodes, reward -sum((a - 0.7)^2) counted as progress), without MJX."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import Bandit

from l2r_jax.training.evaluate import make_episodes, make_evaluate

ENVS = 2048


def half(params, obs):
    """A deterministic policy: every excitation 0.5."""
    return jnp.full(obs.shape[:-1] + (2,), 0.5)


def test_episodes_are_copies_without_noise_and_the_means_are_the_evaluation():
    env = Bandit(auto_reset=False)
    distance, steps = make_episodes(env, half, ENVS, seed=0, episode_steps=(1,))(None)[1]
    np.testing.assert_allclose(distance, -2 * 0.2**2, rtol=1e-6)
    np.testing.assert_array_equal(steps, 1)
    metrics = make_evaluate(env, half, ENVS, seed=0, episode_steps=(1,))(None)
    assert float(metrics["eval/distance_m_1"]) == pytest.approx(float(distance.mean()))
    assert float(metrics["eval/steps_1"]) == 1.0


def test_action_noise_makes_the_episodes_differ_with_the_noise_variance_it_adds():
    env = Bandit(auto_reset=False)
    episodes = make_episodes(env, half, ENVS, seed=0, episode_steps=(1,), action_noise=0.1)
    distance = np.asarray(episodes(None)[1][0])
    assert len(np.unique(distance)) == ENVS
    # E[(0.5 + e - 0.7)^2] = 0.04 + 0.01 per excitation, 2 excitations (-0.08 without noise);
    # an episode's sd is 0.06, the mean's 1.3e-3
    assert distance.mean() == pytest.approx(-2 * (0.04 + 0.01), abs=6e-3)
    np.testing.assert_array_equal(distance, np.asarray(episodes(None)[1][0]))  # same noise every call
    other = make_episodes(env, half, ENVS, seed=1, episode_steps=(1,), action_noise=0.1)
    assert not np.array_equal(distance, np.asarray(other(None)[1][0]))


def test_the_evaluation_with_noise_is_the_mean_of_the_noisy_episodes():
    env = Bandit(auto_reset=False)
    distance = make_episodes(env, half, ENVS, seed=0, episode_steps=(1,), action_noise=0.1)(None)[1][0]
    metrics = make_evaluate(env, half, ENVS, seed=0, episode_steps=(1,), action_noise=0.1)(None)
    assert float(metrics["eval/distance_m_1"]) == pytest.approx(float(distance.mean()), rel=1e-6)
    assert float(metrics["eval/distance_m_1"]) < -0.09  # noise-free -0.08; with noise about -0.10


def test_negative_or_nan_action_noise_is_refused():
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="action_noise must be >= 0"):
            make_episodes(Bandit(auto_reset=False), half, 4, seed=0, action_noise=bad)
