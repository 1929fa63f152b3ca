"""An on-device ring replay buffer as a pure data structure (``init``, ``insert``, ``sample``).

Shared by the off-policy agents (DDPG, NAF). The buffer is a pytree, so it lives in the
training state, is donated to the jitted epoch and is saved whole in checkpoints.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One env step of every env: obs [n, obs_size], action [n, 18], reward [n], discount [n]
    (gamma times 0 at a fall, gamma at a time limit or mid-episode), next_obs [n, obs_size]."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    discount: jax.Array
    next_obs: jax.Array


@struct.dataclass
class ReplayBuffer:
    data: Transition  # every leaf [capacity, ...]
    position: jax.Array  # int32, next row to write
    size: jax.Array  # int32, rows filled


def init(capacity: int, example: Transition) -> ReplayBuffer:
    """An empty buffer for ``capacity`` rows shaped like one row of ``example`` (leaves [n, ...])."""
    if capacity < 1:
        raise ValueError(f"replay capacity must be positive, got {capacity}")
    data = jax.tree.map(lambda x: jnp.zeros((capacity,) + x.shape[1:], x.dtype), example)
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def capacity(buffer: ReplayBuffer) -> int:
    return jax.tree.leaves(buffer.data)[0].shape[0]


def insert(buffer: ReplayBuffer, batch: Transition) -> ReplayBuffer:
    """Write the batch's n rows at the ring position, overwriting the oldest (n <= capacity)."""
    cap = capacity(buffer)
    n = jax.tree.leaves(batch)[0].shape[0]
    if n > cap:
        raise ValueError(f"a batch of {n} rows does not fit a replay buffer of {cap}")
    rows = (buffer.position + jnp.arange(n)) % cap
    data = jax.tree.map(lambda d, x: d.at[rows].set(x.astype(d.dtype)), buffer.data, batch)
    return ReplayBuffer(data, (buffer.position + n) % cap, jnp.minimum(buffer.size + n, cap))


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """``batch_size`` rows drawn uniformly, with replacement, from the filled rows."""
    rows = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda d: d[rows], buffer.data)
