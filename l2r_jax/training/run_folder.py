"""A run's folder: a new one checked empty and given its ``config.json``, or a resumed one checked
against the settings given."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from l2r_jax.agents import parallel
from l2r_jax.training.config import RunDirError, TrainConfig, jsonable, saved_config

__all__ = ["AlreadyTrained", "RunDirError", "check_time_left", "prepare_run_dir"]


class AlreadyTrained(RunDirError):
    """``resume=`` of a run whose newest checkpoint is at ``total_steps`` or beyond: nothing to do."""


def checkpoint_steps(run_dir: Path) -> list[int]:
    """The env steps of the checkpoints in ``run_dir/checkpoints`` (its folders named by a step), ascending."""
    folder = run_dir / "checkpoints"
    return (
        sorted(int(p.name) for p in folder.iterdir() if p.is_dir() and p.name.isdigit())
        if folder.is_dir()
        else []
    )


def prepare_run_dir(cfg: TrainConfig, name: str) -> Path:
    """The run's folder, checked (``_prepare_run_dir``) by process 0 while the others wait."""
    from jax.experimental import multihost_utils

    run_dir = _prepare_run_dir(cfg, name) if parallel.is_leader() else Path(cfg.resume or cfg.run_dir)
    multihost_utils.sync_global_devices("l2r_jax run_dir")
    return run_dir


def _differences(saved: dict, given: dict, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(key, the run's value, the given one) for each key (nested ones as "env.obs") whose values differ."""
    out = []
    for key in sorted(set(saved) | set(given)):
        a, b = saved.get(key), given.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append((f"{prefix}{key}", a, b))
    return out


def _prepare_run_dir(cfg: TrainConfig, name: str) -> Path:
    if cfg.resume is not None:
        run_dir = Path(cfg.resume)
        if not run_dir.is_dir():
            raise RunDirError(f"resume={cfg.resume}: no such folder")
        if not (run_dir / "checkpoints").is_dir():
            raise RunDirError(f"resume={cfg.resume}: no checkpoints/ folder there to resume from")
        if not checkpoint_steps(run_dir):
            raise RunDirError(
                f"resume={cfg.resume}: the run stopped before its first checkpoint, so there is nothing to "
                f"resume; delete {run_dir} and start it again, or choose another run_dir"
            )
        saved = saved_config(run_dir)
        mine = {**jsonable(cfg), "devices": cfg.devices()}
        keys = (
            "algo",
            "env",
            "num_envs",
            "steps_per_epoch",
            "seed",
            "devices",
            "network_precision",
            "eval_action_noise",
            "muscle_strength_sd",
        )
        differences = _differences({k: saved.get(k) for k in keys}, {k: mine.get(k) for k in keys})
        if differences:
            changed = dict.fromkeys(key.split(".")[0] for key, _, _ in differences)
            values = "; ".join(f"{key}: {a!r} in the run, {b!r} given" for key, a, b in differences)
            raise RunDirError(
                f"resume={cfg.resume}: {', '.join(changed)} differ from the run's config.json "
                f"({values}); only total_steps, intervals and progress may change on resume"
            )
        newest = checkpoint_steps(run_dir)[-1]
        if newest >= cfg.total_steps:
            raise AlreadyTrained(
                f"resume={cfg.resume}: the run is already at {newest:,} env steps (total_steps={cfg.total_steps:,}); "
                "nothing changed; pass a larger total_steps to train on"
            )
        return run_dir
    run_dir = Path(cfg.run_dir or f"runs/{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    if run_dir.exists() and not run_dir.is_dir():
        raise RunDirError(f"run_dir {run_dir} is a file, not a folder")
    if run_dir.is_dir() and any(run_dir.iterdir()):
        if (run_dir / "config.json").is_file() and not checkpoint_steps(run_dir):
            raise RunDirError(
                f"run_dir {run_dir} holds a run that stopped before its first checkpoint (nothing to "
                "resume); delete the folder to start it again, or choose another run_dir"
            )
        raise RunDirError(
            f"run_dir {run_dir} already holds files; pass resume={run_dir} to continue that run, "
            "or choose another run_dir"
        )
    settings = json.dumps({**jsonable(cfg), "devices": cfg.devices()}, indent=2)
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        with (run_dir / "config.json").open("x") as f:  # exclusive: of two runs started at once, one gets it
            f.write(settings)
    except FileExistsError:
        raise RunDirError(f"run_dir {run_dir}: another run started in it at the same time") from None
    except OSError as e:
        raise RunDirError(f"run_dir {run_dir} cannot be written: {e.strerror or e}") from None
    return run_dir


def check_time_left(cfg: TrainConfig, wall_s: float):
    """Refuse a resume that ``max_minutes`` leaves no time: it counts the run's whole training wall
    time, resumes included (``wall_s``, s, from the checkpoint), so the run would stop after one epoch."""
    if cfg.resume is not None and cfg.max_minutes is not None and wall_s >= 60 * cfg.max_minutes:
        raise RunDirError(
            f"resume={cfg.resume}: the run has trained {wall_s / 60:.1f} minutes, and max_minutes="
            f"{cfg.max_minutes:g} counts its whole training time, resumes included; pass a larger "
            f"max_minutes (or max_minutes=null) to train on"
        )
