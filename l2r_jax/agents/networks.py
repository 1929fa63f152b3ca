"""The networks of the off-policy agents (DDPG, NAF): plain MLPs in Flax.

Parameter names are part of the export format (``l2r_jax.policy``): Dense layers are
``dense_0 .. dense_n`` (kernel [in, out], bias [out]) and the optional layer norms after each
hidden Dense are ``norm_0 .. norm_{n-1}`` (scale, bias; epsilon ``LAYER_NORM_EPS``).
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax.numpy as jnp

from l2r_jax.policy import ACTIVATIONS as POLICY_ACTIVATIONS
from l2r_jax.policy import LAYER_NORM_EPS

ACTIVATIONS = {name: getattr(nn, name) for name in POLICY_ACTIVATIONS}  # those a policy file can run
OUTPUTS = {"linear": lambda x: x, "sigmoid": nn.sigmoid}


class MLP(nn.Module):
    """Dense -> [LayerNorm] -> activation for each hidden size, then a Dense to ``out`` and
    the ``output`` squashing ("sigmoid": muscle excitations in [0, 1])."""

    hidden: Sequence[int]
    out: int
    activation: str = "relu"
    output: str = "linear"
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x):
        act = ACTIVATIONS[self.activation]
        for i, size in enumerate(self.hidden):
            x = nn.Dense(size, name=f"dense_{i}")(x)
            if self.layer_norm:
                x = nn.LayerNorm(epsilon=LAYER_NORM_EPS, name=f"norm_{i}")(x)
            x = act(x)
        return OUTPUTS[self.output](nn.Dense(self.out, name=f"dense_{len(self.hidden)}")(x))


class Critic(nn.Module):
    """Q(obs, action): an MLP over the concatenated observation and action, scalar output."""

    hidden: Sequence[int]
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs, action):
        q = MLP(self.hidden, 1, layer_norm=self.layer_norm, name="mlp")(
            jnp.concatenate([obs, action], axis=-1)
        )
        return q[..., 0]
