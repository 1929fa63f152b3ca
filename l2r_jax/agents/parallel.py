"""Data parallelism over devices for the off-policy loop (DDPG, NAF).

With ``n`` devices the training state is *stacked*: every leaf has a leading axis of ``n``,
sharded one slice per device over the mesh axis ``AXIS``. Each device steps its own
``num_envs / n`` envs, keeps its own replay buffer of ``replay_size / n`` transitions and samples
its own ``batch_size / n`` batches; gradients are averaged over devices before each optimizer
step (``optimizer``), and the observation normalizer sees every device's observations, so the
networks and the normalizer stay the same on every device (replicas). ``jax.shard_map`` runs
the per-device epoch; the collectives are ``Collectives``. One device (``mesh=None``) is the
unstacked single-device loop, unchanged.

Across hosts (``jax.distributed.initialize`` before anything else) the mesh spans every
process's devices; each process feeds and reads its own devices (``replica``).
"""

from __future__ import annotations

import dataclasses
import os

import jax
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

AXIS = "d"  # the device axis of the mesh


def is_leader() -> bool:
    """Process 0: the one that writes a run's files when training across processes."""
    return jax.process_index() == 0


def initialize(settings) -> None:
    """``jax.distributed.initialize`` for ``settings`` (``training.DistributedSettings``) with
    more than one process, before anything else runs on a device; CPU collectives over gloo.
    NVLink multicast stays off (``NCCL_NVLS_ENABLE=0`` unless set otherwise)."""
    os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
    if settings.num_processes == 1 or jax.distributed.is_initialized():
        return
    jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU-only runs (tests); GPUs use NCCL
    jax.distributed.initialize(settings.coordinator_address, settings.num_processes, settings.process_id)


def make_mesh(num_devices: int) -> Mesh | None:
    """A 1-D mesh over the first ``num_devices`` devices (all processes'); None for one device."""
    devices = jax.devices()
    if not 1 <= num_devices <= len(devices):
        raise ValueError(
            f"num_devices={num_devices}, but {len(devices)} devices are visible "
            f"({devices[0].platform}); 0 uses them all"
        )
    return None if num_devices == 1 else Mesh(np.array(devices[:num_devices]), (AXIS,))


def stacked_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over the devices."""
    return NamedSharding(mesh, PartitionSpec(AXIS))


def per_device(cfg, n: int):
    """The config each of ``n`` devices runs: batch, replay and learning start divided by ``n``."""
    for name in ("batch_size", "replay_size", "learning_starts"):
        if getattr(cfg, name) % n:
            raise ValueError(f"algo.{name}={getattr(cfg, name)} must be a multiple of the {n} devices")
    return dataclasses.replace(
        cfg,
        batch_size=cfg.batch_size // n,
        replay_size=cfg.replay_size // n,
        learning_starts=cfg.learning_starts // n,
    )


def optimizer(base: optax.GradientTransformation, axis_name: str | None) -> optax.GradientTransformation:
    """``base`` after averaging the gradients over ``axis_name`` (``base`` itself without one)."""
    if axis_name is None:
        return base
    mean = optax.GradientTransformation(
        lambda params: optax.EmptyState(),
        lambda grads, state, params=None: (jax.lax.pmean(grads, axis_name), state),
    )
    return optax.chain(mean, base)


@dataclasses.dataclass(frozen=True)
class Collectives:
    """Reductions over the devices of a data-parallel step; identities on one device."""

    axis_name: str | None = None
    num_devices: int = 1

    def mean(self, x):
        return x if self.axis_name is None else jax.lax.pmean(x, self.axis_name)

    def sum(self, x):
        return x if self.axis_name is None else jax.lax.psum(x, self.axis_name)

    def gather(self, x):
        """Every device's rows of ``x`` (leading axis), concatenated in device order."""
        return x if self.axis_name is None else jax.lax.all_gather(x, self.axis_name, tiled=True)


def replica(tree):
    """This process's first device's slice of a stacked tree: the networks of one replica."""
    return jax.tree.map(lambda x: x.addressable_data(0)[0], tree)
