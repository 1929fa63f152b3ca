"""PPO (Schulman et al. 2017) on ``RunEnv`` through Brax's ``brax.training.agents.ppo.train``.

Brax runs the whole loop (batched rollouts, GAE, clipped-surrogate minibatch SGD, running
observation statistics); this module maps our settings onto its arguments, wraps our env the
way it needs, and exports the trained policy in ``l2r_jax.policy``'s format.

The env brax sees (``wrap_for_brax``): ``VmapWrapper(EpisodeStats(UnitActions(env)))``, passed
as ``wrap_env_fn`` in place of brax's ``envs.training.wrap``. Brax's own ``EpisodeWrapper`` and
``AutoResetWrapper`` are left out on purpose: ``RunEnv`` already ends episodes (fall, step limit,
non-finite physics), sets ``info["truncation"]`` for the step limit and auto-resets inside
``step`` onto a *fresh* course; brax's pair would overwrite ``info["steps"]`` and
``info["truncation"]``, reset every episode to the first episode's ``pipeline_state`` (the first
course's obstacles) and break ``RunEnv.step``'s ``info`` structure. So brax's PPO reads our
``info["truncation"]`` (a step-limit end: no bootstrap through it, the step masked out of GAE, as
brax does) and our ``done`` (falls and non-finite physics are terminations). ``UnitActions``
maps brax's tanh-squashed actions in [-1, 1] to excitations (a + 1) / 2 in [0, 1];
``EpisodeStats`` keeps the ``info["episode_metrics"]`` / ``info["episode_done"]`` brax's unroll
collects, so that its training-metrics logger sees finished episodes.

Steps count env (agent) steps of all envs, as ``l2r_jax.training.loop`` does; with frame skip one
is ``frame_skip`` control steps. Brax's ``action_repeat`` stays 1 (frame skip is the env's).

Presets: ``PRESETS["ppo_report"]`` is the report's (2 x 64 policy and value nets, gamma 0.99,
lambda 0.95, batch 64), the rest from the PPO paper's MuJoCo settings, which those match: tanh,
minibatches of 64 transitions, 2048 transitions per update, 10 epochs, Adam 3e-4, clip 0.2;
``PRESETS["ppo"]`` is for thousands of envs (MuJoCo
Playground's locomotion PPO, with a normalizer warm-up and an alive bonus: ``PRESETS``). See
``PPOConfig`` for how "batch" maps onto brax.

Training-only additions to brax's PPO, both off in ``ppo_report``: ``normalizer_warmup``
(``warmup_params``: the observation statistics fitted before the first update) and
``alive_bonus`` / ``fall_penalty`` (``l2r_jax.envs.wrappers.SurvivalShaping`` on the training env).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper

from l2r_jax.agents.networks import ACTIVATIONS
from l2r_jax.checks import check_finite_floats, check_layer_sizes, check_ranges
from l2r_jax.compat import install_jax_shims_for_brax
from l2r_jax.envs.wrappers import SURVIVAL_SHAPING_RANGES, SurvivalShapingSettings, survival_shaped

_STATS = ("episode_metrics", "episode_done")
# brax's loss metrics, logged as train/<name>: the losses, the KL of each update's policy from the
# one that collected its data, the mean and the smallest std of the policy's (pre-tanh) Gaussian,
# Adam's learning rate (learning_rate_schedule's)
LOSSES = (
    "policy_loss",
    "v_loss",
    "entropy_loss",
    "total_loss",
    "kl_mean",
    "policy_dist_mean_std",
    "policy_dist_min_std",
    "learning_rate",
)

# PPOConfig.learning_rate_schedule's values: brax's NONE and ADAPTIVE_KL
LEARNING_RATE_SCHEDULES = ("none", "adaptive_kl")


@dataclasses.dataclass(frozen=True)
class PPOConfig(SurvivalShapingSettings):
    """PPO hyperparameters, named after brax's ``ppo.train`` arguments where they have one.

    One update ("training step" in brax) collects ``batch_size * num_minibatches`` sequences of
    ``unroll_length`` steps (``unroll_length * batch_size * num_minibatches`` transitions; each
    env contributes ``batch_size * num_minibatches / num_envs`` consecutive sequences), then runs
    ``num_updates_per_batch`` epochs over it of ``num_minibatches`` SGD steps, each on a minibatch
    of ``batch_size`` sequences = ``batch_size * unroll_length`` transitions. GAE is computed
    within each sequence, bootstrapped from the value of its last next-observation.
    """

    policy_hidden: tuple[int, ...] = (64, 64)
    value_hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"  # of both networks: swish (brax's default), relu or tanh
    gamma: float = 0.99  # brax discounting, per (frame-skipped) env step
    gae_lambda: float = 0.95
    learning_rate: float = 3e-4  # Adam (the starting rate under learning_rate_schedule="adaptive_kl")
    # brax's learning_rate_schedule: "none" (learning_rate throughout) or "adaptive_kl": before each
    # SGD step the rate is divided by 1.5 where the minibatch's mean KL from the policy that collected
    # it exceeds 2 * desired_kl and multiplied by 1.5 where it is below desired_kl / 2, within
    # [1e-5, 1e-2]; the observation normalizer then updates after an update's SGD, not before it
    learning_rate_schedule: str = "none"
    desired_kl: float = 0.01  # nats per transition (the 18 actions' Gaussians summed); "adaptive_kl" only
    # floor of the policy's std before its tanh (brax's NormalTanhDistribution min_std; softplus + this)
    policy_min_std: float = 0.001
    entropy_cost: float = 0.0
    clipping_epsilon: float = 0.2
    unroll_length: int = 16  # steps per sequence
    batch_size: int = 4  # sequences per minibatch (brax's batch_size)
    num_minibatches: int = 32  # minibatches (SGD steps) per epoch over the update's data
    num_updates_per_batch: int = 10  # epochs over each update's data
    normalize_obs: bool = True  # brax's running mean/std of observations (Welford)
    # steps per env of the initial policy whose observations fit the normalizer before the first
    # update (fresh runs only; counted as env steps); 0: brax's start, whose first update switches
    # from raw observations to the statistics of its first unroll (train_ppo)
    normalizer_warmup: int = 0
    reward_scale: float = 1.0  # brax reward_scaling: rewards (m) are multiplied by this in the loss
    max_grad_norm: float = 0.0  # global gradient-norm clipping; 0: none
    vf_loss_coefficient: float = 0.5
    normalize_advantage: bool = True

    # each numeric setting's range (checks.check_ranges)
    RANGES: ClassVar[dict[str, str]] = {
        **SURVIVAL_SHAPING_RANGES,
        "gamma": "(0, 1]",
        "gae_lambda": "[0, 1]",
        "learning_rate": "(0, 1]",
        "desired_kl": "(0, 100]",
        "policy_min_std": "(0, 10]",
        "entropy_cost": "[0, 10]",
        "clipping_epsilon": "(0, 10]",
        "unroll_length": "[1, inf)",
        "batch_size": "[1, inf)",
        "num_minibatches": "[1, inf)",
        "num_updates_per_batch": "[1, inf)",
        "normalizer_warmup": "[0, inf)",
        "reward_scale": "(0, 1e6]",
        "max_grad_norm": "[0, inf)",  # 0: no clipping
        "vf_loss_coefficient": "[0, 1e3]",
    }

    def __post_init__(self):
        check_finite_floats(self, "algo.")
        check_layer_sizes(self, ("policy_hidden", "value_hidden"), "algo.")
        for name in ("policy_hidden", "value_hidden"):  # Hydra/OmegaConf hands lists: configs compare equal
            object.__setattr__(self, name, tuple(getattr(self, name)))
        if self.activation not in ACTIVATIONS:  # those a policy file can run; brax's default is swish
            raise ValueError(f"algo.activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        check_ranges(self, self.RANGES, "algo.")
        if self.learning_rate_schedule not in LEARNING_RATE_SCHEDULES:
            raise ValueError(
                f"algo.learning_rate_schedule must be one of {LEARNING_RATE_SCHEDULES}, "
                f"got {self.learning_rate_schedule!r}"
            )
        if self.normalizer_warmup and not self.normalize_obs:
            raise ValueError(
                f"algo.normalizer_warmup must be 0 without algo.normalize_obs, got {self.normalizer_warmup}"
            )

    def check_num_envs(self, num_envs: int):
        """Raise ValueError unless ``num_envs`` divides ``sequences_per_update`` (each env unrolls an equal share)."""
        if self.sequences_per_update % num_envs:
            raise ValueError(
                f"num_envs={num_envs} must divide algo.batch_size * algo.num_minibatches = "
                f"{self.batch_size} * {self.num_minibatches} = {self.sequences_per_update} "
                "(sequences per update; each env unrolls an equal share)"
            )

    def warmup_steps(self, num_envs: int, restoring: bool = False) -> int:
        """Env steps of the normalizer warm-up: ``normalizer_warmup * num_envs``, none when restoring."""
        return 0 if restoring else self.normalizer_warmup * num_envs

    def planned_steps(self, total_steps: int, num_epochs: int, warmup: int = 0) -> int:
        """Env steps ``train_ppo`` runs for ``total_steps`` in ``num_epochs`` epochs of whole
        updates after ``warmup`` steps of normalizer warm-up (``warmup_steps``), those included."""
        updates = math.ceil(max(total_steps - warmup, 1) / (num_epochs * self.steps_per_update))
        return warmup + num_epochs * updates * self.steps_per_update

    @property
    def sequences_per_update(self) -> int:
        """``batch_size * num_minibatches``: num_envs must divide it."""
        return self.batch_size * self.num_minibatches

    @property
    def steps_per_update(self) -> int:
        """Env steps of all envs per update (brax's ``env_step_per_training_step``)."""
        return self.unroll_length * self.sequences_per_update


PRESETS = {
    # The report's: 2 x 64 nets, gamma 0.99, lambda 0.95, batch 64. The rest as the PPO paper's
    # MuJoCo runs (which these are): tanh, Adam 3e-4, clip 0.2, no entropy bonus, 10 epochs over
    # 2048 transitions per update. "Batch 64" is the paper's minibatch of 64 transitions: brax's
    # minibatch is batch_size sequences of unroll_length, so 4 x 16; 32 of them = 2048.
    "ppo_report": PPOConfig(),
    # Thousands of envs (e.g. 4096; num_envs must divide 256 * 16 = 4096 sequences per update:
    # for 16,384 envs add algo.batch_size=1024): MuJoCo Playground's locomotion PPO (unroll 20,
    # 4 epochs, Adam 3e-4, grad clip 1, obs normalization, 4 x 128 policy, 5 x 256 value, swish)
    # with gamma 0.99 (0.97 there: 10 ms steps want a longer horizon) and reward scale 10
    # (per-step progress is ~1 cm), as our DDPG; then, from CPU runs (docs/training.md): a
    # normalizer warm-up of 100 steps per env (without it the first updates' KL reached 744 and
    # the value loss 1e6), an alive bonus of 0.02 m per step (without it PPO learns to dive:
    # +0.2 m in 60 steps) and no entropy bonus (1e-2 there). Updates of 81,920 env steps (16
    # minibatches of 256 sequences): Playground's 512 x 32 (327,680) did not learn in 10.9M env
    # steps (32 updates) at 4,096 envs on an H200; at 81,920, alone on one H100, it passed 10 m in
    # 1000-step test episodes after 301 s of training (26.8 m at 24.5M env steps, 46.3 m at 52.6M;
    # seed 0; benchmarks/results/2026-12-23_h100_ppo_preset). With algo.batch_size=64 algo.num_minibatches=4
    # (updates of 5,120 env steps) at 256 envs it passed 10 m in 1000-step test episodes after
    # 261-549 s of training on one H100 (seeds 0-3; docs/training.md, Results).
    "ppo": PPOConfig(
        policy_hidden=(128, 128, 128, 128),
        value_hidden=(256, 256, 256, 256, 256),
        activation="swish",
        gamma=0.99,
        gae_lambda=0.95,
        learning_rate=3e-4,
        entropy_cost=0.0,
        clipping_epsilon=0.2,
        unroll_length=20,
        batch_size=256,
        num_minibatches=16,
        num_updates_per_batch=4,
        normalize_obs=True,
        normalizer_warmup=100,
        reward_scale=10.0,
        alive_bonus=0.02,
        max_grad_norm=1.0,
    ),
}


# -- the env brax trains on -------------------------------------------------------------------


class UnitActions(Wrapper):
    """Actions in [-1, 1] (brax's tanh-squashed policy) mapped to excitations (a + 1) / 2 in [0, 1]."""

    def step(self, state: State, action: jax.Array) -> State:
        return self.env.step(state, (action + 1.0) / 2.0)


class EpisodeStats(Wrapper):
    """The ``info["episode_metrics"]`` (sums over the episode so far: ``sum_reward``, ``length``
    in agent steps, ``distance`` in m) and ``info["episode_done"]`` brax's PPO unroll collects;
    the wrapped env never sees them (``RunEnv.step`` rebuilds ``info`` on auto-reset)."""

    def reset(self, rng: jax.Array, *args, **kwargs) -> State:
        state = self.env.reset(rng, *args, **kwargs)
        zero = jnp.zeros_like(state.reward)
        stats = {"sum_reward": zero, "length": zero, "distance": zero}
        return state.replace(info={**state.info, "episode_metrics": stats, "episode_done": zero})

    def step(self, state: State, action: jax.Array) -> State:
        inner = {k: v for k, v in state.info.items() if k not in _STATS}
        nxt = self.env.step(state.replace(info=inner), action)
        keep = 1.0 - state.info["episode_done"]  # a new episode started after a done step
        prev = state.info["episode_metrics"]
        stats = {
            "sum_reward": prev["sum_reward"] * keep + nxt.reward,
            "length": prev["length"] * keep + 1.0,
            "distance": prev["distance"] * keep + nxt.metrics["reward/progress"],
        }
        return nxt.replace(info={**nxt.info, "episode_metrics": stats, "episode_done": nxt.done})


def wrap_for_brax(
    env: Env, episode_length: int | None = None, action_repeat: int = 1, randomization_fn=None
) -> Env:
    """``ppo.train``'s ``wrap_env_fn``: batched, unit actions, episode stats (module docstring)."""
    from brax.envs.wrappers.training import VmapWrapper

    del episode_length  # RunEnv's max_episode_steps ends episodes
    if action_repeat != 1 or randomization_fn is not None:
        raise ValueError("action_repeat and randomization_fn are not supported (frame skip is the env's)")
    return VmapWrapper(EpisodeStats(UnitActions(env)))


# -- networks ----------------------------------------------------------------------------------


def network_factory(cfg: PPOConfig) -> Callable:
    """Brax's ``make_ppo_networks`` with ``cfg``'s sizes and activation, and a tanh-normal policy
    whose std (before the tanh) is at least ``cfg.policy_min_std``."""
    from brax.training import distribution
    from brax.training.agents.ppo import networks as ppo_networks

    def make(observation_size, action_size: int, **kwargs):
        nets = ppo_networks.make_ppo_networks(
            observation_size,
            action_size,
            policy_hidden_layer_sizes=tuple(cfg.policy_hidden),
            value_hidden_layer_sizes=tuple(cfg.value_hidden),
            activation=ACTIVATIONS[cfg.activation],
            **kwargs,
        )
        return nets.replace(
            parametric_action_distribution=distribution.NormalTanhDistribution(
                event_size=action_size, min_std=cfg.policy_min_std
            )
        )

    return make


def init_params(cfg: PPOConfig, obs_size: int, action_size: int = 18, key: jax.Array | None = None) -> tuple:
    """(normalizer, policy, value) as brax's ``ppo.train`` initializes them: the structure of
    ``train_ppo``'s params (``jax.eval_shape`` of this is a checkpoint's template)."""
    from brax.training.acme import running_statistics

    key = jax.random.PRNGKey(0) if key is None else key
    nets = network_factory(cfg)(obs_size, action_size)
    return (
        running_statistics.init_state(jnp.zeros(obs_size, jnp.float32)),
        nets.policy_network.init(key),
        nets.value_network.init(key),
    )


def make_inference(cfg: PPOConfig, obs_size: int, action_size: int = 18):
    """Brax's ``make_policy(params, deterministic=False)`` for ``cfg``'s networks: params are
    (normalizer, policy[, value]); the policy maps (obs, key) to (actions in [-1, 1], extras)."""
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    normalize = running_statistics.normalize if cfg.normalize_obs else (lambda x, y: x)
    nets = network_factory(cfg)(obs_size, action_size, preprocess_observations_fn=normalize)
    return ppo_networks.make_inference_fn(nets)


def make_act(cfg: PPOConfig, obs_size: int, action_size: int = 18):
    """``act(params, obs)``: the deterministic action in [0, 1], (tanh(loc) + 1) / 2, for
    ``l2r_jax.training.evaluate.make_evaluate``; params are (normalizer, policy[, value])."""
    make_policy = make_inference(cfg, obs_size, action_size)

    def act(params, obs):
        actions, _ = make_policy(tuple(params), deterministic=True)(obs, jax.random.PRNGKey(0))
        return (actions + 1.0) / 2.0

    return act


def warmup_params(env: Env, cfg: PPOConfig, num_envs: int, key: jax.Array) -> tuple:
    """(normalizer, policy, value): fresh networks (``init_params`` from ``key``) and brax's
    normalizer fitted to the observations of ``cfg.normalizer_warmup`` steps of ``num_envs``
    envs (auto-reset) run by their initial stochastic policy on raw observations, as brax's
    first unroll runs it. Without this, brax's first update normalizes with the statistics of
    its first unroll alone, envs a few steps from the same start, and observations of later
    steps come out tens of standard deviations large."""
    from brax.training.acme import running_statistics

    key_init, key_reset, key_act = jax.random.split(key, 3)
    normalizer, policy_params, value_params = init_params(
        cfg, env.observation_size, env.action_size, key_init
    )
    policy = make_inference(cfg, env.observation_size, env.action_size)
    reset, step = jax.vmap(env.reset), jax.vmap(UnitActions(env).step)

    @jax.jit
    def fit(normalizer, policy_params):
        act = policy((normalizer, policy_params), deterministic=False)

        def body(state, k):
            state = step(state, act(state.obs, k)[0])
            return state, state.obs

        states = reset(jax.random.split(key_reset, num_envs))
        _, obs = jax.lax.scan(body, states, jax.random.split(key_act, cfg.normalizer_warmup))
        return running_statistics.update(normalizer, obs.reshape(-1, obs.shape[-1]))

    return fit(normalizer, policy_params), policy_params, value_params


# -- training ----------------------------------------------------------------------------------


class _Stop(Exception):
    """Raised out of brax's loop when progress_fn asks to stop."""


def _frame_skip(env: Env) -> int:
    from l2r_jax.envs.task import CONTROL_DT

    return max(1, round(env.dt / CONTROL_DT))


def train_ppo(
    env: Env,
    eval_env: Env | None,
    cfg: PPOConfig,
    *,
    num_envs: int,
    total_steps: int,
    seed: int = 0,
    num_epochs: int = 1,
    progress_fn: Callable[[int, dict, tuple], Any] | None = None,
    num_eval_envs: int = 16,
    restore_params: tuple | None = None,
    max_devices: int | None = None,
    log_training_metrics: bool = True,
) -> tuple:
    """Train with brax's PPO on ``env`` (a single-env ``RunEnv`` or ``make_env`` env with
    auto-reset; brax vmaps it over ``num_envs``) for at least ``total_steps`` env steps; returns
    brax's params (observation normalizer ``RunningStatisticsState``, policy params, value params)
    as they stand at the end, or where ``progress_fn`` stopped training.

    The steps are split into ``num_epochs`` jitted brax epochs of whole updates (brax rounds
    up: ``num_epochs * ceil(total_steps / (num_epochs * cfg.steps_per_update))`` updates).
    After each, ``progress_fn(env_steps, metrics, params)`` is called with params as those
    returned; if it returns a true value training stops there. ``metrics``:

    - ``perf/env_steps_per_s`` (of that epoch; the first one's includes compiling) and ``train/<loss>`` (brax's ``training/*``
      means over the epoch: ``policy_loss``, ``v_loss``, ``entropy_loss``, ``total_loss``, ...);
    - once an episode has finished (``log_training_metrics``): ``train/distance_m`` (pelvis
      progress), ``train/steps`` (control steps) and ``train/episode_reward``, means over the
      last (at most) 100 finished training episodes (brax's ``EpisodeMetricsLogger`` window);
    - with ``eval_env`` (no auto-reset): brax's evaluator, ``num_eval_envs`` deterministic
      episodes of at most ``max_episode_steps``: ``eval/distance_m``, ``eval/steps`` (control
      steps), ``eval/episode_reward``. (Brax also evaluates at step 0; that one is not passed
      on.) The driver's own evaluation (``l2r_jax.training.evaluate`` with ``make_act``) can run in
      ``progress_fn`` instead.

    A fresh run (no ``restore_params``) with ``cfg.normalizer_warmup`` first fits the
    normalizer (``warmup_params``); those ``cfg.warmup_steps(num_envs)`` env steps count in
    ``env_steps`` and in the steps passed to ``progress_fn``, and the updates fill the rest of
    ``total_steps`` (``cfg.planned_steps``).
    ``restore_params`` (params as returned) starts from those networks and normalizer
    (its count included). Brax restores nothing else: Adam's moments (and an adaptive rate)
    start afresh, envs are reset, the keys come from ``seed`` again and the step count starts
    at 0; a continued run is a warm start, not an exact resume (pass another seed).
    ``max_devices``: at most this many local devices (brax pmaps over them).
    """
    from brax.training.agents.ppo import train as brax_ppo

    install_jax_shims_for_brax()
    for name, value in (
        ("num_envs", num_envs),
        ("total_steps", total_steps),
        ("num_epochs", num_epochs),
        ("num_eval_envs", num_eval_envs),
    ):
        if not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an int >= 1, got {value!r}")
    if not env.auto_reset:
        raise ValueError("train_ppo needs an env with auto_reset=True (RunEnv's default)")
    if eval_env is not None and eval_env.auto_reset:
        raise ValueError(
            "train_ppo's eval_env needs auto_reset=False (brax's evaluator reads info['steps'] "
            "at the last step)"
        )
    cfg.check_num_envs(num_envs)
    devices = min(jax.local_device_count(), max_devices or jax.local_device_count())
    if num_envs % devices or cfg.batch_size % devices:
        raise ValueError(
            f"num_envs={num_envs} and algo.batch_size={cfg.batch_size} must be multiples of the "
            f"{devices} devices used (set max_devices)"
        )

    env = survival_shaped(env, cfg.alive_bonus, cfg.fall_penalty)
    frame_skip = _frame_skip(env)
    factory = network_factory(cfg)
    warmup = cfg.warmup_steps(num_envs, restoring=restore_params is not None)
    if warmup:
        restore_params = warmup_params(env, cfg, num_envs, jax.random.fold_in(jax.random.PRNGKey(seed), 1))
    state = {"params": None, "episode": {}}

    def on_params(step, make_policy, params):
        state["params"] = params

    def on_progress(step, metrics):
        if any(k.startswith("episode/") for k in metrics):  # brax's logger, from inside the jitted epoch
            state["episode"] = {k: float(v) for k, v in metrics.items()}
            return
        if "training/sps" not in metrics:  # brax's evaluation at step 0, before its params are passed
            return
        jax.effects_barrier()  # the epoch's logger callbacks have run
        out = {}
        for k, v in metrics.items():
            if k == "training/sps":
                out["perf/env_steps_per_s"] = float(v)
            elif k.startswith("training/") and k != "training/walltime":
                out["train/" + k.removeprefix("training/")] = float(v)
        episode = state["episode"]
        if "episode/length" in episode:
            out["train/distance_m"] = episode["episode/distance"]
            out["train/steps"] = episode["episode/length"] * frame_skip
            out["train/episode_reward"] = episode["episode/sum_reward"]
        if "eval/episode_reward/progress" in metrics:  # sums over each episode's steps, mean over episodes
            out["eval/distance_m"] = float(metrics["eval/episode_reward/progress"])
            out["eval/steps"] = float(
                metrics["eval/avg_episode_length"]
            )  # RunEnv's info["steps"]: control steps
            out["eval/episode_reward"] = float(metrics["eval/episode_reward"])
        if progress_fn is not None and progress_fn(warmup + int(step), out, state["params"]):
            raise _Stop

    max_steps = env.config.max_episode_steps
    num_timesteps = cfg.planned_steps(total_steps, num_epochs, warmup) - warmup
    kwargs = dict(
        num_timesteps=num_timesteps,
        max_devices_per_host=max_devices,
        wrap_env=True,
        wrap_env_fn=wrap_for_brax,
        num_envs=num_envs,
        episode_length=math.ceil(max_steps / frame_skip),
        action_repeat=1,
        learning_rate=cfg.learning_rate,
        learning_rate_schedule=cfg.learning_rate_schedule.upper(),
        desired_kl=cfg.desired_kl,
        entropy_cost=cfg.entropy_cost,
        discounting=cfg.gamma,
        unroll_length=cfg.unroll_length,
        batch_size=cfg.batch_size,
        num_minibatches=cfg.num_minibatches,
        num_updates_per_batch=cfg.num_updates_per_batch,
        normalize_observations=cfg.normalize_obs,
        reward_scaling=cfg.reward_scale,
        clipping_epsilon=cfg.clipping_epsilon,
        gae_lambda=cfg.gae_lambda,
        max_grad_norm=cfg.max_grad_norm or None,
        normalize_advantage=cfg.normalize_advantage,
        vf_loss_coefficient=cfg.vf_loss_coefficient,
        network_factory=factory,
        seed=seed,
        num_evals=num_epochs + 1,
        eval_env=eval_env,
        num_eval_envs=num_eval_envs if eval_env is not None else 1,
        deterministic_eval=True,
        run_evals=eval_env is not None,
        log_training_metrics=log_training_metrics,
        progress_fn=on_progress,
        policy_params_fn=on_params,
        restore_params=restore_params,
    )
    try:
        return brax_ppo.train(env, **kwargs)[1]
    except _Stop:
        return state["params"]


# -- export ------------------------------------------------------------------------------------


def policy_network(cfg: PPOConfig, params) -> dict:
    """The policy of ``params`` ((normalizer, policy[, value]), brax's) as ``l2r_jax.policy.save_policy``'s
    network arguments: the policy MLP, output "tanh01" ((tanh(loc) + 1) / 2, brax's deterministic
    action mapped to [0, 1]), ``cfg.activation``, and brax's running mean/std (none without
    ``cfg.normalize_obs``). From the parameters directly: brax 0.14.2's
    ``ppo.checkpoint.load_policy`` is broken and ``brax.io.model`` pickles."""
    from l2r_jax.policy import brax_mlp_layers

    normalizer, policy = jax.device_get(tuple(params)[:2])
    mean, std = (
        (np.asarray(normalizer.mean), np.asarray(normalizer.std)) if cfg.normalize_obs else (None, None)
    )
    return {
        "layers": brax_mlp_layers(policy),
        "activation": cfg.activation,
        "output": "tanh01",
        "obs_mean": mean,
        "obs_std": std,
    }
