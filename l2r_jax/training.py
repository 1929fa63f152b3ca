"""The training driver: run directory, jitted epochs, logging, evaluation, checkpoints, export.

Host side only (style: the host/device boundary is here). ``train(cfg)`` runs an algorithm in
epochs, each one jitted call (DDPG, NAF: ``steps_per_epoch`` batched env steps; PPO: brax's
epochs of whole updates, see ``_train_ppo``), and around them, the same for every algorithm:

- ``run_dir/metrics.csv`` and TensorBoard events: env steps, wall time, env steps/s, training
  episodes' distance and steps, losses, evaluation (``l2r_jax.evaluate``);
- ``run_dir/system.jsonl``: the package versions, devices and host CPU of each start and resume
  (``l2r_jax.system``);
- ``run_dir/checkpoints/<env_steps>``: Orbax checkpoints every ``checkpoint_every`` env steps
  and at the end. DDPG and NAF save the whole training state, and ``resume=run_dir`` gives the
  same numbers as a run that was never interrupted; PPO saves networks and normalizer, and
  resume is a warm start (``_train_ppo``);
- ``run_dir/policy.npz`` (``l2r_jax.policy``, no pickle) and ``run_dir/learning_curve.png`` at
  the end; ``run_dir/config.json``, the resolved configuration;
- ``run_dir/policy_best.npz``: the policy of the evaluation with the greatest mean distance in
  the longest evaluation episodes (1000 control steps by default), rewritten whenever an
  evaluation beats it (off-policy learning curves peak and fall back: README, Training).

A run ends at ``total_steps``, after ``max_minutes``, or, on a first SIGINT or SIGTERM
(``l2r_jax.interrupt``), after the epoch in flight, each time with an evaluation, a checkpoint and
``policy.npz``; when a signal cut it short, ``train`` then raises ``TrainingInterrupted``.

Steps count env steps of all envs (transitions), as the report does.
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import json
import math
import signal
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from l2r_jax import ddpg, naf, offpolicy, parallel, ppo
from l2r_jax.checks import check_finite_floats
from l2r_jax.evaluate import EPISODE_STEPS, eval_metric_names, make_evaluate
from l2r_jax.interrupt import StopOnSignal
from l2r_jax.system import append_system_record
from l2r_jax.task import MATMUL_PRECISIONS, PHYSICS, check_matmul_precision
from l2r_jax.transform import OBS_LAYOUTS
from l2r_jax.wrappers import make_env, survival_shaped


def _leader() -> bool:
    """Process 0: the one that writes the run's files when training across processes."""
    return jax.process_index() == 0


class RunDirError(ValueError):
    """A run directory that cannot be used as asked (exists, or holds nothing to resume)."""


class TrainingDiverged(RuntimeError):
    """A loss or an evaluation went non-finite: the run stops before checkpointing it."""


class TrainingInterrupted(RuntimeError):
    """The run stopped on a signal (``l2r_jax.interrupt``) before ``total_steps``, after its
    evaluation, checkpoint and policy files: ``resume=run_dir`` continues it."""

    def __init__(self, run_dir: Path, steps: int, signum: int):
        self.run_dir, self.steps, self.signum = run_dir, steps, signum
        name = signal.Signals(signum).name
        super().__init__(f"stopped by {name} at {steps:,} env steps, after its checkpoint and policy files; "
                         f"resume={run_dir} continues it")


@dataclasses.dataclass(frozen=True)
class EnvSettings:
    """The environment trained on (``RunEnv`` settings plus the observation layout and frame skip)."""

    difficulty: int = 0  # 0: flat; 1: 3 obstacles; 2: obstacles and random psoas strength
    max_obstacles: int = 3
    obs: str = "transformed57"  # "raw41" or "transformed57" (l2r_jax.transform)
    frame_skip: int = 1  # control steps (10 ms) per action
    quirks_2017: bool = True
    max_episode_steps: int = 1000
    physics_precision: str = "float32"  # or "default": JAX's (RunEnv's EnvConfig)
    physics: str = "opensim"  # or "mujoco" (RunEnv's EnvConfig)

    def __post_init__(self):
        check_matmul_precision("env.physics_precision", self.physics_precision)
        if self.physics not in PHYSICS:
            raise ValueError(f"env.physics must be one of {PHYSICS}, got {self.physics!r}")
        if self.obs not in OBS_LAYOUTS:
            raise ValueError(f"env.obs must be one of {sorted(OBS_LAYOUTS)}, got {self.obs!r}")
        if self.frame_skip < 1:
            raise ValueError(f"env.frame_skip must be >= 1, got {self.frame_skip}")


@dataclasses.dataclass(frozen=True)
class DistributedSettings:
    """Several hosts, one process each (``jax.distributed.initialize``; README: Several GPUs)."""

    coordinator_address: str | None = None  # host:port of process 0, the same for every process
    num_processes: int = 1
    process_id: int = 0

    def __post_init__(self):
        if self.num_processes < 1 or not 0 <= self.process_id < self.num_processes:
            raise ValueError(f"distributed.process_id={self.process_id} must be in [0, distributed.num_processes="
                             f"{self.num_processes})")
        if self.num_processes > 1 and not self.coordinator_address:
            raise ValueError("distributed.coordinator_address (host:port of process 0) is needed with "
                             f"distributed.num_processes={self.num_processes}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    algo: Any = dataclasses.field(default_factory=lambda: ddpg.PRESETS["ddpg_report"])  # an algorithm's config
    env: EnvSettings = dataclasses.field(default_factory=EnvSettings)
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
    # sd of N(0, sd^2) noise on the evaluation's excitations (l2r_jax.evaluate.make_episodes): at
    # difficulty 0 the episodes of a deterministic policy are copies, with noise they are samples
    eval_action_noise: float = 0.0
    max_minutes: float | None = None  # also stop (checkpoint, export) after this much training wall time
    num_devices: int = 0  # devices to train on, data-parallel (l2r_jax.parallel); 0: every visible one
    distributed: DistributedSettings = dataclasses.field(default_factory=DistributedSettings)
    progress: bool = True  # progress bar on stderr
    # Matrix products of the networks (and of all but the physics, env.physics_precision):
    # "float32", or "default": JAX's (TF32 on recent GPUs, its documentation says; float32 on CPU).
    network_precision: str = "float32"

    def __post_init__(self):
        check_matmul_precision("network_precision", self.network_precision)
        for name in ("num_envs", "total_steps", "steps_per_epoch", "checkpoint_every", "eval_every", "eval_envs"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.num_devices < 0:
            raise ValueError(f"num_devices must be >= 0 (0: all visible), got {self.num_devices}")
        if any(s < 1 for s in self.eval_at):
            raise ValueError(f"eval_at must hold env steps >= 1, got {list(self.eval_at)}")
        check_finite_floats(self)
        if self.eval_action_noise < 0:
            raise ValueError(f"eval_action_noise must be >= 0, got {self.eval_action_noise}")
        if self.max_minutes is not None and self.max_minutes < 0:
            raise ValueError(f"max_minutes must be >= 0 (or null: no limit), got {self.max_minutes}")
        if self.distributed.num_processes > 1:
            if self.run_dir is None and self.resume is None:
                raise ValueError("run_dir must be given (the same shared folder) when training across processes")
            if isinstance(self.algo, ppo.PPOConfig):
                raise ValueError("algo=ppo across processes is not supported: brax 0.14.2 calls back (logging, "
                                 "checkpoints) on process 0 only; use one host (all its GPUs)")
        if isinstance(self.algo, ppo.PPOConfig):
            self.algo.check_num_envs(self.num_envs)
        if self.resume is not None and self.run_dir is not None and Path(self.run_dir) != Path(self.resume):
            raise ValueError(f"resume={self.resume} continues that run in place; run_dir={self.run_dir} differs")

    def devices(self) -> int:
        """The number of devices the run uses (``num_devices``, or all visible ones)."""
        return self.num_devices or jax.device_count()

    @property
    def steps_per_call(self) -> int:
        """Env steps of all envs per jitted epoch."""
        return self.num_envs * self.steps_per_epoch


def algorithm_name(algo_cfg) -> str:
    for name, kind in ALGORITHMS.items():
        if type(algo_cfg) is kind[0]:
            return name
    raise ValueError(f"no algorithm for a config of type {type(algo_cfg).__name__}")


ALGORITHMS = {"ddpg": (ddpg.DDPGConfig, ddpg.DDPG), "naf": (naf.NAFConfig, naf.NAF), "ppo": (ppo.PPOConfig, None)}


def _jsonable(x):
    if dataclasses.is_dataclass(x):
        return {f.name: _jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, enum.Enum):
        return x.value
    if isinstance(x, (tuple, list)):
        return [_jsonable(v) for v in x]
    return x


class RunLog:
    """``metrics.csv`` (one row per epoch, fixed columns) and TensorBoard events of a run."""

    def __init__(self, run_dir: Path, columns: list[str], resume_step: int | None):
        from tensorboardX import SummaryWriter

        self.active = _leader()
        if not self.active:
            return
        self.path = run_dir / "metrics.csv"
        self.columns = ["env_steps", "wall_s", *columns]
        rows = []
        if resume_step is not None and self.path.exists():
            text = self.path.read_text()
            complete = text[:text.rfind("\n") + 1]  # a run killed mid-write leaves a partial last line
            rows = [r for r in csv.DictReader(complete.splitlines()) if int(r["env_steps"]) <= resume_step]
        with self.path.open("w", newline="") as f:  # rewritten without the rows after the checkpoint
            writer = csv.DictWriter(f, self.columns)
            writer.writeheader()
            writer.writerows(rows)
        self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=resume_step)
        append_system_record(run_dir / "system.jsonl", resume_step or 0)

    def write(self, env_steps: int, wall_s: float, metrics: dict[str, float]):
        if not self.active:
            return
        row = {"env_steps": env_steps, "wall_s": f"{wall_s:.3f}", **{k: f"{v:.6g}" for k, v in metrics.items()}}
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, self.columns).writerow({k: row.get(k, "") for k in self.columns})
        for k, v in metrics.items():
            self.tb.add_scalar(k, v, env_steps)
        self.tb.flush()

    def close(self):
        if self.active:
            self.tb.close()


def read_metrics(run_dir: str | Path) -> list[dict[str, float]]:
    """The rows of ``run_dir/metrics.csv`` as floats (blank cells left out)."""
    with (Path(run_dir) / "metrics.csv").open() as f:
        return [{k: float(v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]


def prepare_run_dir(cfg: TrainConfig, name: str) -> Path:
    """The run's folder, checked (``_prepare_run_dir``) by process 0 while the others wait."""
    from jax.experimental import multihost_utils

    run_dir = _prepare_run_dir(cfg, name) if _leader() else Path(cfg.resume or cfg.run_dir)
    multihost_utils.sync_global_devices("l2r_jax run_dir")
    return run_dir


# DDPG and NAF settings added after runs were made, at the values those runs trained with.
OFFPOLICY_ADDED = {"alive_bonus": 0.0, "fall_penalty": 0.0, "ou_sigma_spread": False}


def saved_config(run_dir: str | Path) -> dict[str, Any]:
    """``run_dir/config.json``, with the values that runs from before a setting trained with:
    one device, JAX's default matmul precision for the networks and the physics, MuJoCo's own
    muscles and contacts (``env.physics``), noise-free evaluations, and for DDPG and NAF (an
    ``algo`` with ``ou_sigma``) ``OFFPOLICY_ADDED``."""
    saved = {"devices": 1, "network_precision": "default", "eval_action_noise": 0.0,
             **json.loads((Path(run_dir) / "config.json").read_text())}
    saved["env"] = {"physics_precision": "default", "physics": "mujoco", **saved.get("env", {})}
    if "ou_sigma" in saved.get("algo", {}):
        saved["algo"] = {**OFFPOLICY_ADDED, **saved["algo"]}
    return saved


def _differences(saved: dict, given: dict, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(key, the run's value, the given one) for each key (nested ones as "env.obs") whose values differ."""
    out = []
    for key in sorted(set(saved) | set(given)):
        a, b = saved.get(key), given.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append((f"{prefix}{key}", a, b))
    return out


def _prepare_run_dir(cfg: TrainConfig, name: str) -> Path:
    if cfg.resume is not None:
        run_dir = Path(cfg.resume)
        if not (run_dir / "checkpoints").is_dir():
            raise RunDirError(f"resume={cfg.resume}: no checkpoints/ folder there to resume from")
        saved = saved_config(run_dir)
        mine = {**_jsonable(cfg), "devices": cfg.devices()}
        keys = ("algo", "env", "num_envs", "steps_per_epoch", "seed", "devices", "network_precision",
                "eval_action_noise")
        differences = _differences({k: saved.get(k) for k in keys}, {k: mine.get(k) for k in keys})
        if differences:
            changed = dict.fromkeys(key.split(".")[0] for key, _, _ in differences)
            values = "; ".join(f"{key}: {a!r} in the run, {b!r} given" for key, a, b in differences)
            raise RunDirError(f"resume={cfg.resume}: {', '.join(changed)} differ from the run's config.json "
                              f"({values}); only total_steps, intervals and progress may change on resume")
        return run_dir
    run_dir = Path(cfg.run_dir or f"runs/{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    if run_dir.exists() and any(run_dir.iterdir()):
        raise RunDirError(f"run_dir {run_dir} already holds files; pass resume={run_dir} to continue that run, "
                              "or choose another run_dir")
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps({**_jsonable(cfg), "devices": cfg.devices()}, indent=2))
    return run_dir


def _env(cfg: TrainConfig, auto_reset: bool):
    e = cfg.env
    return make_env(obs=e.obs, frame_skip=e.frame_skip, difficulty=e.difficulty, max_obstacles=e.max_obstacles,
                    quirks_2017=e.quirks_2017, max_episode_steps=e.max_episode_steps, auto_reset=auto_reset,
                    physics_precision=e.physics_precision, physics=e.physics)


def export_policy(path: Path, cfg: TrainConfig, agent, agent_state, normalizer, info: dict):
    """DDPG's or NAF's policy network and observation normalizer as ``l2r_jax.policy``'s file."""
    from l2r_jax.policy import flax_mlp_layers, save_policy

    layers, norms = flax_mlp_layers(jax.device_get(agent.policy_params(agent_state)))
    mean, std = (np.asarray(normalizer.mean), np.asarray(normalizer.std)) if cfg.algo.normalize_obs else (None, None)
    env = _jsonable(cfg.env)
    save_policy(path, layers, layer_norms=norms, algo=algorithm_name(cfg.algo), obs_layout=cfg.env.obs,
                activation="relu", output="sigmoid", env=env, obs_mean=mean, obs_std=std, info=info)


def plot_learning_curve(run_dir: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(run_dir)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, x_key, x_label in ((axes[0], "env_steps", "env steps"), (axes[1], "wall_s", "wall clock (s)")):
        evals = sorted({k for r in rows for k in r if k.startswith("eval/distance_m_")}, key=lambda k: int(k.split("_")[-1]))
        for key, label in (("train/distance_m", "training episodes"),
                           *((k, f"eval, {k.split('_')[-1]} steps") for k in evals)):
            pts = [(r[x_key], r[key]) for r in rows if key in r]
            if pts:
                ax.plot(*zip(*pts), marker="." if key.startswith("eval") else None, label=label)
        ax.set_xlabel(x_label)
        ax.set_ylabel("distance (m)")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(run_dir.name)
    fig.tight_layout()
    fig.savefig(run_dir / "learning_curve.png", dpi=100)
    plt.close(fig)


def _pack(tree) -> dict:
    """The non-empty leaves of a pytree by index (Orbax refuses zero-size arrays; MJX has some)."""
    return {str(i): jnp.asarray(x) if isinstance(x, float) else x  # brax's normalizer has a float leaf
            for i, x in enumerate(jax.tree.leaves(tree)) if np.size(x)}


def _unpack(packed: dict, template):
    """Inverse of ``_pack`` given the tree's structure (``jax.eval_shape``). Zero-size leaves are
    placed as a fresh run's are (committed to the template's devices, or the default one), so
    that the resumed epoch is the same executable, found in the compile cache."""
    leaves, tree = jax.tree.flatten(template)
    device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree.unflatten(tree, [packed[str(i)] if np.size(x) else
                                     jax.device_put(jnp.zeros(x.shape, x.dtype), getattr(x, "sharding", None) or device)
                                     for i, x in enumerate(leaves)])


BEST_POLICY = "policy_best.npz"


def best_key(cfg: TrainConfig) -> str:
    """The evaluation metric that picks ``policy_best.npz``: distance in the longest episodes."""
    return f"eval/distance_m_{max(cfg.eval_episode_steps)}"


def _best_so_far(path: Path | None) -> float:
    """The distance that selected an existing best-policy file (-inf without one): on resume
    the file is replaced only by a better evaluation."""
    if path is None or not path.exists():
        return -math.inf
    from l2r_jax.policy import load_policy

    info = load_policy(path).info
    return float(info.get(info.get("selected_by", ""), -math.inf))


def _due(before: int, after: int, every: int) -> bool:
    return after // every > before // every


def _eval_due(cfg: TrainConfig, before: int, after: int) -> bool:
    """Whether an epoch from ``before`` to ``after`` env steps crossed ``eval_every`` or an ``eval_at`` step."""
    return _due(before, after, cfg.eval_every) or any(before < s <= after for s in cfg.eval_at)


def _epoch_steps(cfg: TrainConfig, start: int) -> int:
    """The longest epoch (env steps) that ends no later than each evaluation and checkpoint
    falls due after ``start``: the shortest of the intervals and of the gaps between
    ``start`` and the ``eval_at`` steps ahead."""
    ahead = sorted({s for s in cfg.eval_at if start < s <= cfg.total_steps} | {start})
    return min(cfg.eval_every, cfg.checkpoint_every, *(b - a for a, b in zip(ahead, ahead[1:])))


def _checkpoints(cfg: TrainConfig, run_dir: Path):
    """The run's Orbax manager and the step to resume from (None for a new run)."""
    import orbax.checkpoint as ocp

    manager = ocp.CheckpointManager((run_dir / "checkpoints").absolute(),
                                    options=ocp.CheckpointManagerOptions(max_to_keep=3, create=True))
    resume_step = manager.latest_step() if cfg.resume is not None else None
    if cfg.resume is not None and resume_step is None:
        manager.close()
        raise RunDirError(f"resume={cfg.resume}: checkpoints/ holds no checkpoint")
    return manager, resume_step


def _save(manager, steps: int, tree):
    import orbax.checkpoint as ocp

    manager.save(steps, args=ocp.args.StandardSave(_pack(tree)))
    manager.wait_until_finished()  # the next epoch donates the state's buffers


def _restore(manager, steps: int, init):
    """The checkpoint at ``steps`` in the structure ``init()`` returns."""
    import orbax.checkpoint as ocp

    template = jax.eval_shape(init)
    return _unpack(manager.restore(steps, args=ocp.args.StandardRestore(_pack(template))), template)


class _Epochs:
    """What happens after each epoch, for every algorithm: the metrics row, evaluation and
    checkpoint when due, the best policy (to ``best_path``, if given), the progress bar, the
    time limit and a stop asked for by a signal (``stop``)."""

    def __init__(self, cfg: TrainConfig, log: RunLog, manager, evaluate, steps: int, total: int, wall0: float,
                 best_path: Path | None = None, stop: StopOnSignal | None = None):
        self.cfg, self.log, self.manager, self.evaluate = cfg, log, manager, evaluate
        self.stop = stop or StopOnSignal(enabled=False)
        self.steps, self.total = steps, total
        self.best_path = best_path if _leader() else None
        self.best = _best_so_far(self.best_path)
        self.t_start = time.perf_counter() - wall0
        self.bar = _progress(cfg, total, steps)
        self.distance = float("nan")

    def done(self) -> bool:
        return self.steps >= self.total

    def after(self, steps: int, row: dict[str, float], eval_params, checkpoint, export=None) -> bool:
        """Log the epoch that reached ``steps``; ``checkpoint()`` is the tree to save when due,
        ``export(path, info)`` writes the current policy file. Returns whether the run is over
        (steps reached, out of time, or a stop asked for)."""
        cfg, before, self.steps = self.cfg, self.steps, steps
        wall = time.perf_counter() - self.t_start
        out_of_time = cfg.max_minutes is not None and wall >= 60 * cfg.max_minutes
        last = self.done() or out_of_time or self.stop.requested
        evaluated = _eval_due(cfg, before, steps) or last
        if evaluated:
            row = {**row, **{k: float(v) for k, v in jax.device_get(self.evaluate(eval_params)).items()}}
        self.log.write(steps, wall, row)
        bad = sorted(k for k, v in row.items() if not math.isfinite(v))
        if bad:
            kept = self.manager.latest_step()
            raise TrainingDiverged(f"training diverged at {steps:,} env steps: {', '.join(bad)} not finite "
                                   f"(metrics.csv has the row); " + (f"the last checkpoint is at {kept:,}" if kept
                                                                     else "no checkpoint was written"))
        if evaluated and self.best_path is not None and export is not None and row[best_key(cfg)] > self.best:
            self.best = row[best_key(cfg)]
            export(self.best_path, {"env_steps": steps, "selected_by": best_key(cfg),
                                    **{k: v for k, v in row.items() if k.startswith("eval/")}})
        if _due(before, steps, cfg.checkpoint_every) or last:
            _save(self.manager, steps, {**checkpoint(), "wall_s": np.asarray(wall, np.float32)})
        self.distance = row.get("train/distance_m", self.distance)
        self.bar.update(steps - before)
        self.bar.set_postfix_str(f"{row['perf/env_steps_per_s']:,.0f} env steps/s, distance {self.distance:.2f} m")
        return last

    def close(self):
        self.bar.close()
        self.log.close()
        self.manager.close()


def _export_info(run_dir: Path, steps: int) -> dict:
    final = read_metrics(run_dir)[-1]
    return {"env_steps": steps, **{k: v for k, v in final.items() if k.startswith("eval/")}}


def _make_evaluate(cfg: TrainConfig, eval_env, act):
    return make_evaluate(eval_env, act, cfg.eval_envs, cfg.eval_seed, cfg.env.frame_skip,
                         tuple(cfg.eval_episode_steps), cfg.eval_action_noise)


def train(cfg: TrainConfig) -> Path:
    """Run (or resume) a training run; returns its run_dir. Across processes every process
    calls this; process 0 writes the log, the policy and the plot."""
    parallel.initialize(cfg.distributed)
    name = algorithm_name(cfg.algo)
    run_dir = prepare_run_dir(cfg, name)
    # A signal stops every process of a run only where there is one (the others would wait for it).
    with StopOnSignal(enabled=jax.process_count() == 1) as stop, \
            jax.default_matmul_precision(MATMUL_PRECISIONS[cfg.network_precision]):  # traced in here
        steps = (_train_ppo if name == "ppo" else _train_offpolicy)(cfg, run_dir, stop)
    if _leader():
        plot_learning_curve(run_dir)
    if stop.requested and steps < cfg.total_steps:
        raise TrainingInterrupted(run_dir, steps, stop.signum)
    return run_dir


def _train_offpolicy(cfg: TrainConfig, run_dir: Path, stop: StopOnSignal) -> int:
    """DDPG or NAF: ``steps_per_epoch`` batched env steps per jitted call; exact resume. Returns
    the env steps reached."""
    env = survival_shaped(_env(cfg, auto_reset=True), cfg.algo.alive_bonus, cfg.algo.fall_penalty)
    eval_env = _env(cfg, auto_reset=False)
    mesh = parallel.make_mesh(cfg.devices())
    agent = ALGORITHMS[algorithm_name(cfg.algo)][1](cfg.algo, env.observation_size, env.action_size,
                                                   axis_name=None if mesh is None else parallel.AXIS)
    epoch = offpolicy.make_epoch(cfg.algo, env, agent, cfg.env.obs, cfg.steps_per_epoch, mesh)
    one = (lambda tree: tree) if mesh is None else parallel.replica  # the networks of one replica

    def act(params, obs):
        agent_params, normalizer = params
        return agent.policy(agent_params, offpolicy.normalized(cfg.algo, normalizer, obs))

    evaluate = _make_evaluate(cfg, eval_env, act)
    key = jax.random.PRNGKey(cfg.seed)
    if mesh is None:
        init = lambda: {"state": offpolicy.init(cfg.algo, env, agent, cfg.num_envs, key), "wall_s": jnp.zeros(())}
    else:
        init = lambda: {"state": offpolicy.init_stacked(cfg.algo, env, agent, cfg.num_envs, key, mesh),
                        "wall_s": jnp.zeros(())}
    manager, resume_step = _checkpoints(cfg, run_dir)
    ckpt = _restore(manager, resume_step, init) if resume_step is not None else (init() if mesh else jax.jit(init)())
    _check_time_left(cfg, float(ckpt["wall_s"]))
    state = ckpt["state"]
    if mesh is None:  # a fresh run's state committed to the device as a restored one is: one executable for both
        state = jax.device_put(state, jax.devices()[0])
    metric_names = sorted(jax.eval_shape(epoch, state)[1])
    log = RunLog(run_dir, ["perf/env_steps_per_s", "train/episodes", "train/distance_m", "train/steps",
                           *[k for k in metric_names if k.startswith("train/")],
                           *eval_metric_names(cfg.eval_episode_steps)], resume_step)
    total = math.ceil(cfg.total_steps / cfg.steps_per_call) * cfg.steps_per_call
    run = _Epochs(cfg, log, manager, evaluate, int(one(state.env_steps)), total, float(ckpt["wall_s"]),
                  run_dir / BEST_POLICY, stop)
    export = lambda path, info: export_policy(path, cfg, agent, one(state.agent), one(state.normalizer), info)
    try:
        over = run.done()
        while not over:
            t0 = time.perf_counter()
            state, m = epoch(state)
            m = jax.device_get(m)
            row = {"perf/env_steps_per_s": cfg.steps_per_call / (time.perf_counter() - t0),
                   "train/episodes": float(m["episodes"]), **{k: float(v) for k, v in m.items() if k.startswith("train/")}}
            if m["episodes"] > 0:
                row["train/distance_m"] = float(m["episode_distance_sum"] / m["episodes"])
                row["train/steps"] = float(m["episode_steps_sum"] / m["episodes"]) * cfg.env.frame_skip
            over = run.after(int(one(state.env_steps)), row, (agent.policy_params(one(state.agent)),
                                                               one(state.normalizer)), lambda: {"state": state}, export)
    finally:
        run.close()
    if _leader():
        export(run_dir / "policy.npz", _export_info(run_dir, run.steps))
    return run.steps


def _check_time_left(cfg: TrainConfig, wall_s: float):
    """Refuse a resume that ``max_minutes`` leaves no time: it counts the run's whole training wall
    time, resumes included (``wall_s``, s, from the checkpoint), so the run would stop after one epoch."""
    if cfg.resume is not None and cfg.max_minutes is not None and wall_s >= 60 * cfg.max_minutes:
        raise RunDirError(f"resume={cfg.resume}: the run has trained {wall_s / 60:.1f} minutes, and max_minutes="
                          f"{cfg.max_minutes:g} counts its whole training time, resumes included; pass a larger "
                          f"max_minutes (or max_minutes=null) to train on")


def _ppo_epochs(cfg: TrainConfig, start: int, remaining: int, warmup: int) -> int:
    """Brax epochs for ``remaining`` env steps after ``start`` (``warmup`` of them the
    normalizer's): enough that none is longer than ``_epoch_steps``, at most one per update, and
    no more than the updates fill, since each epoch runs the same whole number of updates."""
    updates = math.ceil(max(remaining - warmup, 1) / cfg.algo.steps_per_update)
    epochs = max(1, min(math.ceil(remaining / _epoch_steps(cfg, start)), updates))
    return math.ceil(updates / math.ceil(updates / epochs))


def _train_ppo(cfg: TrainConfig, run_dir: Path, stop: StopOnSignal) -> int:
    """PPO through brax (``l2r_jax.ppo.train_ppo``): brax's epochs end where evaluation or a
    checkpoint is due (whole updates of ``algo.steps_per_update`` env steps).

    Checkpoints hold the networks and the observation normalizer (brax 0.14.2 restores nothing
    else), so ``resume`` is a warm start from the last checkpoint: the step count, wall time and
    metrics continue, Adam's moments and the envs start afresh and the keys come from
    ``seed + env steps``; the continued run is not identical to an uninterrupted one. Returns
    the env steps reached.
    """
    env, eval_env = _env(cfg, auto_reset=True), _env(cfg, auto_reset=False)
    act = ppo.make_act(cfg.algo, env.observation_size, env.action_size)
    evaluate = _make_evaluate(cfg, eval_env, act)
    init = lambda: {"params": ppo.init_params(cfg.algo, env.observation_size, env.action_size),
                    "wall_s": jnp.zeros(())}
    manager, resume_step = _checkpoints(cfg, run_dir)
    start, params, wall0 = 0, None, 0.0
    if resume_step is not None:
        ckpt = _restore(manager, resume_step, init)
        start, params, wall0 = resume_step, ckpt["params"], float(ckpt["wall_s"])
        _check_time_left(cfg, wall0)
    log = RunLog(run_dir, ["perf/env_steps_per_s", "train/distance_m", "train/steps", "train/episode_reward",
                           *(f"train/{k}" for k in ppo.LOSSES), *eval_metric_names(cfg.eval_episode_steps)],
                 resume_step)
    remaining = max(0, cfg.total_steps - start)
    warmup = cfg.algo.warmup_steps(cfg.num_envs, restoring=params is not None)
    num_epochs = _ppo_epochs(cfg, start, remaining, warmup)
    run = _Epochs(cfg, log, manager, evaluate, start,
                  start + (cfg.algo.planned_steps(remaining, num_epochs, warmup) if remaining else 0), wall0,
                  run_dir / BEST_POLICY, stop)
    export = lambda params: lambda path, info: ppo.export_ppo_policy(path, params, cfg.algo, _jsonable(cfg.env),
                                                                       cfg.env.obs, info=info)

    def progress(step, metrics, brax_params):
        return run.after(start + step, metrics, tuple(brax_params[:2]), lambda: {"params": tuple(brax_params)},
                         export(tuple(brax_params)))

    try:
        if not run.done():
            params = ppo.train_ppo(env, None, cfg.algo, num_envs=cfg.num_envs, total_steps=remaining,
                                   seed=(cfg.seed + start) % 2 ** 31, num_epochs=num_epochs, progress_fn=progress,
                                   restore_params=params, max_devices=cfg.devices()).params
    finally:
        run.close()
    export(params)(run_dir / "policy.npz", _export_info(run_dir, run.steps))
    return run.steps


def _progress(cfg: TrainConfig, total: int, done: int):
    from tqdm import tqdm

    return tqdm(total=total, initial=done, unit="step", unit_scale=True, disable=not cfg.progress or not _leader(),
                dynamic_ncols=True, desc="env steps")
