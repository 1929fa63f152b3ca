"""DDPG (Lillicrap et al. 2016), the report's main algorithm, as an agent of ``l2r_jax.agents.offpolicy``.

Actor mu(s): MLP with sigmoid output (muscle excitations in [0, 1]); critic Q(s, a): MLP over
the concatenated observation and action. One update on a batch (s, a, r, discount, s'):

    y            = r + discount * Q_target(s', mu_target(s'))
    critic loss  = mean((Q(s, a) - y)^2)
    actor loss   = -mean(Q(s, mu(s)))
    targets      <- (1 - tau) targets + tau online            (Polyak, every update)

With ``twin_critics`` (clipped double-Q, Fujimoto et al. 2018, the "TD3" fix of DDPG's value
overestimation) there are two critics Q_1, Q_2 (params stacked on a leading axis), each
regressed on the same y = r + discount * min_i Q_target_i(s', mu_target(s')); the critic loss is
the sum of their mean squared errors and the actor ascends Q_1.

Presets: ``PRESETS["ddpg_report"]`` is the report's (actor [32, 32, 32], critic [64, 64, 64],
gamma 0.995, replay 100k, batch 100, lr 1e-3, OU theta 0.15 / mu 0 / sigma 0.2);
``PRESETS["ddpg"]`` is tuned for thousands of envs (docs/training.md, Presets).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import optax
from flax import struct

from l2r_jax.agents import parallel
from l2r_jax.agents.networks import MLP, Critic
from l2r_jax.agents.offpolicy import THOUSANDS_OF_ENVS, OffPolicyConfig
from l2r_jax.agents.replay import Transition
from l2r_jax.checks import check_layer_sizes


@dataclasses.dataclass(frozen=True)
class DDPGConfig(OffPolicyConfig):
    actor_hidden: tuple[int, ...] = (32, 32, 32)
    critic_hidden: tuple[int, ...] = (64, 64, 64)
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    tau: float = 1e-3  # Polyak rate of the target networks per update
    layer_norm: bool = False  # layer normalization in actor and critic (Reason8, 2017)
    twin_critics: bool = False  # clipped double-Q: two critics, targets from the smaller (TD3)

    RANGES: ClassVar[dict[str, str]] = {
        **OffPolicyConfig.RANGES,
        "actor_lr": "(0, 1]",
        "critic_lr": "(0, 1]",
        "tau": "(0, 1]",
    }

    def __post_init__(self):
        super().__post_init__()
        check_layer_sizes(self, ("actor_hidden", "critic_hidden"), "algo.")


PRESETS = {
    "ddpg_report": DDPGConfig(),
    # and what won on the mujoco physics at 256 envs (twin critics, the alive bonus, the OU spread,
    # one update per 32 transitions), which learns on the opensim physics too (docs/training.md)
    "ddpg": DDPGConfig(
        actor_hidden=(256, 256),
        critic_hidden=(256, 256),
        actor_lr=3e-4,
        critic_lr=3e-4,
        **{
            **THOUSANDS_OF_ENVS,
            "updates_per_step": 32,
            "twin_critics": True,
            "alive_bonus": 0.02,
            "ou_sigma_spread": True,
        },
    ),
}


@struct.dataclass
class DDPGState:
    actor: dict
    critic: dict
    target_actor: dict
    target_critic: dict
    actor_opt: optax.OptState
    critic_opt: optax.OptState


class DDPG:
    def __init__(self, cfg: DDPGConfig, obs_size: int, action_size: int, axis_name: str | None = None):
        """``axis_name``: average gradients over that device axis (``l2r_jax.agents.parallel``)."""
        self.cfg = cfg
        self.obs_size, self.action_size = obs_size, action_size
        self.actor = MLP(cfg.actor_hidden, action_size, output="sigmoid", layer_norm=cfg.layer_norm)
        self.critic = Critic(cfg.critic_hidden, layer_norm=cfg.layer_norm)
        self.actor_optimizer = parallel.optimizer(optax.adam(cfg.actor_lr), axis_name)
        self.critic_optimizer = parallel.optimizer(optax.adam(cfg.critic_lr), axis_name)

    def init(self, key: jax.Array) -> DDPGState:
        key_actor, key_critic = jax.random.split(key)
        obs, action = jnp.zeros((1, self.obs_size)), jnp.zeros((1, self.action_size))
        actor = self.actor.init(key_actor, obs)
        if self.cfg.twin_critics:
            critic = jax.vmap(self.critic.init, in_axes=(0, None, None))(
                jax.random.split(key_critic), obs, action
            )
        else:
            critic = self.critic.init(key_critic, obs, action)
        return DDPGState(
            actor, critic, actor, critic, self.actor_optimizer.init(actor), self.critic_optimizer.init(critic)
        )

    def policy(self, params: dict, obs: jax.Array) -> jax.Array:
        return self.actor.apply(params, obs)

    def policy_params(self, state: DDPGState) -> dict:
        return state.actor

    def q_values(self, critic, obs, action) -> jax.Array:
        """[num_critics, batch] Q(obs, action): one row, or two with ``twin_critics``."""
        if self.cfg.twin_critics:
            return jax.vmap(self.critic.apply, in_axes=(0, None, None))(critic, obs, action)
        return self.critic.apply(critic, obs, action)[None]

    def critic_loss(self, critic, state: DDPGState, batch: Transition):
        next_action = self.actor.apply(state.target_actor, batch.next_obs)
        next_q = jnp.min(self.q_values(state.target_critic, batch.next_obs, next_action), axis=0)
        target = jax.lax.stop_gradient(batch.reward + batch.discount * next_q)
        q = self.q_values(critic, batch.obs, batch.action)
        return jnp.sum(jnp.mean((q - target) ** 2, axis=-1)), q[0]

    def actor_loss(self, actor, critic, obs):
        first = jax.tree.map(lambda x: x[0], critic) if self.cfg.twin_critics else critic
        return -jnp.mean(self.critic.apply(first, obs, self.actor.apply(actor, obs)))

    def update(self, state: DDPGState, batch: Transition, key: jax.Array):
        del key  # DDPG's update is deterministic
        (critic_loss, q), grads = jax.value_and_grad(self.critic_loss, has_aux=True)(
            state.critic, state, batch
        )
        updates, critic_opt = self.critic_optimizer.update(grads, state.critic_opt)
        critic = optax.apply_updates(state.critic, updates)
        actor_loss, grads = jax.value_and_grad(self.actor_loss)(state.actor, critic, batch.obs)
        updates, actor_opt = self.actor_optimizer.update(grads, state.actor_opt)
        actor = optax.apply_updates(state.actor, updates)
        polyak = lambda target, online: optax.incremental_update(online, target, self.cfg.tau)
        new = DDPGState(
            actor,
            critic,
            polyak(state.target_actor, actor),
            polyak(state.target_critic, critic),
            actor_opt,
            critic_opt,
        )
        return new, {"train/critic_loss": critic_loss, "train/actor_loss": actor_loss, "train/q": jnp.mean(q)}
