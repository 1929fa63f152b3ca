"""NAF (Gu et al. 2016), the report's "Continuous DQN", as an agent of ``l2r_jax.agents.offpolicy``.

Q is quadratic in the action, so its maximum is known in closed form: mu(x) is the greedy action
and V(x) the state value. Three MLPs: V(x) -> 1; mu(x) -> n with sigmoid output (muscle
excitations in [0, 1]); l(x) -> n(n+1)/2 entries of a lower-triangular L(x) (n = action size).

    L            = diag(exp(b tanh(l[:n] / b))) + strict lower triangle filled row by row with l[n:]
    P            = L L^T                                   (positive definite)
    Q(x, u)      = V(x) - 1/2 (u - mu(x))^T P(x) (u - mu(x)) = V(x) - 1/2 |L(x)^T (u - mu(x))|^2
    y            = r + discount * V_target(x')             (max_u Q_target(x', u) = V_target(x'))
    loss         = mean((Q(x, u) - y)^2)                   (one Adam over V, mu and l)
    V_target     <- (1 - tau) V_target + tau V             (Polyak, every update)

Only V has a target network: the target is V_target(x') alone, mu and L never enter it. The
paper's diagonal is exp(l); ours bounds its log smoothly to [-b, b], b = ``LOG_DIAG_BOUND`` = 5
(P's diagonal within e^-10..e^10): with unnormalized observations (an absent obstacle is reported
100 m ahead) exp(l) overflowed float32 in the first updates (naf_report, 8 envs: NaN losses).
Presets: ``PRESETS["naf_report"]`` is the report's (V and mu [32, 32, 16], L [64, 64], relu,
gamma 0.995, replay 100k, batch 100, lr 1e-3, OU theta 0.15 / mu 0 / sigma 0.2, tau 1e-3);
``PRESETS["naf"]`` is sized for thousands of envs, like ``ddpg.PRESETS["ddpg"]``.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from l2r_jax.agents import parallel
from l2r_jax.agents.networks import MLP
from l2r_jax.agents.offpolicy import THOUSANDS_OF_ENVS, OffPolicyConfig
from l2r_jax.agents.replay import Transition
from l2r_jax.checks import check_layer_sizes


@dataclasses.dataclass(frozen=True)
class NAFConfig(OffPolicyConfig):
    value_hidden: tuple[int, ...] = (32, 32, 16)  # V(x)
    action_hidden: tuple[int, ...] = (32, 32, 16)  # mu(x), the exported policy
    l_hidden: tuple[int, ...] = (64, 64)  # L(x): n(n+1)/2 outputs
    lr: float = 1e-3  # Adam over all three networks
    tau: float = 1e-3  # Polyak rate of the target V per update
    layer_norm: bool = False  # layer normalization in all three networks

    RANGES: ClassVar[dict[str, str]] = {**OffPolicyConfig.RANGES, "lr": "(0, 1]", "tau": "(0, 1]"}

    def __post_init__(self):
        super().__post_init__()
        check_layer_sizes(self, ("value_hidden", "action_hidden", "l_hidden"), "algo.")


PRESETS = {
    "naf_report": NAFConfig(),
    "naf": NAFConfig(
        value_hidden=(256, 256), action_hidden=(256, 256), l_hidden=(256, 256), lr=3e-4, **THOUSANDS_OF_ENVS
    ),
}


LOG_DIAG_BOUND = 5.0  # |log L_ii| < 5


def tril_index(n: int) -> np.ndarray:
    """[n, n] int: where each entry of L is read from ``concat([0], exp(l[:n]), l[n:])``."""
    index = np.zeros((n, n), np.int32)  # upper triangle: the 0
    index[np.diag_indices(n)] = 1 + np.arange(n)
    rows, cols = np.tril_indices(n, -1)  # row by row
    index[rows, cols] = 1 + n + np.arange(len(rows))
    return index


def lower_triangular(entries: jax.Array, n: int) -> jax.Array:
    """[..., n(n+1)/2] -> L [..., n, n]: diagonal exp(b tanh(entries[:n] / b)), strict lower
    triangle entries[n:] row by row, zeros above. A gather, so gradients stay finite (no masked exp)."""
    b = LOG_DIAG_BOUND
    diagonal = jnp.exp(b * jnp.tanh(entries[..., :n] / b))
    padded = jnp.concatenate([jnp.zeros_like(entries[..., :1]), diagonal, entries[..., n:]], -1)
    return padded[..., tril_index(n)]


@struct.dataclass
class NAFState:
    params: dict  # {"value", "mu", "l"}: flax variables of each MLP
    target_value: dict
    opt: optax.OptState


class NAF:
    def __init__(self, cfg: NAFConfig, obs_size: int, action_size: int, axis_name: str | None = None):
        """``axis_name``: average gradients over that device axis (``l2r_jax.agents.parallel``)."""
        self.cfg = cfg
        self.obs_size, self.action_size = obs_size, action_size
        n = action_size
        self.value = MLP(cfg.value_hidden, 1, layer_norm=cfg.layer_norm)
        self.mu = MLP(cfg.action_hidden, n, output="sigmoid", layer_norm=cfg.layer_norm)
        self.l = MLP(cfg.l_hidden, n * (n + 1) // 2, layer_norm=cfg.layer_norm)
        self.optimizer = parallel.optimizer(optax.adam(cfg.lr), axis_name)

    def init(self, key: jax.Array) -> NAFState:
        key_v, key_mu, key_l = jax.random.split(key, 3)
        obs = jnp.zeros((1, self.obs_size))
        params = {
            "value": self.value.init(key_v, obs),
            "mu": self.mu.init(key_mu, obs),
            "l": self.l.init(key_l, obs),
        }
        return NAFState(params, params["value"], self.optimizer.init(params))

    def policy(self, params: dict, obs: jax.Array) -> jax.Array:
        return self.mu.apply(params, obs)

    def policy_params(self, state: NAFState) -> dict:
        return state.params["mu"]

    def v(self, value_params: dict, obs: jax.Array) -> jax.Array:
        return self.value.apply(value_params, obs)[..., 0]

    def heads(self, params: dict, obs: jax.Array):
        """(V [b], mu [b, n], L [b, n, n]) of observations [b, obs_size]."""
        entries = self.l.apply(params["l"], obs)
        return (
            self.v(params["value"], obs),
            self.mu.apply(params["mu"], obs),
            lower_triangular(entries, self.action_size),
        )

    def q(self, params: dict, obs: jax.Array, action: jax.Array):
        """(Q [b], V [b]): Q(x, u) = V(x) - 1/2 |L(x)^T (u - mu(x))|^2."""
        v, mu, lower = self.heads(params, obs)
        z = jnp.einsum("...ij,...i->...j", lower, action - mu)  # L^T (u - mu)
        return v - 0.5 * jnp.sum(z * z, -1), v

    def loss(self, params: dict, state: NAFState, batch: Transition):
        target = jax.lax.stop_gradient(
            batch.reward + batch.discount * self.v(state.target_value, batch.next_obs)
        )
        q, v = self.q(params, batch.obs, batch.action)
        return jnp.mean((q - target) ** 2), (q, v)

    def update(self, state: NAFState, batch: Transition, key: jax.Array):
        del key  # NAF's update is deterministic
        (loss, (q, v)), grads = jax.value_and_grad(self.loss, has_aux=True)(state.params, state, batch)
        updates, opt = self.optimizer.update(grads, state.opt)
        params = optax.apply_updates(state.params, updates)
        target_value = optax.incremental_update(params["value"], state.target_value, self.cfg.tau)
        return NAFState(params, target_value, opt), {
            "train/critic_loss": loss,
            "train/q": jnp.mean(q),
            "train/v": jnp.mean(v),
        }
