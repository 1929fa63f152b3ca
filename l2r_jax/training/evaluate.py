"""Evaluation on separate envs: distance and steps survived in fixed-length episodes of a deterministic
policy, optionally with noise on its excitations."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from brax.envs.base import Env

EPISODE_STEPS = (500, 1000)  # control steps (10 ms); the report's test episodes had 500


def eval_metric_names(episode_steps: tuple[int, ...] = EPISODE_STEPS) -> list[str]:
    """The metrics ``evaluate`` returns (see ``make_evaluate``)."""
    return [f"eval/{kind}_{t}" for t in episode_steps for kind in ("distance_m", "steps")]


def make_episodes(
    env: Env,
    act: Callable[[Any, jax.Array], jax.Array],
    num_envs: int,
    seed: int,
    frame_skip: int = 1,
    episode_steps: tuple[int, ...] = EPISODE_STEPS,
    action_noise: float = 0.0,
):
    """Jitted ``episodes(params) -> {T: (distance_m [num_envs], steps [num_envs])}``: ``num_envs``
    episodes from the same courses every call (drawn from ``seed``), ``act(params, raw_obs)``
    deterministic, ``env`` without auto-reset. Per T in ``episode_steps``: each episode's pelvis
    progress (m) and control steps survived until the fall or T control steps (at most T). With
    frame skip k an episode of T control steps is floor(T / k) agent steps.

    ``action_noise`` > 0 adds N(0, action_noise^2) to every excitation at every agent step,
    before the env clips it to [0, 1], drawn from ``seed`` (the same every call): at difficulty 0,
    where every episode starts from the same state, the episodes then differ.
    """
    if env.auto_reset:  # brax wrappers pass attributes through to RunEnv
        raise ValueError("evaluation needs an env with auto_reset=False")
    if not action_noise >= 0:
        raise ValueError(f"action_noise must be >= 0, got {action_noise!r}")
    horizons = {t: max(1, t // frame_skip) for t in episode_steps}
    length = max(horizons.values())
    reset, step = jax.vmap(env.reset), jax.vmap(env.step)

    def episodes(params):
        key = jax.random.PRNGKey(seed)
        state = reset(jax.random.split(key, num_envs))

        def body(carry, noise_key):
            state, alive, distance, steps = carry
            action = act(params, state.obs)
            if action_noise:
                action = action + action_noise * jax.random.normal(noise_key, action.shape)
            nxt = step(state, action)
            distance = distance + jnp.where(alive, nxt.metrics["reward/progress"], 0.0)
            steps = steps + jnp.where(alive, frame_skip, 0)
            alive = alive & (nxt.done == 0)
            return (nxt, alive, distance, steps), (distance, steps)

        init = (state, jnp.ones(num_envs, bool), jnp.zeros(num_envs), jnp.zeros(num_envs, jnp.int32))
        noise_keys = jax.random.split(jax.random.fold_in(key, 1), length) if action_noise else None
        _, (distance, steps) = jax.lax.scan(body, init, noise_keys, length=length)
        return {t: (distance[h - 1], jnp.minimum(steps[h - 1], t)) for t, h in horizons.items()}

    return jax.jit(episodes)


def make_evaluate(
    env: Env,
    act: Callable[[Any, jax.Array], jax.Array],
    num_envs: int,
    seed: int,
    frame_skip: int = 1,
    episode_steps: tuple[int, ...] = EPISODE_STEPS,
    action_noise: float = 0.0,
):
    """Jitted ``evaluate(params) -> metrics``: the means over ``make_episodes``' episodes.

    Metrics per T in ``episode_steps``: ``eval/distance_m_T`` (mean pelvis progress, m, until the
    fall or T control steps) and ``eval/steps_T`` (mean control steps survived, at most T).
    """
    episodes = make_episodes(env, act, num_envs, seed, frame_skip, episode_steps, action_noise)

    def evaluate(params):
        out = {}
        for t, (distance, steps) in episodes(params).items():
            out[f"eval/distance_m_{t}"] = distance.mean()
            out[f"eval/steps_{t}"] = steps.astype(jnp.float32).mean()
        return out

    return jax.jit(evaluate)
