"""benchmarks/divergence.py: where one episode departs from OpenSim's, coordinate by coordinate."""

import numpy as np
import pytest
from divergence import compare  # benchmarks/divergence.py (benchmarks/ is on pytest's pythonpath)

from l2r_jax.envs.task import CONTROL_DT


def traces(steps=101):
    reference = np.zeros((steps, 41))
    reference[:, 1] = np.linspace(0.0, 1.0, steps)  # pelvis x, m
    reference[:, 4] = 1.0  # pelvis vx, m/s
    return reference, reference.copy()


def test_a_coordinate_departs_when_it_stays_beyond_its_limit():
    reference, other = traces()
    t = np.arange(len(other)) * CONTROL_DT
    other[:, 11] = np.deg2rad(10.0 * t)  # left ankle: 1 deg per 0.1 s, past 2 deg after 0.2 s
    other[:, 2] = 0.045 * t  # pelvis y: 0.45 cm per 0.1 s, past 2 cm after 0.444 s
    other[5:8, 7] = np.deg2rad(3.0)  # right knee: 3 deg off for 0.03 s, then back: a lag, not a departure
    out = compare(reference, other, angle_deg=2.0, cm=2.0, sustain_s=0.1)
    assert out["departs_s"]["ankle_angle_l"] == pytest.approx(0.21)
    assert out["departs_s"]["pelvis_y"] == pytest.approx(0.45)
    assert out["departs_s"]["knee_angle_r"] is None and out["departs_s"]["pelvis_x"] is None
    assert out["first"] == "ankle_angle_l" and out["compared_s"] == pytest.approx(1.0)
    assert out["state_at_first"]["pelvis_x_m"] == pytest.approx(0.21)  # OpenSim's state at that step


def test_comparison_runs_until_the_shorter_episode_ends_and_identical_ones_never_depart():
    reference, other = traces()
    out = compare(reference, other[:31], angle_deg=2.0, cm=2.0, sustain_s=0.1)
    assert out["compared_s"] == pytest.approx(0.3) and out["first"] is None
    assert out["angle_rms_deg_0.3s"] == 0.0 and "state_at_first" not in out
