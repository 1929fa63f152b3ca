"""Deterministic evaluation on separate envs: distance and steps survived in fixed-length episodes."""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env

EPISODE_STEPS = (500, 1000)  # control steps (10 ms); the report's test episodes had 500


def eval_metric_names(episode_steps: tuple[int, ...] = EPISODE_STEPS) -> list[str]:
    """The metrics ``evaluate`` returns (see ``make_evaluate``)."""
    return [f"eval/{kind}_{t}" for t in episode_steps for kind in ("distance_m", "steps")]


def make_evaluate(env: Env, act: Callable[[Any, jax.Array], jax.Array], num_envs: int, seed: int,
                  frame_skip: int = 1, episode_steps: tuple[int, ...] = EPISODE_STEPS):
    """Jitted ``evaluate(params) -> metrics``: ``num_envs`` episodes from the same courses every
    call (drawn from ``seed``), ``act(params, raw_obs)`` deterministic, ``env`` without auto-reset.

    Metrics per T in ``episode_steps``: ``eval/distance_m_T`` (mean pelvis progress, m, until the
    fall or T control steps) and ``eval/steps_T`` (mean control steps survived, at most T). With
    frame skip k an episode of T control steps is floor(T / k) agent steps.
    """
    if env.config.auto_reset:  # brax wrappers pass attributes through to RunEnv
        raise ValueError("evaluation needs an env with auto_reset=False")
    horizons = {t: max(1, t // frame_skip) for t in episode_steps}
    length = max(horizons.values())
    reset, step = jax.vmap(env.reset), jax.vmap(env.step)

    def evaluate(params):
        state = reset(jax.random.split(jax.random.PRNGKey(seed), num_envs))

        def body(carry, _):
            state, alive, distance, steps = carry
            nxt = step(state, act(params, state.obs))
            distance = distance + jnp.where(alive, nxt.metrics["reward/progress"], 0.0)
            steps = steps + jnp.where(alive, frame_skip, 0)
            alive = alive & (nxt.done == 0)
            return (nxt, alive, distance, steps), (distance, steps)

        init = (state, jnp.ones(num_envs, bool), jnp.zeros(num_envs), jnp.zeros(num_envs, jnp.int32))
        _, (distance, steps) = jax.lax.scan(body, init, None, length=length)
        out = {}
        for t, h in horizons.items():
            out[f"eval/distance_m_{t}"] = distance[h - 1].mean()
            out[f"eval/steps_{t}"] = jnp.minimum(steps[h - 1], t).astype(jnp.float32).mean()
        return out

    return jax.jit(evaluate)
