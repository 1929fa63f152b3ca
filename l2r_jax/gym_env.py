"""A Gymnasium ``Env`` over the CPU simulation (``CpuRunEnv``: plain C MuJoCo, no JAX).

    import gymnasium as gym
    import l2r_jax.gym_env  # registers "L2R-v0"; or gym.make("l2r_jax.gym_env:L2R-v0", ...)

    env = gym.make("L2R-v0", difficulty=2, max_obstacles=10, obs_layout="transformed57")
    obs, info = env.reset(seed=3)          # the graded course of seed 3 (obstacles_2017)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Observations are float32 in the ``obs_layout`` ("raw41", the graded observation, or
"transformed57", ``l2r_jax.envs.transform``); actions are the 18 muscle excitations in [0, 1].
Each action is held ``frame_skip`` control steps of 10 ms (rewards summed). ``terminated``: the
pelvis fell below 0.65 m (or the simulation went non-finite); ``truncated``: ``max_episode_steps``
control steps (the graded 1000) were reached. ``reset()`` without a seed draws the course seed from
the env's ``np_random``. ``physics``: "opensim" (the default) or "mujoco" (``EnvConfig.physics``).
``render_mode="rgb_array"`` renders offscreen (``l2r_jax.render``). ``step()`` after an episode
ended (terminated or truncated) raises RuntimeError until ``reset()``.
Note that ``gym.make(..., max_episode_steps=N)`` adds Gymnasium's ``TimeLimit`` of N agent steps
instead of setting the env's own limit; pass ``episode_steps=N`` (control steps) for that.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from l2r_jax import render as _render  # first: picks a headless GL backend before mujoco loads
from l2r_jax.envs.cpu_env import CpuRunEnv
from l2r_jax.envs.task import CONTROL_DT, OBS_LAYOUTS, EnvConfig
from l2r_jax.names import MUSCLE_NAMES
from l2r_jax.run import policy_observation

ENV_ID = "L2R-v0"


GYM_KEYWORDS = {"obs": "obs_layout", "max_episode_steps": "episode_steps"}  # EnvConfig field -> keyword here


class L2REnv(gym.Env):
    """``L2REnv(difficulty=0, max_obstacles=3, quirks_2017=True, obs_layout="raw41", frame_skip=1,
    episode_steps=1000, physics="opensim", render_mode=None, width=640, height=360)``: the
    ``EnvConfig`` of those settings (``obs_layout`` is its ``obs``, ``episode_steps`` its
    ``max_episode_steps``), which checks them."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / CONTROL_DT)}

    def __init__(
        self,
        difficulty: int = 0,
        max_obstacles: int = 3,
        quirks_2017: bool = True,
        obs_layout: str = "raw41",
        frame_skip: int = 1,
        episode_steps: int = 1000,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 360,
        physics: str = "opensim",
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        try:
            config = EnvConfig(
                difficulty=difficulty,
                max_obstacles=max_obstacles,
                quirks_2017=quirks_2017,
                obs=obs_layout,
                frame_skip=frame_skip,
                max_episode_steps=episode_steps,
                physics=physics,
            )
        except ValueError as e:  # name the keyword given here: "env.obs ..." -> "obs_layout: env.obs ..."
            field = str(e).split()[0].removeprefix("env.")
            raise ValueError(f"{GYM_KEYWORDS.get(field, field)}: {e}") from None
        self.sim = CpuRunEnv(config)
        self.obs_layout, self.frame_skip, self.render_mode = config.obs, config.frame_skip, render_mode
        self.width, self.height = width, height
        self.metadata = {**self.metadata, "render_fps": 1 / (CONTROL_DT * frame_skip)}
        self.observation_space = spaces.Box(-np.inf, np.inf, (OBS_LAYOUTS[config.obs],), np.float32)
        self.action_space = spaces.Box(0.0, 1.0, (len(MUSCLE_NAMES),), np.float32)
        self._raw = self._prev = None
        self._ended = False  # the episode terminated or was truncated: step() needs a reset() first
        self._renderer = None

    def _observation(self) -> np.ndarray:
        return policy_observation(self.obs_layout, self._raw, self._prev, self.sim).astype(np.float32)

    def _info(self, **extra) -> dict[str, Any]:
        return {
            "course_seed": self._course_seed,
            "steps": self.sim.steps,
            "pelvis_x": float(self._raw[1]),
            **extra,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """The graded course of ``seed`` (``obstacles_2017``), or of a seed drawn from ``np_random``;
        ``options={"obstacles": (k, 3), "strength": (2,)}`` gives a course instead."""
        super().reset(seed=seed)
        options = options or {}
        self._course_seed = int(self.np_random.integers(2**31)) if seed is None else int(seed)
        if "obstacles" in options or "strength" in options:
            obstacles = options.get("obstacles", np.zeros((0, 3)))
            self._raw = self.sim.reset(obstacles=obstacles, strength=options.get("strength"))
            self._course_seed = None
        else:
            self._raw = self.sim.reset(seed=self._course_seed)
        self._prev, self._ended = self._raw, False
        return self._observation(), self._info()

    def step(self, action):
        if self._raw is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() before step()")
        total, info = 0.0, {}
        for _ in range(self.frame_skip):
            raw, reward, done, info = self.sim.step(action)
            self._prev, self._raw = self._raw, raw
            total += reward
            if done:
                break
        terminated = info["fell"] or info["nonfinite_sim"]
        truncated = info["truncation"]
        self._ended = bool(terminated or truncated)
        extra = {
            "fell": info["fell"],
            "nonfinite_sim": info["nonfinite_sim"],
            "nonfinite_actions": info["nonfinite_actions"],
        }
        return self._observation(), float(total), bool(terminated), truncated, self._info(**extra)

    def render(self):
        if self.render_mode is None:
            gym.logger.warn(
                "render() called without a render_mode; make the env with render_mode='rgb_array'"
            )
            return None
        if self._renderer is None:
            self._renderer = _render.FrameRenderer(self.sim.model, self.width, self.height)
        return self._renderer(self.sim.data)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="l2r_jax.gym_env:L2REnv")
