"""Orbax checkpoints of a run's training state, ``run_dir/checkpoints/<env_steps>``.

Each save records the SHA-256 of every file of the checkpoint in ``run_dir/checkpoint_digests.json``
(beside ``checkpoints/``, which holds step folders only), pruned to the checkpoints Orbax keeps. A
resume (``restore_intact``) checks the newest checkpoint's files against it before Orbax reads them;
one that differs or that Orbax cannot restore is moved to ``run_dir/damaged_checkpoints/`` and the
next older one is tried. Checkpoints without a recorded digest (runs from before) restore unchecked.
"""

from __future__ import annotations

import contextlib
import gc
import hashlib
import json
import os
import shutil
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from l2r_jax.agents import parallel
from l2r_jax.training.config import TrainConfig
from l2r_jax.training.run_folder import RunDirError


def open_manager(cfg: TrainConfig, run_dir: Path):
    """The run's Orbax manager and the step to resume from (None for a new run)."""
    import orbax.checkpoint as ocp

    manager = ocp.CheckpointManager(
        (run_dir / "checkpoints").absolute(), options=ocp.CheckpointManagerOptions(max_to_keep=3, create=True)
    )
    resume_step = manager.latest_step() if cfg.resume is not None else None
    if cfg.resume is not None and resume_step is None:
        manager.close()
        raise RunDirError(f"resume={cfg.resume}: checkpoints/ holds no checkpoint")
    return manager, resume_step


def save(manager, steps: int, tree):
    import orbax.checkpoint as ocp

    saved = manager.save(steps, args=ocp.args.StandardSave(pack(tree)))
    manager.wait_until_finished()  # the next epoch donates the state's buffers
    if parallel.is_leader():  # the files are final now (Orbax has committed and pruned)
        digests = _read_digests(_run_dir(manager)) or {}
        if saved:
            digests[steps] = file_digests(_directory(manager) / str(steps))
        _write_digests(manager, digests)


def restore(manager, steps: int, init):
    """The checkpoint at ``steps``, unchecked, in the structure ``init()`` returns."""
    return _restore(manager, steps, jax.eval_shape(init))


def _restore(manager, steps: int, template):
    """The checkpoint at ``steps`` in the structure of ``template`` (``jax.eval_shape`` of an init)."""
    import orbax.checkpoint as ocp

    return unpack(manager.restore(steps, args=ocp.args.StandardRestore(pack(template))), template)


DIGESTS = "checkpoint_digests.json"
DAMAGED = "damaged_checkpoints"


def restore_intact(manager, init, run_dir: Path | None = None) -> tuple[int, dict]:
    """The newest intact checkpoint, as (its step, the tree in the structure ``init()`` returns).

    A checkpoint is intact when its files match the digests recorded when it was saved (one without
    a record, from a run before them, is not checked) and Orbax restores it. Those newer than it
    are moved to ``run_dir/damaged_checkpoints/``, saying so on stderr, so that the run continues
    from it as after a kill. Raises ``RunDirError`` (closing ``manager``) when none is intact."""
    run_dir = Path(run_dir) if run_dir is not None else _run_dir(manager)
    digests = _read_digests(run_dir)
    if digests is None:
        print(
            f"resume={run_dir}: {DIGESTS} is unreadable; restoring without checking digests", file=sys.stderr
        )
        digests = {}
    template = jax.eval_shape(init)
    rejected = []
    for step in sorted(manager.all_steps(), reverse=True):
        why = _damage(_directory(manager) / str(step), digests[step]) if step in digests else None
        if why is None:
            try:
                with _quiet_abandoned_reads():
                    tree = _restore(manager, step, template)
            except Exception as e:  # a decode error of a damaged file, a missing one, ...
                why = f"Orbax cannot restore it: {_first_line(e)}"
            else:
                _set_aside(manager, run_dir, rejected, step)
                return step, tree
        rejected.append((step, why))
    manager.close()
    raise RunDirError(
        f"resume={run_dir}: no intact checkpoint to resume from: "
        + "; ".join(f"checkpoint {step} is damaged ({why})" for step, why in rejected)
    )


def file_digests(step_dir: Path) -> dict[str, str]:
    """The SHA-256 of each file of a checkpoint folder, by path relative to it."""
    digests = {}
    for path in sorted(p for p in step_dir.rglob("*") if p.is_file()):
        with path.open("rb") as f:
            digests[path.relative_to(step_dir).as_posix()] = hashlib.file_digest(f, "sha256").hexdigest()
    return digests


def _damage(step_dir: Path, recorded: dict[str, str]) -> str | None:
    """How a checkpoint's files differ from those recorded (None: they match; others added are ignored)."""
    differ = []
    for name, digest in recorded.items():
        path = step_dir / name
        if not path.is_file():
            differ.append(f"{name} is missing")
        else:
            with path.open("rb") as f:
                if hashlib.file_digest(f, "sha256").hexdigest() != digest:
                    differ.append(f"{name} differs from the file saved")
    if not differ:
        return None
    return differ[0] + (
        f", and {len(differ) - 1} more of its {len(recorded)} files" if len(differ) > 1 else ""
    )


def _set_aside(manager, run_dir: Path, rejected: list[tuple[int, str]], step: int):
    """Move the ``rejected`` checkpoints (newer than ``step``) out of the manager's folder."""
    if not rejected:
        return
    if parallel.is_leader():
        damaged = run_dir / DAMAGED
        damaged.mkdir(exist_ok=True)
        for bad, _ in rejected:
            dest, n = damaged / str(bad), 0
            while dest.exists():
                n += 1
                dest = damaged / f"{bad}.{n}"
            shutil.move(_directory(manager) / str(bad), dest)
        print(
            f"resume={run_dir}: "
            + "; ".join(f"checkpoint {bad} is damaged ({why})" for bad, why in rejected)
            + f"; moved to {damaged}; resuming from checkpoint {step}, the newest intact one",
            file=sys.stderr,
            flush=True,
        )
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("l2r_jax damaged checkpoints")
    manager.reload()
    if parallel.is_leader():
        _write_digests(manager, _read_digests(run_dir) or {})


def _directory(manager) -> Path:
    return Path(str(manager.directory))


def _run_dir(manager) -> Path:
    return _directory(manager).parent


def _read_digests(run_dir: Path) -> dict[int, dict[str, str]] | None:
    """The recorded digests by step ({} without the file, None if it is unreadable)."""
    path = run_dir / DIGESTS
    if not path.exists():
        return {}
    try:
        return {int(step): files for step, files in json.loads(path.read_text())["sha256"].items()}
    except (ValueError, KeyError, TypeError, AttributeError):
        return None


def _write_digests(manager, digests: dict[int, dict[str, str]]):
    """Rewrite the digests file (atomically) with those of the checkpoints the manager keeps."""
    kept = sorted(set(manager.all_steps()) & set(digests))
    path = _run_dir(manager) / DIGESTS
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"sha256": {str(step): digests[step] for step in kept}}, indent=1))
    os.replace(tmp, path)


@contextlib.contextmanager
def _quiet_abandoned_reads():
    """Orbax stops a restore at the first read that fails; each of its other reads, abandoned, then
    reports an exception of its own through ``sys.unraisablehook``, pages of them (TensorStore's
    specs). Those are dropped while restoring: the failure is reported once, by the caller."""
    hook = sys.unraisablehook

    def quiet(unraisable):
        code = getattr(unraisable.object, "cr_code", None)
        loop_closed = isinstance(unraisable.exc_value, RuntimeError) and "Event loop is closed" in str(
            unraisable.exc_value
        )
        if not (loop_closed or (code is not None and "orbax" in code.co_filename)):
            hook(unraisable)

    sys.unraisablehook = quiet
    try:
        yield
    finally:
        gc.collect()  # the abandoned reads' coroutines are closed here, while quiet
        sys.unraisablehook = hook


def _first_line(e: BaseException) -> str:
    """The innermost cause of an exception, as one line (TensorStore's messages run to pages)."""
    while e.__cause__ is not None:
        e = e.__cause__
    line = (str(e).strip().splitlines() or [""])[0]
    return f"{type(e).__name__}: {line[:300]}"


def pack(tree) -> dict:
    """The non-empty leaves of a pytree by index (Orbax refuses zero-size arrays; MJX has some)."""
    return {
        str(i): jnp.asarray(x) if isinstance(x, float) else x  # brax's normalizer has a float leaf
        for i, x in enumerate(jax.tree.leaves(tree))
        if np.size(x)
    }


def unpack(packed: dict, template):
    """Inverse of ``_pack`` given the tree's structure (``jax.eval_shape``). Zero-size leaves are
    placed as a fresh run's are (committed to the template's devices, or the default one), so
    that the resumed epoch is the same executable, found in the compile cache."""
    leaves, tree = jax.tree.flatten(template)
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree.unflatten(
        tree,
        [
            packed[str(i)]
            if np.size(x)
            else jax.device_put(jnp.zeros(x.shape, x.dtype), getattr(x, "sharding", None) or device)
            for i, x in enumerate(leaves)
        ],
    )
