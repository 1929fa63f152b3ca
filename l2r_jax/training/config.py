"""The settings of a training run (``TrainConfig``: ``train.py``'s keys) and what a run folder's
``config.json`` holds (``saved_config``)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, ClassVar

import jax

from l2r_jax.agents import ddpg, naf, ppo
from l2r_jax.checks import check_finite_floats, check_ranges
from l2r_jax.envs.task import (
    ENV_CONFIG_BEFORE,
    MUSCLE_STRENGTH_SD_MAX,
    EnvConfig,
    check_matmul_precision,
    check_muscle_strength_sd,
)
from l2r_jax.training.evaluate import EPISODE_STEPS

TRAIN_OBS = "transformed57"  # training's observation layout, unless env.obs says otherwise


@dataclasses.dataclass(frozen=True)
class DistributedSettings:
    """Several hosts, one process each (``jax.distributed.initialize``; docs/training.md, "Several GPUs and hosts")."""

    coordinator_address: str | None = None  # host:port of process 0, the same for every process
    num_processes: int = 1
    process_id: int = 0

    def __post_init__(self):
        if self.num_processes < 1 or not 0 <= self.process_id < self.num_processes:
            raise ValueError(
                f"distributed.process_id={self.process_id} must be in [0, distributed.num_processes="
                f"{self.num_processes})"
            )
        if self.num_processes > 1 and not self.coordinator_address:
            raise ValueError(
                "distributed.coordinator_address (host:port of process 0) is needed with "
                f"distributed.num_processes={self.num_processes}"
            )


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    # an algorithm's config
    algo: Any = dataclasses.field(default_factory=lambda: ddpg.PRESETS["ddpg_report"])
    # the env trained on (train.py's env.* keys); TRAIN_OBS observations unless told otherwise
    env: EnvConfig = dataclasses.field(default_factory=lambda: EnvConfig(obs=TRAIN_OBS))
    num_envs: int = 16
    total_steps: int = 20_000  # env steps of all envs
    steps_per_epoch: int = 25  # batched env steps per jitted call (DDPG, NAF; PPO's epochs are brax's)
    seed: int = 0
    run_dir: str | None = None  # default: runs/<algo>-<date>-<time>
    resume: str | None = None  # a run_dir to continue from its last checkpoint
    checkpoint_every: int = 100_000  # env steps
    eval_every: int = 100_000  # env steps
    eval_at: tuple[int, ...] = ()  # env steps at which to evaluate as well (e.g. the report's budgets)
    eval_envs: int = 16
    eval_seed: int = 12345
    eval_episode_steps: tuple[int, ...] = EPISODE_STEPS  # control steps per evaluation episode
    # sd of N(0, sd^2) noise on the evaluation's excitations (l2r_jax.training.evaluate.make_episodes): at
    # difficulty 0 the episodes of a deterministic policy are copies, with noise they are samples
    eval_action_noise: float = 0.0
    # training envs only (evaluations and exported policies run the graded env): sd of the per-episode,
    # per-muscle multipliers of max isometric force (RunEnv's muscle_strength_sd); opensim physics
    muscle_strength_sd: float = 0.0
    max_minutes: float | None = None  # also stop (checkpoint, export) after this much training wall time
    num_devices: int = 0  # devices to train on, data-parallel (l2r_jax.agents.parallel); 0: every visible one
    distributed: DistributedSettings = dataclasses.field(default_factory=DistributedSettings)
    progress: bool = True  # progress bar on stderr
    # Matrix products of the networks (and of all but the physics, env.physics_precision):
    # "float32", or "default": JAX's (TF32 on recent GPUs, its documentation says; float32 on CPU).
    network_precision: str = "float32"

    # each numeric setting's range (checks.check_ranges): env steps, counts, seeds, minutes
    RANGES: ClassVar[dict[str, str]] = {
        "num_envs": "[1, inf)",
        "total_steps": "[1, inf)",
        "steps_per_epoch": "[1, inf)",
        "seed": "[0, 4294967295]",  # a uint32, as jax.random.PRNGKey takes it
        "checkpoint_every": "[1, inf)",
        "eval_every": "[1, inf)",
        "eval_at": "[1, inf)",
        "eval_envs": "[1, inf)",
        "eval_seed": "[0, 4294967295]",
        "eval_episode_steps": "[1, 100000]",  # control steps (10 ms): up to 1000 s
        "eval_action_noise": "[0, 1]",  # excitations are in [0, 1]
        "muscle_strength_sd": f"[0, {MUSCLE_STRENGTH_SD_MAX}]",
        "max_minutes": "[0, inf)",  # or None: no limit
        "num_devices": "[0, inf)",  # 0: every visible one
    }

    def __post_init__(self):
        check_matmul_precision("network_precision", self.network_precision)
        check_finite_floats(self)
        check_ranges(self, self.RANGES)
        check_muscle_strength_sd(self.muscle_strength_sd, self.env.physics)
        if not self.eval_episode_steps:
            raise ValueError("eval_episode_steps must hold at least one episode length (control steps)")
        if self.distributed.num_processes > 1:
            if self.run_dir is None and self.resume is None:
                raise ValueError(
                    "run_dir must be given (the same shared folder) when training across processes"
                )
            if isinstance(self.algo, ppo.PPOConfig):
                raise ValueError(
                    "algo=ppo across processes is not supported: brax 0.14.2 calls back (logging, "
                    "checkpoints) on process 0 only; use one host (all its GPUs)"
                )
        if isinstance(self.algo, ppo.PPOConfig):
            self.algo.check_num_envs(self.num_envs)
        if self.resume is not None and self.run_dir is not None and Path(self.run_dir) != Path(self.resume):
            raise ValueError(
                f"resume={self.resume} continues that run in place; run_dir={self.run_dir} differs"
            )

    def devices(self) -> int:
        """The number of devices the run uses (``num_devices``, or all visible ones)."""
        return self.num_devices or jax.device_count()

    @property
    def steps_per_call(self) -> int:
        """Env steps of all envs per jitted epoch."""
        return self.num_envs * self.steps_per_epoch


ALGORITHMS = {
    "ddpg": (ddpg.DDPGConfig, ddpg.DDPG),
    "naf": (naf.NAFConfig, naf.NAF),
    "ppo": (ppo.PPOConfig, None),
}


def algorithm_name(algo_cfg) -> str:
    for name, kind in ALGORITHMS.items():
        if type(algo_cfg) is kind[0]:
            return name
    raise ValueError(f"no algorithm for a config of type {type(algo_cfg).__name__}")


def jsonable(x):
    if dataclasses.is_dataclass(x):
        return {f.name: jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, (tuple, list)):
        return [jsonable(v) for v in x]
    return x


# DDPG and NAF settings added after runs were made, at the values those runs trained with.
OFFPOLICY_ADDED = {"alive_bonus": 0.0, "fall_penalty": 0.0, "ou_sigma_spread": False}
# PPO settings added after runs were made, likewise.
PPO_ADDED = {"learning_rate_schedule": "none", "desired_kl": 0.01, "policy_min_std": 0.001}


class RunDirError(ValueError):
    """A run directory that cannot be used as asked (exists, holds nothing to resume, is damaged)."""


def saved_config(run_dir: str | Path) -> dict[str, Any]:
    """``run_dir/config.json``, with the values that runs from before a setting trained with:
    one device, JAX's default matmul precision for the networks, noise-free evaluations, the env
    settings of ``EnvConfig.from_saved`` (MuJoCo's own physics at JAX's precision, ...), and for
    DDPG and NAF (an ``algo`` with ``ou_sigma``) ``OFFPOLICY_ADDED``, for PPO (one with
    ``clipping_epsilon``) ``PPO_ADDED``. RunDirError naming the file
    when it is missing or not a JSON object."""
    path = Path(run_dir) / "config.json"
    try:
        recorded = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunDirError(f"{path} is missing: {run_dir} is not a run folder") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RunDirError(f"{path} is not valid JSON ({e}); the file is damaged or truncated") from None
    if not isinstance(recorded, dict):
        raise RunDirError(f"{path} holds no settings object")
    saved = {
        "devices": 1,
        "network_precision": "default",
        "eval_action_noise": 0.0,
        "muscle_strength_sd": 0.0,
        **recorded,
    }
    saved["env"] = {**ENV_CONFIG_BEFORE, **saved.get("env", {})}
    EnvConfig.from_saved({"obs": TRAIN_OBS, **saved["env"]})  # ValueError on an unknown or bad setting
    if "ou_sigma" in saved.get("algo", {}):
        saved["algo"] = {**OFFPOLICY_ADDED, **saved["algo"]}
    if "clipping_epsilon" in saved.get("algo", {}):
        saved["algo"] = {**PPO_ADDED, **saved["algo"]}
    return saved
