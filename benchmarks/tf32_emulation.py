"""``python train.py`` with the networks' matrix products rounded as TensorFloat32 rounds them.

    python benchmarks/tf32_emulation.py algo=ppo num_envs=256 algo.batch_size=64 algo.num_minibatches=4 seed=1

Takes train.py's arguments and runs train.py. The question it answers on a CPU: H100 runs with the
networks at JAX's default precision, which on that card may multiply float32
matrices in TF32 (operands rounded to 10 mantissa bits, float32 sums); does that rounding alone
change what PPO learns? Every flax ``Dense`` layer (all networks of ddpg, naf and brax's ppo, not
the physics) computes ``tf32(x) @ tf32(W)``, and its gradients round both operands of each of
their two products too (a custom VJP). Rounding is to nearest, ties to even (the card's own
conversion may differ, e.g. truncate: not checked on a GPU). The run's
``config.json`` does not record the emulation: name its run_dir for it.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import flax.linen.linear
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

import l2r_jax  # noqa: F401  (before jax: its XLA flag)

MANTISSA_BITS_DROPPED = 13  # float32 keeps 23, TF32 10


def tf32(x: jax.Array) -> jax.Array:
    """float32 rounded to TF32's 10 mantissa bits (to nearest, ties to even), as float32."""
    bits = lax.bitcast_convert_type(x.astype(jnp.float32), jnp.uint32)
    dropped = np.uint32((1 << MANTISSA_BITS_DROPPED) - 1)
    odd = (bits >> MANTISSA_BITS_DROPPED) & np.uint32(1)
    return lax.bitcast_convert_type((bits + (dropped >> 1) + odd) & ~dropped, jnp.float32)


@jax.custom_vjp
def tf32_dense(x: jax.Array, w: jax.Array) -> jax.Array:
    """x [..., k] @ w [k, n] with both operands rounded to TF32."""
    return tf32(x) @ tf32(w)


def _forward(x, w):
    x, w = tf32(x), tf32(w)
    return x @ w, (x, w)  # the rounded operands, for the gradient's products


def _backward(residuals, g):
    x, w = residuals
    g = tf32(g)
    return g @ w.T, x.reshape(-1, x.shape[-1]).T @ g.reshape(-1, g.shape[-1])


tf32_dense.defvjp(_forward, _backward)


class _TF32Lax:
    """``jax.lax`` for flax's Dense, with its one product (inputs' last axis by the kernel's first) in TF32."""

    def __getattr__(self, name):
        return getattr(lax, name)

    @staticmethod
    def dot_general(x, w, dimension_numbers, precision=None, preferred_element_type=None):
        if dimension_numbers != (((x.ndim - 1,), (0,)), ((), ())) or w.ndim != 2:
            raise NotImplementedError(f"TF32 emulation covers Dense's product only, got {dimension_numbers}")
        return tf32_dense(x, w)


def _check():
    """The rounding on known values, and a Dense layer's output and gradient through it (after patching)."""
    ulp = 2.0**-10  # of TF32 at 1
    got = tf32(jnp.array([1 + ulp / 2, 1 + 1.5 * ulp, 1 + 0.49 * ulp, -(1 + 0.51 * ulp), 3.0], jnp.float32))
    want = np.array([1, 1 + 2 * ulp, 1, -(1 + ulp), 3.0], np.float32)  # ties to even
    x, w = jnp.full((2, 3), 1 + 0.4 * ulp), jnp.full((3, 1), 1 + 0.4 * ulp)  # TF32: 1 and 1
    dense = lambda w: flax.linen.Dense(1, use_bias=False).apply({"params": {"kernel": w}}, x)
    for what, a, b in (
        ("rounding", got, want),
        ("Dense output", dense(w), np.full((2, 1), 3.0)),
        ("Dense gradient", jax.grad(lambda w: dense(w).sum())(w), np.full((3, 1), 2.0)),
    ):
        if not np.array_equal(np.asarray(a), np.asarray(b, np.float32)):
            raise RuntimeError(f"TF32 emulation: {what} is {np.asarray(a).ravel()}, expected {np.ravel(b)}")


if __name__ == "__main__":
    flax.linen.linear.lax = _TF32Lax()
    _check()
    sys.argv = [str(Path(__file__).resolve().parent.parent / "train.py"), *sys.argv[1:]]
    runpy.run_path(sys.argv[0], run_name="__main__")
