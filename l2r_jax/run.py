"""Run an exported policy on the CPU: plain C MuJoCo (``CpuRunEnv``), numpy forward pass, no JAX;
or, with ``--sim opensim``, in OpenSim 4.6 itself (``ReferenceEnv``, the 2017 env).

    python -m l2r_jax.run policy.npz --episodes 5 --seed 0
    python -m l2r_jax.run policy.npz --difficulty 2 --max-obstacles 10 --video run.mp4 --plot run.png
    python -m l2r_jax.run policy.npz --sim opensim --episodes 8 --jobs 2

Prints one JSON line per episode (``episode``, ``seed``, ``distance_m``: pelvis x progress,
``steps``: control steps of 10 ms, ``score``: sum of rewards, ``fell``, ``difficulty``, ...) and
a final summary line (means, falls, ``action_noise``, ``steps_per_s``: control steps per second of the episodes,
video rendering included). Episode e runs the graded course of seed S + e (``obstacles_2017``).
Difficulty, obstacles, 2017 quirks, frame skip, episode length and physics default to the settings
saved in the policy (``meta["env"]``; a policy that records no physics was trained on "mujoco");
another ``--difficulty`` is allowed and said so on stderr, another ``--physics`` with a warning.
On OpenSim (``--sim opensim``, the ``reference`` extra) episodes run one at a time, or in
``--jobs`` processes; ``--video`` replays the OpenSim coordinates in the MJCF (``PoseReplay``).

Library use: ``make_env(policy)`` and ``run_episode(policy, env, seed, record=True)``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from l2r_jax import render as _render  # first: picks a headless GL backend before mujoco loads
from l2r_jax.envs.cpu_env import CpuRunEnv, step_many
from l2r_jax.envs.task import CONTROL_DT, ENV_CONFIG_BEFORE, PHYSICS, EnvConfig, check_frame_skip
from l2r_jax.envs.transform import N_OBSTACLES_AHEAD, transformed57_one
from l2r_jax.policy import Policy, PolicyFileError, load_policy

BATCH = 64  # episodes in lockstep: the OpenSim-like physics' numpy laws evaluated for all at once
VIDEO_SUFFIXES = (".mp4", ".gif")  # render.open_video's


def env_config(policy: Policy, **settings) -> EnvConfig:
    """The env to run ``policy`` in: its file's settings (``EnvConfig.from_saved`` of ``meta["env"]``:
    a file that records no physics was trained on "mujoco") and observation layout, with the given
    ``settings`` that are not None instead (``difficulty=2``, ...). Raises ValueError naming a bad
    or unknown setting."""
    saved = EnvConfig.from_saved({**policy.env, "obs": policy.obs_layout})
    return dataclasses.replace(saved, **{k: v for k, v in settings.items() if v is not None})


SIMULATORS = ("mujoco", "opensim")  # C MuJoCo (CpuRunEnv), OpenSim 4.6 (ReferenceEnv)


def make_env(policy: Policy, sim: str = "mujoco", **settings):
    """The env of ``env_config(policy, **settings)`` in ``sim``: a ``CpuRunEnv`` ("mujoco": C MuJoCo on
    the config's physics) or a ``ReferenceEnv`` ("opensim": OpenSim 4.6, the 2017 env itself; it
    needs the ``reference`` extra: ImportError saying so)."""
    if sim not in SIMULATORS:
        raise ValueError(f"sim must be one of {SIMULATORS}, got {sim!r}")
    config = env_config(policy, **settings)
    if sim == "opensim":
        from l2r_jax.opensim.reference import ReferenceEnv

        return ReferenceEnv(config)
    return CpuRunEnv(config)


class PoseReplay:
    """A C MuJoCo model that shows an OpenSim episode: ``self(env)`` sets its pose to the
    ``ReferenceEnv``'s coordinates and obstacles (``model.set_pose``, kinematics only) and returns
    itself, with ``model`` and ``data`` as ``render.EpisodeVideo`` reads them from a ``CpuRunEnv``."""

    def __init__(self, n_slots: int):
        from l2r_jax.envs import model as mdl

        self._mdl = mdl
        self.model = mdl.build(n_slots, physics="mujoco")
        self.data = mdl.at_rest(self.model)
        self._obstacle_mocap = mdl.layout(self.model).obstacle_mocap

    def __call__(self, env) -> PoseReplay:
        import mujoco

        self._mdl.set_pose(self.model, self.data, env.coordinates())
        self.data.mocap_pos[self._obstacle_mocap, :2] = env.obstacles[:, :2]
        mujoco.mj_fwdPosition(self.model, self.data)
        return self


def policy_observation(layout: str, raw: np.ndarray, prev_raw: np.ndarray, env: CpuRunEnv) -> np.ndarray:
    """The observation of ``layout`` ("raw41" or "transformed57") from this control step's raw
    observation and the previous one's (equal on an episode's first step)."""
    if layout == "raw41":
        return raw
    if layout == "transformed57":
        return transformed57_one(raw, prev_raw, env.obstacles_ahead(float(raw[1]), N_OBSTACLES_AHEAD))
    raise ValueError(f"unknown observation layout {layout!r}")


def run_episode(
    policy: Policy,
    env: CpuRunEnv,
    seed: int,
    *,
    frame_skip: int | None = None,
    record: bool = False,
    callback: Callable[[CpuRunEnv], None] | None = None,
    action_noise: float = 0.0,
) -> dict[str, Any]:
    """One episode of ``policy`` on the graded course of ``seed``, until a fall or the step limit.

    Each action is repeated ``frame_skip`` control steps (default ``env.config.frame_skip``), stopping
    at the end of the episode, as ``l2r_jax.envs.wrappers.FrameSkip``; transformed57 velocities span
    one control step. ``callback(env)`` runs after the reset and after every control step (e.g. to
    render frames). ``action_noise``: sd of N(0, sd^2) noise added to each new action's excitations
    (the env clips them to [0, 1]), drawn from ``noise_rng(seed)``: an episode's noise depends on
    its seed alone.

    Returns ``seed``, ``distance_m`` (pelvis x progress), ``steps`` (control steps), ``score``
    (sum of rewards), ``fell``, ``truncated`` (step limit), ``nonfinite_sim``, and with ``record``
    ``trajectory``: ``time`` (T+1,) s, ``raw_obs`` (T+1, 41) and ``activations`` (T+1, 18) from
    the reset on, ``actions`` (T, 18) and ``rewards`` (T,) per control step, ``policy_obs``
    (A, obs_size) per agent step.
    """
    return run_episodes(
        policy,
        [env],
        [seed],
        frame_skip=frame_skip,
        record=record,
        callback=callback,
        action_noise=action_noise,
    )[0]


NOISE_STREAM = 0x6E6F697365  # keeps the noise's draws apart from anything else seeded by an episode's seed


def noise_rng(seed: int) -> np.random.Generator:
    """The generator of the action noise of the episode on the graded course of ``seed``."""
    return np.random.default_rng([NOISE_STREAM, seed])


class _Episode:
    """One episode in progress on one env of ``run_episodes``."""

    def __init__(self, policy: Policy, env: CpuRunEnv, seed: int, record: bool, action_noise: float):
        self.seed, self.record = seed, record
        self.noise, self.rng = action_noise, noise_rng(seed) if action_noise > 0 else None
        self.raw = env.reset(seed=seed)
        self.prev, self.x0 = self.raw, self.raw[1]
        self.steps, self.score, self.info, self.repeat, self.action = 0, 0.0, {}, 0, None
        if record:
            self.trace = {
                "raw_obs": [self.raw],
                "actions": [],
                "rewards": [],
                "activations": [env.activations()],
                "policy_obs": [],
            }

    def act(self, policy: Policy, env: CpuRunEnv, frame_skip: int) -> np.ndarray:
        """The action of this control step: a new one from the policy every ``frame_skip`` steps."""
        if self.repeat == 0:
            obs = policy_observation(policy.obs_layout, self.raw, self.prev, env)
            self.action = policy(obs)
            if self.rng is not None:
                self.action = self.action + self.noise * self.rng.standard_normal(np.shape(self.action))
            if self.record:
                self.trace["policy_obs"].append(np.asarray(obs, np.float32))
        self.repeat = (self.repeat + 1) % frame_skip
        return self.action

    def advance(self, env: CpuRunEnv, outcome) -> bool:
        """Take one control step's (obs, reward, done, info); True when the episode ended."""
        new, r, done, self.info = outcome
        self.prev, self.raw = self.raw, new
        self.steps += 1
        self.score += r
        if self.record:
            for key, value in (
                ("raw_obs", new),
                ("actions", self.action),
                ("rewards", r),
                ("activations", env.activations()),
            ):
                self.trace[key].append(value)
        return done

    def result(self) -> dict[str, Any]:
        raw, info = self.raw, self.info
        out = {
            "seed": self.seed,
            "distance_m": float(raw[1] - self.x0),
            "steps": self.steps,
            "score": float(self.score),
            "fell": info["fell"],
            "truncated": info["truncation"],
            "nonfinite_sim": info["nonfinite_sim"],
        }
        if self.record:
            out["trajectory"] = {
                "time": np.arange(self.steps + 1) * CONTROL_DT,
                **{k: np.array(v) for k, v in self.trace.items()},
            }
        return out


def run_episodes(
    policy: Policy,
    envs: list[CpuRunEnv],
    seeds,
    *,
    frame_skip: int | None = None,
    record: bool = False,
    callback: Callable[[CpuRunEnv], None] | None = None,
    action_noise: float = 0.0,
) -> list[dict[str, Any]]:
    """``run_episode`` for each of ``seeds``, ``len(envs)`` at a time in lockstep (each env takes the
    next seed when its episode ends; the OpenSim-like physics' laws are evaluated for all of them at
    once, ``cpu_env.step_many``): the same results, in ``seeds``' order, as one at a time. The envs
    must share one config; the policy acts on each env's observation alone."""
    k = envs[0].config.frame_skip if frame_skip is None else check_frame_skip(frame_skip, "frame_skip")
    pending = list(enumerate(seeds))[::-1]
    running: dict[int, tuple[int, _Episode]] = {}  # env index -> (seed index, episode)
    results: list[dict[str, Any] | None] = [None] * len(pending)
    while pending or running:
        for i, env in enumerate(envs):
            if i not in running and pending:
                index, seed = pending.pop()
                running[i] = (index, _Episode(policy, env, seed, record, action_noise))
                if callback is not None:
                    callback(env)
        order = sorted(running)
        actions = [running[i][1].act(policy, envs[i], k) for i in order]
        stepping = [envs[i] for i in order]
        outcomes = (
            step_many(stepping, actions)
            if isinstance(envs[0], CpuRunEnv)
            else [env.step(a) for env, a in zip(stepping, actions)]
        )
        for i, outcome in zip(order, outcomes):
            index, episode = running[i]
            done = episode.advance(envs[i], outcome)
            if callback is not None:
                callback(envs[i])
            if done:
                results[index] = episode.result()
                del running[i]
    return results


_WORKER: dict[str, Any] = {}  # an opensim_episodes worker process's policy and env


def _start_worker(policy_path: str, action_noise: float, settings: dict) -> None:
    _WORKER["policy"] = policy = load_policy(policy_path)
    _WORKER["env"] = make_env(policy, "opensim", **settings)
    _WORKER["action_noise"] = action_noise


def _worker_episode(seed: int) -> dict[str, Any]:
    return run_episode(_WORKER["policy"], _WORKER["env"], seed, action_noise=_WORKER["action_noise"])


def opensim_episodes(
    policy_path: str, seeds, jobs: int, env=None, action_noise: float = 0.0, **settings
) -> list[dict[str, Any]]:
    """``run_episode`` in OpenSim (``ReferenceEnv``) for each of ``seeds``, in ``jobs`` processes at
    once (each loads the policy file and builds its env of ``settings``); results in ``seeds``'
    order. With ``jobs=1`` they run here, in ``env`` if given."""
    seeds = list(seeds)
    if jobs == 1 or len(seeds) < 2:
        policy = load_policy(policy_path)
        env = env if env is not None else make_env(policy, "opensim", **settings)
        return [run_episode(policy, env, s, action_noise=action_noise) for s in seeds]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(
        min(jobs, len(seeds)),
        mp_context=multiprocessing.get_context("spawn"),  # no OpenSim state shared with this process
        initializer=_start_worker,
        initargs=(str(policy_path), action_noise, settings),
    ) as pool:
        return list(pool.map(_worker_episode, seeds))


def plot_suffixes() -> tuple[str, ...]:
    """The suffixes of the files ``render.plot_episode`` can write (matplotlib's formats), .png first."""
    from matplotlib.backend_bases import FigureCanvasBase

    suffixes = ("." + k for k in FigureCanvasBase.get_supported_filetypes())
    return tuple(sorted(suffixes, key=lambda s: (s != ".png", s)))


def output_problem(path, suffixes: tuple[str, ...]) -> str | None:
    """Why the file ``path`` cannot be written, before an episode runs for it: a suffix not in
    ``suffixes``, no such folder, a folder at ``path``, a file there that is read-only, or a folder
    this process cannot create a file in (tried: a temporary file, removed); None when it can."""
    target = Path(path)
    if not target.name.lower().endswith(suffixes):
        return "must end in " + (" or ".join(suffixes) if len(suffixes) < 3 else ", ".join(suffixes))
    folder = target.resolve().parent
    if not folder.is_dir():
        return f"no folder {folder}"
    if target.is_dir():
        return "is a folder"
    if target.exists() and not os.access(target, os.W_OK):
        return "is not writable"
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".l2r_jax-write-test-"):
            pass
    except OSError as e:
        return f"cannot write in folder {folder}: {e.strerror or e}"
    return None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m l2r_jax.run", description=__doc__.splitlines()[0])
    p.add_argument("policy", help="exported policy file (.npz, l2r_jax.policy format)")
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--seed", type=int, default=0, help="episode e runs the graded course of seed S + e")
    p.add_argument("--difficulty", type=int, choices=(0, 1, 2), help="default: the policy's")
    p.add_argument("--max-obstacles", type=int, help="default: the policy's")
    p.add_argument(
        "--max-episode-steps", type=int, help="control steps (10 ms); default: the policy's, else 1000"
    )
    p.add_argument(
        "--physics",
        choices=PHYSICS,
        help=f"default: the policy's (its file's env.physics; {ENV_CONFIG_BEFORE['physics']!r} if it records none)",
    )
    p.add_argument(
        "--sim",
        choices=SIMULATORS,
        default="mujoco",
        help="mujoco: C MuJoCo on the policy's physics (default); opensim: OpenSim 4.6, the 2017 env "
        "itself (needs the reference extra)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="with --sim opensim: episodes run in this many processes at once (default 1)",
    )
    p.add_argument(
        "--action-noise",
        type=float,
        default=0.0,
        help="sd of Gaussian noise on each action's excitations, drawn from the episode's seed (default 0: none)",
    )
    p.add_argument("--video", help="render the first episode to this .mp4 or .gif")
    p.add_argument("--plot", help="plot the first episode's joint angles and muscle activations to this .png")
    p.add_argument(
        "--batch",
        type=int,
        default=BATCH,
        help=f"episodes run side by side, in lockstep (default {BATCH}; the results are the same)",
    )
    p.add_argument(
        "--render-every",
        type=int,
        default=2,
        help="control steps per video frame (default 2: 50 frames per simulated second)",
    )
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=360)
    return p


def _fail(message: str) -> int:
    print("error: " + " ".join(message.split()), file=sys.stderr)  # one line
    return 2


def main(argv=None) -> int:
    p = _parser()
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error("--episodes must be >= 1")
    if args.render_every < 1:
        p.error("--render-every must be >= 1")
    if args.batch < 1:
        p.error("--batch must be >= 1")
    if args.jobs < 1:
        p.error("--jobs must be >= 1")
    if not 0 <= args.action_noise <= 1:  # excitations are in [0, 1]; also refuses nan
        p.error(f"--action-noise must be in [0, 1], got {args.action_noise}")
    if args.sim == "opensim" and args.physics is not None:
        p.error("--physics chooses l2r_jax's physics (--sim mujoco); --sim opensim is OpenSim's own")
    if args.sim == "mujoco" and args.jobs != 1:
        p.error("--jobs is for --sim opensim; --sim mujoco runs --batch episodes side by side")
    for flag, path, suffixes in (("--video", args.video, VIDEO_SUFFIXES), ("--plot", args.plot, None)):
        problem = path is not None and output_problem(path, suffixes or plot_suffixes())
        if problem:
            return _fail(f"{flag} {path}: {problem}")
    try:
        policy = load_policy(args.policy)
    except PolicyFileError as e:
        return _fail(f"invalid policy file {e}")
    except OSError as e:
        return _fail(f"cannot read policy file {args.policy}: {e.strerror or e}")
    settings = dict(
        difficulty=args.difficulty,
        max_obstacles=args.max_obstacles,
        max_episode_steps=args.max_episode_steps,
        physics=args.physics,
    )
    try:
        env = make_env(policy, args.sim, **settings)
    except ValueError as e:
        return _fail(f"{args.policy}: {e}")
    except ImportError as e:
        return _fail(f"--sim opensim: {e}")
    trained_on = env_config(policy).physics
    if args.sim == "mujoco" and env.config.physics != trained_on:
        print(
            f"warning: running on the {env.config.physics} physics a policy trained on the "
            f"{trained_on} physics: distances are not comparable",
            file=sys.stderr,
        )
    policy_difficulty = policy.env.get("difficulty")
    if args.difficulty is not None and policy_difficulty is not None and args.difficulty != policy_difficulty:
        print(
            f"note: running at difficulty {args.difficulty}; the policy was trained at difficulty "
            f"{policy_difficulty}",
            file=sys.stderr,
        )
    video = callback = None
    if args.video:
        view = PoseReplay(env.n_slots) if args.sim == "opensim" else None
        try:
            video = _render.EpisodeVideo(
                env.model if view is None else view.model,
                args.video,
                every=args.render_every,
                width=args.width,
                height=args.height,
            )
        except (_render.RenderUnavailable, ValueError, OSError) as e:
            return _fail(f"cannot write video {args.video}: {e}")
        callback = video if view is None else (lambda e: video(view(e)))
    results, wall = [], 0.0

    def report(e: int, out: dict) -> None:
        row = {
            "episode": e,
            "seed": out.pop("seed"),
            "distance_m": out.pop("distance_m"),
            "steps": out.pop("steps"),
            "score": out.pop("score"),
            "fell": out.pop("fell"),
            "difficulty": env.config.difficulty,
            **out,
        }
        print(json.dumps(row), flush=True)
        results.append(row)

    try:
        first = 0
        if video is not None or args.plot is not None:  # the first episode alone, recorded or rendered
            t0 = time.perf_counter()
            out = run_episode(
                policy,
                env,
                args.seed,
                record=args.plot is not None,
                callback=callback,
                action_noise=args.action_noise,
            )
            wall += time.perf_counter() - t0
            if video is not None:
                video.close()
                out["video_frames"] = video.frames
            trajectory = out.pop("trajectory", None)
            if trajectory is not None:
                _render.plot_episode(trajectory, args.plot, title=f"{args.policy}, seed {args.seed}")
            report(0, out)
            first = 1
        seeds = [args.seed + e for e in range(first, args.episodes)]
        t0 = time.perf_counter()
        if args.sim == "opensim":
            outs = opensim_episodes(args.policy, seeds, args.jobs, env, args.action_noise, **settings)
        else:
            side_by_side = min(args.batch, len(seeds))
            envs = [env] + [make_env(policy, **settings) for _ in range(side_by_side - 1)]
            outs = run_episodes(policy, envs, seeds, action_noise=args.action_noise) if seeds else []
        wall += time.perf_counter() - t0
        for e, out in enumerate(outs, start=first):
            report(e, out)
    finally:
        if video is not None:
            video.close()
    dist = np.array([r["distance_m"] for r in results])
    total_steps = sum(r["steps"] for r in results)
    summary = {
        "summary": True,
        "episodes": len(results),
        "seed": args.seed,
        "difficulty": env.config.difficulty,
        "policy_difficulty": policy_difficulty,
        "max_obstacles": env.config.max_obstacles,
        "frame_skip": env.config.frame_skip,
        "obs_layout": policy.obs_layout,
        "sim": args.sim,
        "physics": env.config.physics if args.sim == "mujoco" else None,
        "physics_trained_on": trained_on,
        "action_noise": args.action_noise,
        "mean_distance_m": float(dist.mean()),
        "std_distance_m": float(dist.std()),
        "mean_steps": total_steps / len(results),
        "mean_score": float(np.mean([r["score"] for r in results])),
        "falls": sum(r["fell"] for r in results),
        "wall_s": round(wall, 3),
        "steps_per_s": round(total_steps / wall, 1) if wall > 0 else None,
    }
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
