"""Checkpoint digests: a damaged checkpoint is named and skipped on resume, never restored silently."""

import json
import shutil

import numpy as np
import pytest
from conftest import run_files
from test_training import system_records, tiny_config

from l2r_jax.policy import load_policy
from l2r_jax.training import checkpoints, logs, loop, run_folder

# test_training's tiny run, shorter: checkpoints at 40, ..., 160 env steps, the last 3 kept.
SHORT = dict(total_steps=160, eval_every=160)
MORE = dict(SHORT, total_steps=200)  # a resume that trains on (one at total_steps does nothing)
DIGESTS, DAMAGED = "checkpoint_digests.json", "damaged_checkpoints"  # in the run folder (docs/training.md)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory, compile_cache):
    return loop.train(tiny_config(tmp_path_factory.mktemp("runs") / "short", **SHORT))


def copy_of(run_dir, tmp_path):
    return shutil.copytree(run_dir, tmp_path / "run")


def steps(run_dir):
    return sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir())


def recorded(run_dir):
    return json.loads((run_dir / DIGESTS).read_text())["sha256"]


def damage(run_dir, step, at="middle", seed=0):
    """Random bytes over 64 bytes of the largest data file of a checkpoint: in the middle (wrong
    weights, no error from Orbax) or at the start (a zstd frame header: Orbax fails to decode it)."""
    data = max(
        (run_dir / f"checkpoints/{step}/default/ocdbt.process_0/d").iterdir(), key=lambda p: p.stat().st_size
    )
    b = bytearray(data.read_bytes())
    i = len(b) // 2 if at == "middle" else 0
    noise = np.random.default_rng(seed).integers(1, 256, 64, dtype=np.uint8)
    b[i : i + 64] = (np.frombuffer(bytes(b[i : i + 64]), np.uint8) ^ noise).tobytes()  # every byte changes
    data.write_bytes(bytes(b))
    return data.relative_to(run_dir / f"checkpoints/{step}").as_posix()


def strip(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_s", "perf/env_steps_per_s")} for r in rows]


def test_a_digest_of_each_kept_checkpoint_s_files_is_recorded_and_only_of_those(short_run):
    digests = recorded(short_run)
    assert steps(short_run) == [80, 120, 160] and sorted(map(int, digests)) == [80, 120, 160]  # 40 pruned
    for step, files in digests.items():  # every file, unchanged since its save
        assert files == checkpoints.file_digests(short_run / "checkpoints" / step)
        assert any(name.startswith("default/ocdbt.process_0/d/") for name in files)


def test_a_damaged_newest_checkpoint_is_named_and_the_run_resumes_from_the_previous_one(
    short_run, tmp_path, capsys
):
    run_dir = copy_of(short_run, tmp_path)
    name = damage(run_dir, 160)
    capsys.readouterr()
    loop.train(tiny_config(None, resume=str(run_dir), **MORE))
    err = capsys.readouterr().err
    assert f"checkpoint 160 is damaged ({name} differs from the file saved)" in err
    assert "resuming from checkpoint 120, the newest intact one" in err
    assert (run_dir / DAMAGED / "160" / name).is_file()  # set aside, not deleted
    # as a resume after a kill at 120: the rows after it rewritten, the same as those never damaged
    assert system_records(run_dir)[-1]["env_steps"] == 120
    rows = logs.read_metrics(run_dir)
    assert [r["env_steps"] for r in rows] == [40, 80, 120, 160, 200]
    assert strip(rows[:4]) == strip(logs.read_metrics(short_run))
    assert all(np.isfinite(v) for r in rows for v in r.values())
    assert load_policy(run_dir / "policy.npz").info["env_steps"] == 200
    # the new checkpoints have their own digests
    assert steps(run_dir) == [120, 160, 200] and sorted(map(int, recorded(run_dir))) == [120, 160, 200]
    for step in ("160", "200"):
        assert recorded(run_dir)[step] == checkpoints.file_digests(run_dir / "checkpoints" / step)


def test_a_resume_with_every_checkpoint_damaged_is_refused_in_one_line_naming_each(short_run, tmp_path):
    run_dir = copy_of(short_run, tmp_path)
    names = {step: damage(run_dir, step, seed=step) for step in (80, 120, 160)}
    before = run_files(run_dir)
    with pytest.raises(run_folder.RunDirError, match="no intact checkpoint to resume from") as e:
        loop.train(tiny_config(None, resume=str(run_dir), **MORE))
    message = str(e.value)
    assert "\n" not in message
    for step, name in names.items():
        assert f"checkpoint {step} is damaged ({name} differs from the file saved)" in message
    assert run_files(run_dir) == before  # nothing moved


def test_checkpoints_without_a_recorded_digest_restore_unchecked(short_run, tmp_path, capsys):
    """Run folders from before the digests resume as they did."""
    run_dir = copy_of(short_run, tmp_path)
    (run_dir / DIGESTS).unlink(missing_ok=True)
    capsys.readouterr()
    loop.train(tiny_config(None, resume=str(run_dir), **MORE))
    assert "damaged" not in capsys.readouterr().err
    assert steps(run_dir) == [120, 160, 200] and not (run_dir / DAMAGED).exists()
    assert system_records(run_dir)[-1]["env_steps"] == 160
    assert sorted(map(int, recorded(run_dir))) == [200]  # the new one's


@pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")
def test_a_checkpoint_orbax_cannot_decode_is_named_in_one_line_and_skipped(short_run, tmp_path, capsys):
    """Without a digest to check first, a damaged compressed chunk fails in Orbax (TensorStore):
    the run names the checkpoint in one line, without the tracebacks of Orbax's abandoned reads
    (pages of them, through ``sys.unraisablehook``), and resumes from the previous one."""
    run_dir = copy_of(short_run, tmp_path)
    (run_dir / DIGESTS).unlink(missing_ok=True)
    damage(run_dir, 160, at="start")
    capsys.readouterr()
    loop.train(tiny_config(None, resume=str(run_dir), **MORE))
    [line] = [x for x in capsys.readouterr().err.splitlines() if "damaged" in x]
    assert "checkpoint 160 is damaged (Orbax cannot restore it: " in line
    assert "resuming from checkpoint 120, the newest intact one" in line
    assert strip(logs.read_metrics(run_dir)[:4]) == strip(logs.read_metrics(short_run))
