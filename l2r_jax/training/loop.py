"""The training driver: run directory, jitted epochs, logging, evaluation, checkpoints, export.

Host side only (style: the host/device boundary is here). ``train(cfg)`` runs an algorithm in
epochs, each one jitted call (DDPG, NAF: ``steps_per_epoch`` batched env steps; PPO: brax's
epochs of whole updates, see ``_train_ppo``), and around them, the same for every algorithm:

- ``run_dir/metrics.csv`` and TensorBoard events: env steps, wall time, env steps/s, training
  episodes' distance and steps, losses, evaluation (``l2r_jax.training.evaluate``);
- ``run_dir/system.jsonl``: the package versions, devices and host CPU of each start and resume
  (``l2r_jax.training.system``);
- ``run_dir/checkpoints/<env_steps>``: Orbax checkpoints every ``checkpoint_every`` env steps
  and at the end, their files' digests in ``run_dir/checkpoint_digests.json``, checked on resume
  (``checkpoints.restore_intact``). DDPG and NAF save the whole training state, and
  ``resume=run_dir`` gives the same numbers as a run that was never interrupted; PPO saves
  networks and normalizer, and resume is a warm start (``_train_ppo``);
- ``run_dir/policy.npz`` (``l2r_jax.policy``, no pickle) and ``run_dir/learning_curve.png`` at
  the end; ``run_dir/config.json``, the resolved configuration;
- ``run_dir/policy_best.npz``: the policy of the evaluation with the greatest mean distance in
  the longest evaluation episodes (1000 control steps by default), rewritten whenever an
  evaluation beats it (off-policy learning curves peak and fall back: docs/training.md, Results).

A run ends at ``total_steps``, after ``max_minutes``, or, on a first SIGINT or SIGTERM
(``l2r_jax.training.interrupt``), after the epoch in flight, each time with an evaluation, a checkpoint and
``policy.npz``; when a signal cut it short, ``train`` then raises ``TrainingInterrupted``.

Steps count env steps of all envs (transitions), as the report does.
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from l2r_jax.agents import offpolicy, parallel, ppo
from l2r_jax.envs.task import MATMUL_PRECISIONS
from l2r_jax.envs.wrappers import make_env, survival_shaped
from l2r_jax.training import checkpoints, logs, run_folder
from l2r_jax.training.config import ALGORITHMS, TrainConfig, algorithm_name, jsonable
from l2r_jax.training.evaluate import eval_metric_names, make_evaluate
from l2r_jax.training.interrupt import StopOnSignal
from l2r_jax.training.logs import RunLog, read_metrics


class TrainingDiverged(RuntimeError):
    """A loss or an evaluation went non-finite: the run stops before checkpointing it."""


class TrainingInterrupted(RuntimeError):
    """The run stopped on a signal (``l2r_jax.training.interrupt``) before ``total_steps``, after its
    evaluation, checkpoint and policy files: ``resume=run_dir`` continues it."""

    def __init__(self, run_dir: Path, steps: int, signum: int):
        self.run_dir, self.steps, self.signum = run_dir, steps, signum
        name = signal.Signals(signum).name
        super().__init__(
            f"stopped by {name} at {steps:,} env steps, after its checkpoint and policy files; "
            f"resume={run_dir} continues it"
        )


def _env(cfg: TrainConfig, auto_reset: bool):
    """The training env (``auto_reset``, with ``cfg.muscle_strength_sd``) or the evaluation's (the graded env)."""
    return make_env(
        cfg.env, auto_reset=auto_reset, muscle_strength_sd=cfg.muscle_strength_sd if auto_reset else 0.0
    )


def export_policy(path: Path, cfg: TrainConfig, network: dict, info: dict):
    """The policy file (``l2r_jax.policy``) of every algorithm: ``network`` is the algorithm's
    (``offpolicy.policy_network``, ``ppo.policy_network``: layers, activation, output, normalizer),
    the rest the run's (algorithm, observation layout, env settings) and ``info``."""
    from l2r_jax.policy import save_policy

    save_policy(
        path,
        algo=algorithm_name(cfg.algo),
        obs_layout=cfg.env.obs,
        env=jsonable(cfg.env),
        info=info,
        **network,
    )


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


class _Epochs:
    """What happens after each epoch, for every algorithm: the metrics row, evaluation and
    checkpoint when due, the best policy (to ``best_path``, if given), the progress bar, the
    time limit and a stop asked for by a signal (``stop``)."""

    def __init__(
        self,
        cfg: TrainConfig,
        log: RunLog,
        manager,
        evaluate,
        steps: int,
        total: int,
        wall0: float,
        best_path: Path | None = None,
        stop: StopOnSignal | None = None,
    ):
        self.cfg, self.log, self.manager, self.evaluate = cfg, log, manager, evaluate
        self.stop = stop or StopOnSignal(enabled=False)
        self.steps, self.total = steps, total
        self.best_path = best_path if parallel.is_leader() else None
        self.best = _best_so_far(self.best_path)
        self.t_start = time.perf_counter() - wall0
        self.bar = logs.progress_bar(cfg, total, steps)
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
            raise TrainingDiverged(
                f"training diverged at {steps:,} env steps: {', '.join(bad)} not finite "
                f"(metrics.csv has the row); "
                + (f"the last checkpoint is at {kept:,}" if kept else "no checkpoint was written")
            )
        if evaluated and self.best_path is not None and export is not None and row[best_key(cfg)] > self.best:
            self.best = row[best_key(cfg)]
            export(
                self.best_path,
                {
                    "env_steps": steps,
                    "selected_by": best_key(cfg),
                    **{k: v for k, v in row.items() if k.startswith("eval/")},
                },
            )
        if _due(before, steps, cfg.checkpoint_every) or last:
            checkpoints.save(self.manager, steps, {**checkpoint(), "wall_s": np.asarray(wall, np.float32)})
        self.distance = row.get("train/distance_m", self.distance)
        self.bar.update(steps - before)
        self.bar.set_postfix_str(
            f"{row['perf/env_steps_per_s']:,.0f} env steps/s, distance {self.distance:.2f} m"
        )
        return last

    def close(self):
        self.bar.close()
        self.log.close()
        self.manager.close()


def _export_info(run_dir: Path, steps: int) -> dict:
    final = read_metrics(run_dir)[-1]
    return {"env_steps": steps, **{k: v for k, v in final.items() if k.startswith("eval/")}}


def _make_evaluate(cfg: TrainConfig, eval_env, act):
    return make_evaluate(
        eval_env,
        act,
        cfg.eval_envs,
        cfg.eval_seed,
        cfg.env.frame_skip,
        tuple(cfg.eval_episode_steps),
        cfg.eval_action_noise,
    )


def train(cfg: TrainConfig) -> Path:
    """Run (or resume) a training run; returns its run_dir. Across processes every process
    calls this; process 0 writes the log, the policy and the plot."""
    parallel.initialize(cfg.distributed)
    name = algorithm_name(cfg.algo)
    run_dir = run_folder.prepare_run_dir(cfg, name)
    # A signal stops every process of a run only where there is one (the others would wait for it).
    with (
        StopOnSignal(enabled=jax.process_count() == 1) as stop,
        jax.default_matmul_precision(MATMUL_PRECISIONS[cfg.network_precision]),
    ):  # traced in here
        steps = (_train_ppo if name == "ppo" else _train_offpolicy)(cfg, run_dir, stop)
    if parallel.is_leader():
        logs.plot_learning_curve(run_dir)
    if stop.requested and steps < cfg.total_steps:
        raise TrainingInterrupted(run_dir, steps, stop.signum)
    return run_dir


def _train_offpolicy(cfg: TrainConfig, run_dir: Path, stop: StopOnSignal) -> int:
    """DDPG or NAF: ``steps_per_epoch`` batched env steps per jitted call; exact resume. Returns
    the env steps reached."""
    env = survival_shaped(_env(cfg, auto_reset=True), cfg.algo.alive_bonus, cfg.algo.fall_penalty)
    eval_env = _env(cfg, auto_reset=False)
    mesh = parallel.make_mesh(cfg.devices())
    agent = ALGORITHMS[algorithm_name(cfg.algo)][1](
        cfg.algo, env.observation_size, env.action_size, axis_name=None if mesh is None else parallel.AXIS
    )
    epoch = offpolicy.make_epoch(cfg.algo, env, agent, cfg.env.obs, cfg.steps_per_epoch, mesh)
    one = (lambda tree: tree) if mesh is None else parallel.replica  # the networks of one replica

    def act(params, obs):
        agent_params, normalizer = params
        return agent.policy(agent_params, offpolicy.normalized(cfg.algo, normalizer, obs))

    evaluate = _make_evaluate(cfg, eval_env, act)
    key = jax.random.PRNGKey(cfg.seed)
    if mesh is None:
        init = lambda: {
            "state": offpolicy.init(cfg.algo, env, agent, cfg.num_envs, key),
            "wall_s": jnp.zeros(()),
        }
    else:
        init = lambda: {
            "state": offpolicy.init_stacked(cfg.algo, env, agent, cfg.num_envs, key, mesh),
            "wall_s": jnp.zeros(()),
        }
    manager, resume_step = checkpoints.open_manager(cfg, run_dir)
    if resume_step is not None:  # the newest intact checkpoint: newer, damaged ones are set aside
        resume_step, ckpt = checkpoints.restore_intact(manager, init, run_dir)
    else:
        ckpt = init() if mesh else jax.jit(init)()
    run_folder.check_time_left(cfg, float(ckpt["wall_s"]))
    state = ckpt["state"]
    if mesh is None:  # a fresh run's state committed to the device as a restored one is: one executable
        state = jax.device_put(state, jax.devices()[0])
    metric_names = sorted(jax.eval_shape(epoch, state)[1])
    log = RunLog(
        run_dir,
        [
            "perf/env_steps_per_s",
            "train/episodes",
            "train/distance_m",
            "train/steps",
            *[k for k in metric_names if k.startswith("train/")],
            *eval_metric_names(cfg.eval_episode_steps),
        ],
        resume_step,
    )
    total = math.ceil(cfg.total_steps / cfg.steps_per_call) * cfg.steps_per_call
    run = _Epochs(
        cfg,
        log,
        manager,
        evaluate,
        int(one(state.env_steps)),
        total,
        float(ckpt["wall_s"]),
        run_dir / BEST_POLICY,
        stop,
    )
    export = lambda path, info: export_policy(
        path, cfg, offpolicy.policy_network(cfg.algo, agent, one(state.agent), one(state.normalizer)), info
    )
    try:
        over = run.done()
        while not over:
            t0 = time.perf_counter()
            state, m = epoch(state)
            m = jax.device_get(m)
            row = {
                "perf/env_steps_per_s": cfg.steps_per_call / (time.perf_counter() - t0),
                "train/episodes": float(m["episodes"]),
                **{k: float(v) for k, v in m.items() if k.startswith("train/")},
            }
            if m["episodes"] > 0:
                row["train/distance_m"] = float(m["episode_distance_sum"] / m["episodes"])
                row["train/steps"] = float(m["episode_steps_sum"] / m["episodes"]) * cfg.env.frame_skip
            over = run.after(
                int(one(state.env_steps)),
                row,
                (agent.policy_params(one(state.agent)), one(state.normalizer)),
                lambda: {"state": state},
                export,
            )
    finally:
        run.close()
    if parallel.is_leader():
        export(run_dir / "policy.npz", _export_info(run_dir, run.steps))
    return run.steps


def _ppo_epochs(cfg: TrainConfig, start: int, remaining: int, warmup: int) -> int:
    """Brax epochs for ``remaining`` env steps after ``start`` (``warmup`` of them the
    normalizer's): enough that none is longer than ``_epoch_steps``, at most one per update, and
    no more than the updates fill, since each epoch runs the same whole number of updates."""
    updates = math.ceil(max(remaining - warmup, 1) / cfg.algo.steps_per_update)
    epochs = max(1, min(math.ceil(remaining / _epoch_steps(cfg, start)), updates))
    return math.ceil(updates / math.ceil(updates / epochs))


def _train_ppo(cfg: TrainConfig, run_dir: Path, stop: StopOnSignal) -> int:
    """PPO through brax (``l2r_jax.agents.ppo.train_ppo``): brax's epochs end where evaluation or a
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
    init = lambda: {
        "params": ppo.init_params(cfg.algo, env.observation_size, env.action_size),
        "wall_s": jnp.zeros(()),
    }
    manager, resume_step = checkpoints.open_manager(cfg, run_dir)
    start, params, wall0 = 0, None, 0.0
    if resume_step is not None:  # the newest intact checkpoint: newer, damaged ones are set aside
        resume_step, ckpt = checkpoints.restore_intact(manager, init, run_dir)
        start, params, wall0 = resume_step, ckpt["params"], float(ckpt["wall_s"])
        run_folder.check_time_left(cfg, wall0)
    log = RunLog(
        run_dir,
        [
            "perf/env_steps_per_s",
            "train/distance_m",
            "train/steps",
            "train/episode_reward",
            *(f"train/{k}" for k in ppo.LOSSES),
            *eval_metric_names(cfg.eval_episode_steps),
        ],
        resume_step,
    )
    remaining = max(0, cfg.total_steps - start)
    warmup = cfg.algo.warmup_steps(cfg.num_envs, restoring=params is not None)
    num_epochs = _ppo_epochs(cfg, start, remaining, warmup)
    run = _Epochs(
        cfg,
        log,
        manager,
        evaluate,
        start,
        start + (cfg.algo.planned_steps(remaining, num_epochs, warmup) if remaining else 0),
        wall0,
        run_dir / BEST_POLICY,
        stop,
    )
    export = lambda params: (
        lambda path, info: export_policy(path, cfg, ppo.policy_network(cfg.algo, params), info)
    )

    def progress(step, metrics, brax_params):
        return run.after(
            start + step,
            metrics,
            tuple(brax_params[:2]),
            lambda: {"params": tuple(brax_params)},
            export(tuple(brax_params)),
        )

    try:
        if not run.done():
            params = ppo.train_ppo(
                env,
                None,
                cfg.algo,
                num_envs=cfg.num_envs,
                total_steps=remaining,
                seed=(cfg.seed + start) % 2**31,
                num_epochs=num_epochs,
                progress_fn=progress,
                restore_params=params,
                max_devices=cfg.devices(),
            )
    finally:
        run.close()
    export(params)(run_dir / "policy.npz", _export_info(run_dir, run.steps))
    return run.steps
