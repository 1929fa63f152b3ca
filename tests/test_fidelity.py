"""The fidelity report against OpenSim 4.6: the targets the OpenSim-like physics meets (docs: Fidelity).

Measured (``python -m l2r_jax.fidelity``, 2017 semantics, accuracy 1e-3): angle RMS at most 0.28 deg
over 0.3 s and 1.05 deg over 1.0 s; zero excitation falls at 1.25 s (OpenSim 1.24), 5 mm further;
the highest pelvis at constant 0.5 within 0.2 mm; sphere forces within 0.3 %; each muscle alone
within 0.68 % of F_max and 0.30 % of l_opt. The MuJoCo physics misses each of them.
"""

import json

import pytest

pytest.importorskip("opensim", reason="OpenSim 4.6 not installed: pip install -e '.[reference]'")

from l2r_jax.opensim import fidelity  # noqa: E402


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("fidelity")
    fidelity.run(out)
    return out, json.loads((out / "fidelity.json").read_text())


def test_writes_json_summary_and_plots(report):
    out, _ = report
    for name in (
        "fidelity.json",
        "summary.md",
        "zero_excitation_fall.png",
        "standing_sphere_forces.png",
        "replay_constant_0.png",
        "replay_random_seed_0.png",
    ):
        assert (out / name).stat().st_size > 0, name
    text = (out / "summary.md").read_text()
    assert (
        "| measure | target | opensim | mujoco |" in text and "**missed**" in text
    )  # the MuJoCo physics misses


def opensim_rows(report):
    return {row["measure"]: row for row in fidelity.table(report)}


def test_reset_observation_matches(report):
    assert report[1]["reset"]["opensim"] < 5e-4  # the quartic knee fit: 0.12 mm


def test_open_loop_angles_within_2_deg_over_03_s_and_5_deg_over_1_s_every_pattern(report):
    replays = report[1]["replays"]
    assert set(replays) == {
        "constant 0",
        "constant 0.2",
        "constant 0.5",
        "constant 1",
        "random seed 0",
        "random seed 1",
        "random seed 2",
    }
    for name, row in replays.items():
        assert row["opensim"]["angle_rms_deg_0.3s"] < 2.0, name
        assert row["opensim"]["angle_rms_deg_1.0s"] < 5.0, name
        assert row["opensim"]["compared_s"] > 1.0, name  # until the first of the two falls


def test_zero_excitation_falls_within_003_s_and_2_cm_of_opensim(report):
    zero = report[1]["replays"]["constant 0"]
    assert zero["reference"]["fall_s"] == pytest.approx(1.24, abs=0.005)
    assert zero["opensim"]["fall_s"] == pytest.approx(zero["reference"]["fall_s"], abs=0.03)
    assert zero["opensim"]["fall_x_m"] == pytest.approx(zero["reference"]["fall_x_m"], abs=0.02)


def test_highest_pelvis_at_constant_half_within_1_cm(report):
    half = report[1]["replays"]["constant 0.5"]
    assert half["opensim"]["peak_height_m"] == pytest.approx(half["reference"]["peak_height_m"], abs=0.01)


def test_standing_force_on_each_sphere_within_5_percent(report):
    standing = report[1]["statics"]["standing"]
    for sphere, force in standing["reference"].items():
        assert force == pytest.approx({"heel": 297.2, "toe": 486.9}[sphere.split("_")[1]], abs=1.0)
        assert standing["opensim"][sphere] == pytest.approx(force, rel=0.05), sphere


def test_each_muscle_alone_within_1_percent(report):
    alone = report[1]["muscles_alone"]
    assert len(alone) == 9
    for muscle, runs in alone.items():
        for run, row in runs.items():
            assert row["opensim"]["force_rms_per_fmax"] < 0.01, (muscle, run)
            assert row["opensim"]["fiber_rms_per_lopt"] < 0.01, (muscle, run)


def test_polynomial_moment_arms_within_2_percent_rms_of_peak(report):
    """Every muscle about every joint it crosses (measured worst: gastroc about the knee, 0.5 %;
    the MuJoCo tendons: 9.2 %)."""
    for muscle, joints in report[1]["statics"]["moment_arms"]["opensim"].items():
        for joint, v in joints.items():
            assert v["rms_rel"] < 0.02, (muscle, joint)


def test_ligament_torques_are_exact(report):
    assert all(v["max_abs_error_Nm"] < 1e-4 for v in report[1]["statics"]["ligaments"].values())


def test_every_target_of_the_table_is_met_by_the_opensim_physics(report):
    for row in fidelity.table(report[1]):
        if row["target"] is not None and row["values"]["opensim"] is not None:
            assert row["values"]["opensim"][1] <= row["target"], row["measure"]
