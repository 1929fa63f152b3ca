"""The off-policy training loop shared by DDPG and NAF, fully jitted.

One training step acts in every env (deterministic policy, optionally parameter-space noise,
plus Ornstein-Uhlenbeck noise, of one scale or spread over the envs, clipped to [0, 1]), steps
the batched env, inserts the transitions into the on-device replay buffer, then runs
``updates_per_step`` gradient updates of the agent on sampled (optionally mirrored) batches.
``make_epoch`` scans ``steps_per_epoch`` such steps in one jitted call with the state donated.
Everything the run needs to continue exactly (networks, optimizers, buffer, normalizer, env
states, noise, key, counters) is one pytree, ``OffPolicyState``, which is what checkpoints
save. On several devices (``mesh``) the state is stacked, one slice per device, and the epoch
data-parallel (``l2r_jax.agents.parallel``).

An agent (``l2r_jax.agents.ddpg.DDPG``, ``l2r_jax.agents.naf.NAF``) supplies ``init(key)``,
``policy(params, obs)`` (deterministic actions in [0, 1] from normalized observations),
``policy_params(agent_state)`` and ``update(agent_state, batch, key)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Protocol

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env
from flax import struct

from l2r_jax.agents import normalizer as norm_lib
from l2r_jax.agents import parallel, replay
from l2r_jax.checks import check_finite_floats, check_ranges
from l2r_jax.envs.transform import mirror_action, mirror_observation
from l2r_jax.envs.wrappers import SURVIVAL_SHAPING_RANGES, SurvivalShapingSettings


@dataclasses.dataclass(frozen=True)
class OffPolicyConfig(SurvivalShapingSettings):
    """Settings of the loop, common to DDPG and NAF (and ``alive_bonus``, ``fall_penalty``:
    the training env's ``l2r_jax.envs.wrappers.SurvivalShapingSettings``). Steps count env steps of
    all envs."""

    gamma: float = 0.995  # discount per (frame-skipped) env step
    replay_size: int = 100_000  # transitions
    batch_size: int = 100  # transitions per gradient update
    updates_per_step: int = 1  # gradient updates per env step of all envs
    learning_starts: int = 1_000  # transitions in the buffer before updates start
    reward_scale: float = 1.0  # rewards (m) are multiplied by this before learning
    normalize_obs: bool = False  # running mean/std normalization of observations
    ou_theta: float = 0.15  # Ornstein-Uhlenbeck noise, one state per env
    ou_mu: float = 0.0
    ou_sigma: float = 0.2
    # env i of n acts with OU sigma ou_sigma * i / (n - 1), from noiseless to ou_sigma (per-actor
    # exploration as Ape-X's, Horgan et al. 2018), so that the buffer also holds the long episodes
    # of near-deterministic acting; one env keeps ou_sigma; on several devices, over each device's envs
    ou_sigma_spread: bool = False
    param_noise_std: float = 0.0  # initial std of parameter-space noise on the policy (0: off)
    param_noise_target: float = 0.1  # action distance the adaptive parameter noise aims at
    param_noise_interval: int = 50  # env steps between re-perturbations
    mirror: bool = False  # also learn from each sampled batch mirrored left/right

    # each numeric setting's range (checks.check_ranges); a subclass adds its own
    RANGES: ClassVar[dict[str, str]] = {
        **SURVIVAL_SHAPING_RANGES,
        "gamma": "(0, 1]",
        "replay_size": "[1, inf)",
        "batch_size": "[1, inf)",
        "updates_per_step": "[1, inf)",
        "learning_starts": "[0, inf)",
        "reward_scale": "(0, 1e6]",
        "ou_theta": "[0, 1]",
        "ou_mu": "[-1, 1]",  # excitations are in [0, 1]
        "ou_sigma": "[0, 10]",
        "param_noise_std": "[0, 10]",
        "param_noise_target": "[0, 10]",
        "param_noise_interval": "[1, inf)",
    }

    def __post_init__(self):
        check_finite_floats(self, "algo.")  # a subclass's fields too
        check_ranges(self, self.RANGES, "algo.")


class Agent(Protocol):
    def init(self, key: jax.Array) -> Any: ...
    def policy(self, params: Any, obs: jax.Array) -> jax.Array: ...
    def policy_params(self, agent_state: Any) -> Any: ...
    def update(self, agent_state: Any, batch: replay.Transition, key: jax.Array) -> tuple[Any, dict]: ...


@struct.dataclass
class OffPolicyState:
    agent: Any  # the agent's networks, targets and optimizer states
    buffer: replay.ReplayBuffer
    normalizer: norm_lib.Normalizer
    env_state: Any  # brax State of all envs, leaves [num_envs, ...]
    ou: jax.Array  # [num_envs, action_size] Ornstein-Uhlenbeck noise
    behaviour_params: Any  # the policy params that act: perturbed copy under parameter noise
    param_noise_std: jax.Array
    episode_distance: jax.Array  # [num_envs] m, progress of the running episode
    episode_steps: jax.Array  # [num_envs] int32
    key: jax.Array
    env_steps: jax.Array  # int32, env steps of all envs so far (= transitions collected)


# The settings the ``ddpg`` and ``naf`` presets share, tuned for thousands of envs (docs/training.md);
# tau and layer_norm are each algorithm's own fields of the same meaning.
THOUSANDS_OF_ENVS = dict(
    gamma=0.99,
    replay_size=1_000_000,
    batch_size=1024,
    updates_per_step=16,
    learning_starts=10_000,
    tau=5e-3,
    reward_scale=10.0,
    normalize_obs=True,
    layer_norm=True,
    mirror=True,
)


def _mirror(batch: replay.Transition, obs_layout: str) -> replay.Transition:
    return batch.replace(
        obs=mirror_observation(jnp, batch.obs, obs_layout),
        action=mirror_action(jnp, batch.action),
        next_obs=mirror_observation(jnp, batch.next_obs, obs_layout),
    )


def _perturb(params, key, std):
    """Gaussian noise of ``std`` on every Dense kernel and bias (layer norms untouched)."""
    leaves, tree = jax.tree_util.tree_flatten_with_path(params)
    keys = jax.random.split(key, len(leaves))
    out = [
        x if any("norm" in str(p) for p in path) else x + std * jax.random.normal(k, x.shape, x.dtype)
        for (path, x), k in zip(leaves, keys)
    ]
    return jax.tree_util.tree_unflatten(tree, out)


def init(
    cfg: OffPolicyConfig,
    env: Env,
    agent: Agent,
    num_envs: int,
    key: jax.Array,
    device_index: jax.Array | None = None,
) -> OffPolicyState:
    """The state of a new run. ``device_index`` (data parallelism): the same networks from
    ``key``, but that device's own envs, noise and keys."""
    key, key_agent, key_env = jax.random.split(key, 3)
    if device_index is not None:
        key, key_env = jax.random.fold_in(key, device_index), jax.random.fold_in(key_env, device_index)
    env_state = jax.vmap(env.reset)(jax.random.split(key_env, num_envs))
    agent_state = agent.init(key_agent)
    obs_size, action_size = env.observation_size, env.action_size
    example = replay.Transition(
        obs=jnp.zeros((1, obs_size)),
        action=jnp.zeros((1, action_size)),
        reward=jnp.zeros(1),
        discount=jnp.zeros(1),
        next_obs=jnp.zeros((1, obs_size)),
    )
    state = OffPolicyState(
        agent=agent_state,
        buffer=replay.init(cfg.replay_size, example),
        normalizer=norm_lib.init(obs_size),
        env_state=env_state,
        ou=jnp.full((num_envs, action_size), cfg.ou_mu, jnp.float32),
        behaviour_params=agent.policy_params(agent_state),
        param_noise_std=jnp.asarray(cfg.param_noise_std, jnp.float32),
        episode_distance=jnp.zeros(num_envs),
        episode_steps=jnp.zeros(num_envs, jnp.int32),
        key=key,
        env_steps=jnp.zeros((), jnp.int32),
    )
    return jax.tree.map(jnp.copy, state)  # distinct buffers (targets start as the online nets): donatable


def init_stacked(
    cfg: OffPolicyConfig, env: Env, agent: Agent, num_envs: int, key: jax.Array, mesh
) -> OffPolicyState:
    """``init`` for each device of ``mesh``, stacked on a leading axis and sharded over it;
    ``cfg`` and ``num_envs`` are the whole run's (each device gets 1 / n of them)."""
    n = mesh.size
    if num_envs % n:
        raise ValueError(f"num_envs={num_envs} must be a multiple of the {n} devices")
    local = parallel.per_device(cfg, n)
    make = jax.vmap(lambda i: init(local, env, agent, num_envs // n, key, device_index=i))
    return jax.jit(make, out_shardings=parallel.stacked_sharding(mesh))(
        np.arange(n)
    )  # host data: any process


def normalized(cfg: OffPolicyConfig, normalizer: norm_lib.Normalizer, obs: jax.Array) -> jax.Array:
    """What the networks see: ``obs`` normalized when ``cfg.normalize_obs``, else as is."""
    return norm_lib.apply(normalizer if cfg.normalize_obs else None, obs)


def policy_network(cfg: OffPolicyConfig, agent: Agent, agent_state, normalizer: norm_lib.Normalizer) -> dict:
    """DDPG's or NAF's policy as ``l2r_jax.policy.save_policy``'s network arguments: the actor MLP
    (relu, sigmoid output, its layer norms) and the observation normalizer (none without
    ``cfg.normalize_obs``)."""
    from l2r_jax.policy import flax_mlp_layers

    layers, norms = flax_mlp_layers(jax.device_get(agent.policy_params(agent_state)))
    mean, std = (
        (np.asarray(normalizer.mean), np.asarray(normalizer.std)) if cfg.normalize_obs else (None, None)
    )
    return {
        "layers": layers,
        "layer_norms": norms,
        "activation": "relu",
        "output": "sigmoid",
        "obs_mean": mean,
        "obs_std": std,
    }


def ou_sigma(cfg: OffPolicyConfig, num_envs: int) -> jax.Array:
    """The OU noise scale of each env, ``[num_envs, 1]`` (``cfg.ou_sigma_spread``) or a scalar."""
    if not cfg.ou_sigma_spread or num_envs == 1:
        return jnp.asarray(cfg.ou_sigma)
    return cfg.ou_sigma * jnp.linspace(0.0, 1.0, num_envs)[:, None]


def make_step(
    cfg: OffPolicyConfig,
    env: Env,
    agent: Agent,
    obs_layout: str,
    across: parallel.Collectives = parallel.Collectives(),
):
    """The pure training step: (state, None) -> (state, per-step metrics). With ``across``
    (inside ``shard_map``), one device's share: ``cfg`` is ``parallel.per_device``'s."""
    step_env = jax.vmap(env.step)

    def update_agent(agent_state, buffer, normalizer, key):
        def one(carry, key):
            agent_state = carry
            key_sample, key_update = jax.random.split(key)
            batch = replay.sample(buffer, key_sample, cfg.batch_size)
            if cfg.mirror:
                batch = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), batch, _mirror(batch, obs_layout))
            batch = batch.replace(
                obs=normalized(cfg, normalizer, batch.obs),
                next_obs=normalized(cfg, normalizer, batch.next_obs),
            )
            return agent.update(agent_state, batch, key_update)

        return jax.lax.scan(one, agent_state, jax.random.split(key, cfg.updates_per_step))

    def step(state: OffPolicyState, _):
        key, key_ou, key_update, key_perturb = jax.random.split(state.key, 4)
        env_state = state.env_state
        obs = env_state.obs  # [num_envs, obs_size], raw
        params = agent.policy_params(state.agent)
        obs_n = normalized(cfg, state.normalizer, obs)

        # Parameter-space noise: re-perturb every interval, adapting the std to the target distance.
        behaviour, noise_std = state.behaviour_params, state.param_noise_std
        if cfg.param_noise_std > 0:
            distance = jnp.sqrt(
                across.mean(jnp.mean((agent.policy(params, obs_n) - agent.policy(behaviour, obs_n)) ** 2))
            )
            resample = (
                state.env_steps // (env_state.obs.shape[0] * across.num_devices) % cfg.param_noise_interval
                == 0
            )
            adapted = jnp.where(distance > cfg.param_noise_target, noise_std / 1.01, noise_std * 1.01)
            noise_std = jnp.where(resample, adapted, noise_std)
            behaviour = jax.tree.map(
                lambda new, old: jnp.where(resample, new, old),
                _perturb(params, key_perturb, noise_std),
                behaviour,
            )
        else:
            behaviour = params
        kick = ou_sigma(cfg, obs.shape[0]) * jax.random.normal(key_ou, state.ou.shape)
        ou = state.ou + cfg.ou_theta * (cfg.ou_mu - state.ou) + kick
        action = jnp.clip(agent.policy(behaviour, obs_n) + ou, 0.0, 1.0)

        nxt = step_env(env_state, action)
        done, truncation = nxt.done, nxt.info["truncation"]
        transition = replay.Transition(
            obs=obs,
            action=action,
            reward=cfg.reward_scale * nxt.reward,
            discount=cfg.gamma * (1.0 - done * (1.0 - truncation)),
            next_obs=nxt.info["terminal_obs"],
        )
        buffer = replay.insert(state.buffer, transition)
        normalizer = (
            norm_lib.update(state.normalizer, across.gather(obs)) if cfg.normalize_obs else state.normalizer
        )

        ready = buffer.size >= jnp.maximum(cfg.learning_starts, 1)
        updated, losses = update_agent(state.agent, buffer, normalizer, key_update)
        agent_state = jax.tree.map(lambda new, old: jnp.where(ready, new, old), updated, state.agent)

        distance = state.episode_distance + nxt.metrics["reward/progress"]
        steps = state.episode_steps + 1
        ended = done > 0
        metrics = {
            "episodes": jnp.sum(ended),
            "episode_distance_sum": jnp.sum(jnp.where(ended, distance, 0.0)),
            "episode_steps_sum": jnp.sum(jnp.where(ended, steps, 0)),
            "reward": jnp.mean(nxt.reward),
            "updating": ready.astype(jnp.float32),
            "param_noise_std": noise_std,
            **{k: jnp.where(ready, v.mean(), 0.0) for k, v in losses.items()},
        }
        new = state.replace(
            agent=agent_state,
            buffer=buffer,
            normalizer=normalizer,
            env_state=nxt,
            ou=jnp.where(ended[:, None], cfg.ou_mu, ou),
            behaviour_params=behaviour,
            param_noise_std=noise_std,
            episode_distance=jnp.where(ended, 0.0, distance),
            episode_steps=jnp.where(ended, 0, steps),
            key=key,
            env_steps=state.env_steps + obs.shape[0] * across.num_devices,
        )
        return new, metrics

    return step


def make_epoch(
    cfg: OffPolicyConfig, env: Env, agent: Agent, obs_layout: str, steps_per_epoch: int, mesh=None
):
    """Jitted ``epoch(state) -> (state, metrics summed or averaged over the epoch and the
    devices)``, state donated. With ``mesh``: over ``init_stacked``'s state, ``agent`` built
    with ``axis_name=parallel.AXIS``."""
    sums = ("episodes", "episode_distance_sum", "episode_steps_sum")
    if mesh is None:
        step, across = make_step(cfg, env, agent, obs_layout), parallel.Collectives()
    else:
        across = parallel.Collectives(parallel.AXIS, mesh.size)
        step = make_step(parallel.per_device(cfg, mesh.size), env, agent, obs_layout, across)

    def epoch(state):
        state, metrics = jax.lax.scan(step, state, None, length=steps_per_epoch)
        return state, {
            k: across.sum(v.sum()) if k in sums else across.mean(v.mean()) for k, v in metrics.items()
        }

    if mesh is None:
        return jax.jit(epoch, donate_argnums=0)

    def per_device(stacked):  # this device's slice, [1, ...]
        state, metrics = epoch(jax.tree.map(lambda x: x[0], stacked))
        return jax.tree.map(lambda x: x[None], state), metrics

    spec = parallel.stacked_sharding(mesh).spec  # check_vma off: envs return constants (a bandit's done)
    return jax.jit(
        jax.shard_map(
            per_device,
            mesh=mesh,
            in_specs=spec,
            out_specs=(spec, jax.sharding.PartitionSpec()),
            check_vma=False,
        ),
        donate_argnums=0,
    )
