"""Brax ``Env`` wrappers of ``RunEnv``: the transformed57 observation, frame skipping and a
training-only reward shaping for survival.

    env = make_env(obs="transformed57", frame_skip=4, difficulty=2, max_obstacles=10)  # EnvConfig's fields

The wrappers are pure, jit- and vmap-able, and keep ``RunEnv``'s auto-reset: a step whose
episode ended returns the new episode's ``obs`` and the finished one's ``reward``, ``done`` and
``info["terminal_obs"]``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State, Wrapper

from l2r_jax.envs.mjx_env import RunEnv
from l2r_jax.envs.task import OBS_LAYOUTS, EnvConfig, check_frame_skip
from l2r_jax.envs.transform import transformed_observation


class TransformedObservation(Wrapper):
    """``obs`` and ``info["terminal_obs"]`` in the transformed57 layout (``l2r_jax.envs.transform``).

    Wraps an env with ``RunEnv``'s ``info`` (``course``, ``steps``, ``terminal_obs``); keeps the
    last raw observation in ``info["raw_obs"]`` for the finite-difference velocities, which
    are zero on an episode's first step (``info["steps"] == 0``).
    """

    @property
    def observation_size(self) -> int:
        return OBS_LAYOUTS["transformed57"]

    def _transform(self, obs, prev_obs, course):
        return transformed_observation(jnp, obs, prev_obs, course.obstacles, course.active, self.env.dt)

    def reset(self, rng: jax.Array, *args, **kwargs) -> State:
        """The wrapped env's reset (extra arguments, e.g. ``obstacles``, go to it)."""
        state = self.env.reset(rng, *args, **kwargs)
        obs = self._transform(state.obs, state.obs, state.info["course"])
        return state.replace(obs=obs, info={**state.info, "raw_obs": state.obs, "terminal_obs": obs})

    def step(self, state: State, action: jax.Array) -> State:
        prev = state.info["raw_obs"]
        inner = {k: v for k, v in state.info.items() if k != "raw_obs"}
        nxt = self.env.step(state.replace(obs=prev, info={**inner, "terminal_obs": prev}), action)
        raw = nxt.obs
        new_episode = nxt.info["steps"] == 0
        obs = self._transform(raw, jnp.where(new_episode, raw, prev), nxt.info["course"])
        terminal = self._transform(nxt.info["terminal_obs"], prev, state.info["course"])
        return nxt.replace(obs=obs, info={**nxt.info, "raw_obs": raw, "terminal_obs": terminal})


def _summed(state: State) -> dict:
    """The entries a skipped frame adds up: the reward and the ``reward*`` metrics."""
    return {"reward": state.reward, **{k: v for k, v in state.metrics.items() if k.startswith("reward")}}


class FrameSkip(Wrapper):
    """Each action repeated ``k`` control steps; ``dt`` is ``k`` times the wrapped env's.

    ``reward`` and the ``reward*`` metrics are summed, other metrics and ``info`` are the last
    sub-step's. Once a sub-step ends the episode the state is frozen: ``done`` is 1, ``obs`` the
    new episode's first and ``info["terminal_obs"]`` that sub-step's.
    """

    def __init__(self, env: Env, k: int):
        super().__init__(env)
        self.k = check_frame_skip(k, "frame_skip")

    @property
    def dt(self) -> float:
        return self.env.dt * self.k

    def reset(self, rng: jax.Array, *args, **kwargs) -> State:
        return self.env.reset(rng, *args, **kwargs)

    def step(self, state: State, action: jax.Array) -> State:
        def substep(carry, _):
            s, ended, sums = carry
            nxt = self.env.step(s, action)
            sums = jax.tree.map(lambda acc, x: acc + jnp.where(ended, 0, x), sums, _summed(nxt))
            s = jax.tree.map(lambda old, new: jnp.where(ended, old, new), s, nxt)
            return (s, ended | (nxt.done > 0), sums), None

        sums = jax.tree.map(jnp.zeros_like, _summed(state))
        init = (state, jnp.zeros_like(state.done, dtype=bool), sums)
        (s, _, sums), _ = jax.lax.scan(substep, init, None, length=self.k)
        return s.replace(reward=sums.pop("reward"), metrics={**s.metrics, **sums})


class SurvivalShaping(Wrapper):
    """``reward`` plus ``alive_bonus`` (m) for every step that does not end in a fall or in
    non-finite physics (a step-limit end counts as survived) and minus ``fall_penalty`` (m) for
    a step that does; the sum is kept as the metric ``reward/shaping``. Training only
    (``algo.alive_bonus``, ``algo.fall_penalty`` of PPO, DDPG and NAF): evaluation and the graded
    score use ``reward/progress``, which it leaves alone."""

    def __init__(self, env: Env, alive_bonus: float = 0.0, fall_penalty: float = 0.0):
        super().__init__(env)
        self.alive_bonus, self.fall_penalty = float(alive_bonus), float(fall_penalty)

    def reset(self, rng: jax.Array, *args, **kwargs) -> State:
        state = self.env.reset(rng, *args, **kwargs)
        return state.replace(metrics={**state.metrics, "reward/shaping": jnp.zeros_like(state.reward)})

    def step(self, state: State, action: jax.Array) -> State:
        inner = {k: v for k, v in state.metrics.items() if k != "reward/shaping"}  # the wrapped env's own
        nxt = self.env.step(state.replace(metrics=inner), action)
        fell = nxt.done * (1.0 - nxt.info["truncation"])
        shaping = self.alive_bonus * (1.0 - fell) - self.fall_penalty * fell
        return nxt.replace(reward=nxt.reward + shaping, metrics={**nxt.metrics, "reward/shaping": shaping})


@dataclasses.dataclass(frozen=True)
class SurvivalShapingSettings:
    """``SurvivalShaping``'s settings, shared by the PPO, DDPG and NAF configs (their
    ``algo.alive_bonus``, ``algo.fall_penalty``): m added to the training reward for each env step
    not ended by a fall, and subtracted once at a fall; 0, 0: the graded reward. Evaluation
    always measures distance."""

    alive_bonus: float = 0.0
    fall_penalty: float = 0.0


# their ranges (m), in the algorithms' RANGES (l2r_jax.checks.check_ranges)
SURVIVAL_SHAPING_RANGES = {"alive_bonus": "[0, 10]", "fall_penalty": "[0, 1000]"}


def survival_shaped(env: Env, alive_bonus: float = 0.0, fall_penalty: float = 0.0) -> Env:
    """``env`` as training sees it: ``SurvivalShaping(env, alive_bonus, fall_penalty)``, or ``env``
    itself when both are 0, so that unshaped runs keep their state (and checkpoints) as before."""
    return SurvivalShaping(env, alive_bonus, fall_penalty) if alive_bonus or fall_penalty else env


def make_env(
    config: EnvConfig | None = None, *, auto_reset: bool = True, muscle_strength_sd: float = 0.0, **settings
) -> Env:
    """The env an agent sees: ``RunEnv(config, auto_reset, muscle_strength_sd, **settings)`` with
    the ``config.obs`` layout, repeating each action ``config.frame_skip`` control steps;
    velocities of transformed57 span one control step."""
    config = dataclasses.replace(EnvConfig.of(config), **settings)
    env = RunEnv(config, auto_reset=auto_reset, muscle_strength_sd=muscle_strength_sd)
    if config.obs == "transformed57":
        env = TransformedObservation(env)
    return FrameSkip(env, config.frame_skip) if config.frame_skip > 1 else env
