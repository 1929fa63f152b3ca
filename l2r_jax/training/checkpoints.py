"""Orbax checkpoints of a run's training state, ``run_dir/checkpoints/<env_steps>``."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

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

    manager.save(steps, args=ocp.args.StandardSave(pack(tree)))
    manager.wait_until_finished()  # the next epoch donates the state's buffers


def restore(manager, steps: int, init):
    """The checkpoint at ``steps`` in the structure ``init()`` returns."""
    import orbax.checkpoint as ocp

    template = jax.eval_shape(init)
    return unpack(manager.restore(steps, args=ocp.args.StandardRestore(pack(template))), template)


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
