"""benchmarks/strength_robustness.py's episodes (``carry_over.mjx_episodes`` with
``muscle_strength_sd``): a policy's MJX episodes with its muscles' strengths randomized."""

import numpy as np
import pytest
from carry_over import mjx_episodes  # benchmarks/ (on pytest's pythonpath)
from test_run import random_policy


def test_episodes_with_randomized_strengths_differ_from_the_graded_ones(tmp_path):
    policy = random_policy(
        tmp_path / "p.npz", "raw41", frame_skip=1, env={"difficulty": 0, "max_obstacles": 3}
    )
    graded, graded_steps = mjx_episodes(policy, 4, 0.0, 20, 0, difficulty=None)
    drawn, drawn_steps = mjx_episodes(policy, 4, 0.0, 20, 0, difficulty=None, muscle_strength_sd=0.3)
    assert graded.shape == drawn.shape == (4,) and (graded_steps <= 20).all() and (drawn_steps <= 20).all()
    assert np.ptp(graded) == 0  # difficulty 0: the same deterministic episode four times
    assert np.ptp(drawn) > 0  # each episode its own strengths


def test_a_policy_of_the_mujoco_physics_is_refused(tmp_path):
    policy = random_policy(tmp_path / "p.npz", "raw41", frame_skip=1, env={"physics": "mujoco"})
    with pytest.raises(ValueError, match="needs env.physics=opensim"):
        mjx_episodes(policy, 2, 0.0, 5, 0, difficulty=None, muscle_strength_sd=0.1)
