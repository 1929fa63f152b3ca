"""Running mean and variance of observations (parallel Welford updates), as a pytree."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

STD_EPS = 1e-2  # floor of the std: observation entries that never change (e.g. strengths at difficulty 0)


@struct.dataclass
class Normalizer:
    count: jax.Array  # float32, observations seen
    mean: jax.Array  # [obs_size]
    m2: jax.Array  # [obs_size], sum of squared deviations

    @property
    def std(self) -> jax.Array:
        return jnp.maximum(jnp.sqrt(self.m2 / jnp.maximum(self.count, 1.0)), STD_EPS)


def init(obs_size: int) -> Normalizer:
    return Normalizer(jnp.zeros(()), jnp.zeros(obs_size), jnp.zeros(obs_size))


def update(norm: Normalizer, obs: jax.Array) -> Normalizer:
    """Fold in a batch obs [n, obs_size] (Chan et al.'s parallel variance update)."""
    n = jnp.asarray(obs.shape[0], jnp.float32)
    mean_b = obs.mean(axis=0)
    m2_b = ((obs - mean_b) ** 2).sum(axis=0)
    total = norm.count + n
    delta = mean_b - norm.mean
    mean = norm.mean + delta * n / total
    m2 = norm.m2 + m2_b + delta**2 * norm.count * n / total
    return Normalizer(total, mean, m2)


def apply(norm: Normalizer | None, obs: jax.Array) -> jax.Array:
    """(obs - mean) / std, as the exported policy computes it (``l2r_jax.policy``); the
    identity when ``norm`` is None."""
    if norm is None:
        return obs
    return (obs - norm.mean) / norm.std
