"""Settings and run folders: every numeric setting has a stated range and its edges hold; a bad
setting, file or folder stops a run with one line before anything is written, and a run's files
are never left half-written."""

import csv
import dataclasses
import math
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from test_training import tiny_config

from l2r_jax.agents import ddpg, naf, ppo
from l2r_jax.checks import interval
from l2r_jax.training import cli, config, logs, run_folder

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {  # a default instance of each settings type with RANGES
    "train": config.TrainConfig(),
    "ddpg": ddpg.PRESETS["ddpg"],
    "naf": naf.PRESETS["naf"],
    "ppo": ppo.PRESETS["ppo"],
}


def numeric_fields(cfg) -> list[str]:
    return [
        f.name
        for f in dataclasses.fields(cfg)
        if str(f.type).split(" |")[0] in ("int", "float", "tuple[int, ...]")
        and not (f.name.endswith("_hidden") or f.name == "algo")
    ]


@pytest.mark.parametrize("kind", CONFIGS)
def test_every_numeric_setting_has_a_stated_range(kind):
    cfg = CONFIGS[kind]
    assert set(numeric_fields(cfg)) == set(cfg.RANGES)


def edges(text: str, integer: bool):
    """(value, accepted) at and just beyond each finite bound of the interval ``text``."""
    low, high, low_in, high_in = interval(text)
    step = (lambda x, d: x + d) if integer else (lambda x, d: math.nextafter(x, x + d))
    out = []
    if math.isfinite(low):
        out += [(low, low_in), (step(low, -1), False)]
    if math.isfinite(high):
        out += [(high, high_in), (step(high, 1), False)]
    return [(int(v) if integer else v, ok) for v, ok in out]


CASES = [
    (kind, name, value, ok)
    for kind, cfg in CONFIGS.items()
    for name, text in cfg.RANGES.items()
    for value, ok in edges(
        text, str({f.name: f.type for f in dataclasses.fields(cfg)}[name]).startswith(("int", "tuple"))
    )
]


@pytest.mark.parametrize("kind, name, value, accepted", CASES, ids=[f"{k}.{n}={v!r}" for k, n, v, _ in CASES])
def test_the_edges_of_each_range(kind, name, value, accepted):
    cfg = CONFIGS[kind]
    tuple_field = isinstance(getattr(cfg, name), tuple)
    change = {name: (value,) if tuple_field else value}
    if accepted:
        dataclasses.replace(cfg, **change)
    else:
        prefix = "" if kind == "train" else "algo."
        with pytest.raises(ValueError, match=rf"^{prefix}{name}\b.* must be an? \w+ in "):
            dataclasses.replace(cfg, **change)


def train_py(*args, cwd=ROOT):
    return subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *args], cwd=cwd, capture_output=True, text=True
    )


@pytest.mark.parametrize(
    "setting",
    [
        "env.difficulty=7",
        "env.max_obstacles=-1",
        "env.max_episode_steps=0",
        "algo.actor_lr=1e10",
        "eval_episode_steps=[0]",
    ],
)
def test_a_bad_setting_stops_before_the_run_dir_is_made(setting, tmp_path):
    out = train_py(setting, f"run_dir={tmp_path / 'run'}")
    assert out.returncode == 1 and not (tmp_path / "run").exists()
    [line] = [text for text in out.stderr.splitlines() if text.startswith("train.py:")]
    assert setting.split("=")[0] in line and "Traceback" not in out.stderr


def test_a_run_dir_that_is_a_file_or_cannot_be_made_is_named(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(run_folder.RunDirError, match="is a file, not a folder"):
        run_folder._prepare_run_dir(tiny_config(tmp_path / "file"), "ddpg")
    with pytest.raises(run_folder.RunDirError, match=r"run_dir .*file/run cannot be written"):
        run_folder._prepare_run_dir(tiny_config(tmp_path / "file" / "run"), "ddpg")


def checkpointless_run(run_dir: Path) -> Path:
    """The folder of a run that stopped before its first checkpoint."""
    run_folder._prepare_run_dir(tiny_config(run_dir), "ddpg")
    (run_dir / "checkpoints").mkdir()
    return run_dir


def test_a_run_that_stopped_before_its_first_checkpoint_is_explained(tmp_path):
    run_dir = checkpointless_run(tmp_path / "run")
    with pytest.raises(
        run_folder.RunDirError, match="stopped before its first checkpoint .*delete the folder"
    ):
        run_folder._prepare_run_dir(tiny_config(run_dir), "ddpg")
    with pytest.raises(
        run_folder.RunDirError, match="stopped before its first checkpoint, so there is nothing"
    ):
        run_folder._prepare_run_dir(tiny_config(None, resume=str(run_dir)), "ddpg")


@pytest.mark.parametrize(
    "config_json, message",
    [
        (None, r"config.json is missing: .* is not a run folder"),
        ('{"num_envs": 8, "alg', "is not valid JSON"),
    ],
)
def test_resuming_a_folder_without_a_readable_config_names_the_file(tmp_path, config_json, message):
    (tmp_path / "checkpoints" / "40").mkdir(parents=True)
    if config_json is not None:
        (tmp_path / "config.json").write_text(config_json)
    with pytest.raises(run_folder.RunDirError, match=message):
        cli.with_run_settings([f"resume={tmp_path}"])
        run_folder._prepare_run_dir(tiny_config(None, resume=str(tmp_path)), "ddpg")
    out = train_py(f"resume={tmp_path}")
    assert out.returncode == 1 and "Traceback" not in out.stderr and "config.json" in out.stderr


def test_of_two_runs_started_at_once_in_one_folder_one_proceeds(tmp_path, monkeypatch):
    both_checked = threading.Barrier(2)
    mkdir = Path.mkdir

    def mkdir_after_both_checked(self, *args, **kwargs):  # both runs found the folder free
        both_checked.wait(timeout=10)
        return mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", mkdir_after_both_checked)
    outcomes = []

    def start():
        try:
            run_folder._prepare_run_dir(tiny_config(tmp_path / "run"), "ddpg")
            outcomes.append("ran")
        except run_folder.RunDirError as e:
            outcomes.append(str(e))

    threads = [threading.Thread(target=start) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert outcomes.count("ran") == 1 and any(
        "another run started in it at the same time" in o for o in outcomes
    )


def test_metrics_are_rewritten_whole_or_not_at_all(tmp_path, monkeypatch):
    (tmp_path / "metrics.csv").write_text("env_steps,wall_s\n40,1.0\n80,2.0\n")

    def killed(*args):
        raise KeyboardInterrupt  # the process stops while the rows are being written

    monkeypatch.setattr(csv.DictWriter, "writerows", killed)
    with pytest.raises(KeyboardInterrupt):
        logs.RunLog(tmp_path, [], resume_step=80)
    assert (tmp_path / "metrics.csv").read_text() == "env_steps,wall_s\n40,1.0\n80,2.0\n"
