"""A run's folder: a new one checked empty and given its ``config.json``, or a resumed one checked
against the settings given."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from l2r_jax.agents import parallel
from l2r_jax.training.config import TrainConfig, jsonable, saved_config


class RunDirError(ValueError):
    """A run directory that cannot be used as asked (exists, or holds nothing to resume)."""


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
        if not (run_dir / "checkpoints").is_dir():
            raise RunDirError(f"resume={cfg.resume}: no checkpoints/ folder there to resume from")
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
        )
        differences = _differences({k: saved.get(k) for k in keys}, {k: mine.get(k) for k in keys})
        if differences:
            changed = dict.fromkeys(key.split(".")[0] for key, _, _ in differences)
            values = "; ".join(f"{key}: {a!r} in the run, {b!r} given" for key, a, b in differences)
            raise RunDirError(
                f"resume={cfg.resume}: {', '.join(changed)} differ from the run's config.json "
                f"({values}); only total_steps, intervals and progress may change on resume"
            )
        return run_dir
    run_dir = Path(cfg.run_dir or f"runs/{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    if run_dir.exists() and any(run_dir.iterdir()):
        raise RunDirError(
            f"run_dir {run_dir} already holds files; pass resume={run_dir} to continue that run, "
            "or choose another run_dir"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps({**jsonable(cfg), "devices": cfg.devices()}, indent=2))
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
