"""Where a policy's episode in OpenSim 4.6 departs from the same episode in C MuJoCo, and why.

    python benchmarks/divergence.py POLICY.npz [--seed 0] [--steps 1000] [--json out.json]

Three comparisons of one deterministic episode (the graded course of ``--seed``), each against
OpenSim 4.6 at accuracy 1e-3 (``--sim opensim``):

- ``closed loop``: the policy in C MuJoCo on the physics its file records (float64, the CPU runner);
- ``open loop``: OpenSim's own excitations, step by step, replayed in C MuJoCo: the physics'
  difference alone, without the policy reacting to it;
- ``OpenSim 1e-4`` (with ``--accuracy-check``): the policy in OpenSim at accuracy 1e-4, how much
  the grader's own integrator error moves the episode.

Each row gives the episodes' distances and steps, the time each compared coordinate departs (its
difference from OpenSim's stays beyond ``--angle-deg`` for pelvis tilt and the six leg angles,
``--cm`` for pelvis x and y, for ``--sustain-s`` in a row: the first push-off's brief lag of a
few degrees, which closes again within 0.1 s, is not a departure), which one departs first and
OpenSim's state there, and the RMS of the angle differences over the first 0.3 s and 1 s. The
comparisons run until the first of the two episodes ends.
Needs the ``reference`` extra (OpenSim 4.6, Python 3.11).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from l2r_jax import run
from l2r_jax.envs.task import CONTROL_DT
from l2r_jax.names import LEG_JOINTS
from l2r_jax.policy import PolicyFileError, load_policy

# raw observation index -> name of the coordinates compared
COORDINATES = {0: "pelvis_tilt", 1: "pelvis_x", 2: "pelvis_y", **{6 + i: j for i, j in enumerate(LEG_JOINTS)}}
TRANSLATIONS = (1, 2)  # pelvis x and y (m); the others are angles (rad)


def episode(policy, env, seed: int) -> dict:
    """The policy's recorded episode (``run.run_episode``) in ``env``."""
    return run.run_episode(policy, env, seed, record=True)


def replay(env, seed: int, actions: np.ndarray) -> np.ndarray:
    """Raw observations (T' + 1, 41) of ``actions`` (T, 18) applied one per control step from the
    reset of ``seed``, until the episode ends."""
    obs = [env.reset(seed=seed)]
    for action in actions:
        new, _, done, _ = env.step(action)
        obs.append(new)
        if done:
            break
    return np.array(obs)


def first_sustained(over: np.ndarray, run: int) -> int | None:
    """The first index of ``run`` True values in a row in ``over``, or None."""
    count = 0
    for i, value in enumerate(over):
        count = count + 1 if value else 0
        if count == run:
            return i - run + 1
    return None


def compare(reference: np.ndarray, other: np.ndarray, angle_deg: float, cm: float, sustain_s: float) -> dict:
    """Departures of ``other``'s raw observations from ``reference``'s (both (T + 1, 41))."""
    n = min(len(reference), len(other))
    diff = other[:n] - reference[:n]
    run = max(1, round(sustain_s / CONTROL_DT))
    departs = {}
    for index, name in COORDINATES.items():
        scale, limit = (100.0, cm) if index in TRANSLATIONS else (np.rad2deg(1.0), angle_deg)
        start = first_sustained(np.abs(diff[:, index]) * scale > limit, run)
        departs[name] = None if start is None else float(start * CONTROL_DT)
    timed = {k: v for k, v in departs.items() if v is not None}
    first = min(timed, key=timed.get) if timed else None
    angles = [i for i in COORDINATES if i not in TRANSLATIONS]
    rms = {
        f"angle_rms_deg_{s:.1f}s": float(
            np.sqrt(np.mean(np.rad2deg(diff[: min(n, round(s / CONTROL_DT) + 1), angles]) ** 2))
        )
        for s in (0.3, 1.0)
    }
    out = {"compared_s": (n - 1) * CONTROL_DT, "departs_s": departs, "first": first, **rms}
    if first is not None:
        step = round(timed[first] / CONTROL_DT)
        out["state_at_first"] = {  # OpenSim's state there: pelvis (m, m/s) and the leg angles (deg)
            "pelvis_x_m": float(reference[step, 1]),
            "pelvis_y_m": float(reference[step, 2]),
            "pelvis_vx_m_s": float(reference[step, 4]),
            **{j: float(np.rad2deg(reference[step, 6 + i])) for i, j in enumerate(LEG_JOINTS)},
        }
    return out


def measure(
    path: str, seed: int, steps: int, angle_deg: float, cm: float, sustain_s: float, accuracy_check: bool
) -> dict:
    policy = load_policy(path)
    settings = {"max_episode_steps": steps}
    opensim = episode(policy, run.make_env(policy, "opensim", **settings), seed)
    reference = opensim["trajectory"]["raw_obs"]
    mujoco_env = run.make_env(policy, **settings)
    runs = {
        "closed loop": episode(policy, mujoco_env, seed)["trajectory"]["raw_obs"],
        "open loop": replay(mujoco_env, seed, opensim["trajectory"]["actions"]),
    }
    if accuracy_check:
        from l2r_jax.opensim.reference import ReferenceEnv

        fine = ReferenceEnv(run.env_config(policy, **settings), accuracy=1e-4)
        runs["OpenSim 1e-4"] = episode(policy, fine, seed)["trajectory"]["raw_obs"]
    rows = {"OpenSim": {"distance_m": opensim["distance_m"], "steps": opensim["steps"]}}
    for name, obs in runs.items():
        rows[name] = {
            "distance_m": float(obs[-1, 1] - obs[0, 1]),
            "steps": len(obs) - 1,
            **compare(reference, obs, angle_deg, cm, sustain_s),
        }
    return {"policy": path, "seed": seed, "physics": policy.env.get("physics", "mujoco"), "rows": rows}


def markdown(result: dict) -> str:
    lines = [
        f"{result['policy']} (physics {result['physics']}, seed {result['seed']})",
        "",
        "| run | m | steps | first to depart (s) | state there | angle RMS 0.3 / 1.0 s (deg) |",
        "|---|---:|---:|---|---|---|",
    ]
    for name, r in result["rows"].items():
        if "departs_s" not in r:
            lines.append(f"| {name} | {r['distance_m']:.2f} | {r['steps']} | (reference) | | |")
            continue
        first = f"{r['first']} at {r['departs_s'][r['first']]:.2f}" if r["first"] else "none"
        s = r.get("state_at_first")
        state = (
            f"x {s['pelvis_x_m']:.2f} m, vx {s['pelvis_vx_m_s']:.2f} m/s, knees "
            f"{s['knee_angle_r']:.0f} / {s['knee_angle_l']:.0f} deg"
            if s
            else ""
        )
        lines.append(
            f"| {name} | {r['distance_m']:.2f} | {r['steps']} | {first} | {state} | "
            f"{r['angle_rms_deg_0.3s']:.2f} / {r['angle_rms_deg_1.0s']:.2f} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("policies", nargs="+", help="exported policy files (.npz)")
    p.add_argument("--seed", type=int, default=0, help="graded course of the episode")
    p.add_argument("--steps", type=int, default=1000, help="control steps (10 ms) at most")
    p.add_argument("--angle-deg", type=float, default=2.0, help="departure of an angle (deg)")
    p.add_argument("--cm", type=float, default=2.0, help="departure of pelvis x or y (cm)")
    p.add_argument("--sustain-s", type=float, default=0.1, help="a departure lasts this long (s)")
    p.add_argument("--accuracy-check", action="store_true", help="also OpenSim at accuracy 1e-4")
    p.add_argument("--json", type=Path, help="write the results here")
    args = p.parse_args(argv)
    results = []
    for path in args.policies:
        try:
            result = measure(
                path, args.seed, args.steps, args.angle_deg, args.cm, args.sustain_s, args.accuracy_check
            )
        except (PolicyFileError, ImportError) as e:
            print(f"divergence.py: {e}")
            return 1
        print(markdown(result), flush=True)
        print()
        results.append(result)
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
