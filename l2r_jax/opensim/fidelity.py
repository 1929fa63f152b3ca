"""Fidelity of both physics against the original simulator, OpenSim 4.6: a measured report.

    python -m l2r_jax.fidelity --out fidelity/          # needs pip install -e ".[reference]"

Writes ``fidelity.json``, ``summary.md`` and PNG plots. Each ``EnvConfig.physics`` ("opensim",
the default: ``l2r_jax.physics.step``; "mujoco": MuJoCo's own muscles and contacts) runs in C MuJoCo
(``CpuRunEnv``, float64; MJX follows it, tests) against ``l2r_jax.opensim.reference``: ``ReferenceEnv``
with the 2017 semantics (a new Manager per 10 ms step, Runge-Kutta-Merson at ``--accuracy``,
default 1e-3, the 2017 reset without muscle equilibration) and its statics. Measures, with the
targets of ``TARGETS``:

1. open-loop replays from the 2017 reset of ``PATTERNS`` (constant excitations 0, 0.2, 0.5, 1;
   random ones redrawn every 10 ms, 3 seeds): RMS error of the 7 angles (pelvis tilt and the six
   joints, deg) over 0.3 s and over 1.0 s, or until the first of the two falls; RMS error of the
   pelvis translation (cm); fall times and pelvis x at the fall; highest pelvis height;
2. standing at the default pose: the vertical force on each of the four foot spheres;
3. each right-leg muscle alone (``reference.muscle_response``: OpenSim's Thelen2003Muscle built
   alone, from equilibrium): tendon force and fiber length over a step-up/step-down excitation at
   the default pose's path length, and over a 2 Hz, 1 cm sinusoidal path length at excitation
   0.5, each physics integrating its own muscle at its own physics step;
4. moment arms of every muscle about every joint it crosses over a grid of the ligaments' ranges
   (the polynomial paths of "opensim", the MuJoCo tendons of "mujoco");
5. ligament torques (both physics share the law).

Speed is ``benchmarks/throughput.py``'s (``--opensim-steps`` times OpenSim too).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import mujoco
import numpy as np

from l2r_jax.envs import model as mdl
from l2r_jax.envs.cpu_env import CpuRunEnv
from l2r_jax.envs.task import CONTROL_DT, FALL_HEIGHT, PHYSICS
from l2r_jax.names import FOOT_SPHERES, LEG_JOINTS, MUSCLE_NAMES
from l2r_jax.opensim import pathfit
from l2r_jax.physics import muscle as thelen
from l2r_jax.physics import paths as pth

TARGETS = {  # the physics issue's targets (opensim physics); "max" quantities, "rel" per reference
    "angle_rms_deg_0.3s": 2.0,
    "angle_rms_deg_1.0s": 5.0,
    "zero_fall_time_s": 0.03,
    "zero_fall_x_m": 0.02,
    "half_peak_height_m": 0.01,
    "standing_sphere_force_rel": 0.05,
    "muscle_force_rms_per_fmax": 0.01,
    "muscle_fiber_rms_per_lopt": 0.01,
}
REPLAY_SECONDS = 1.5  # every pattern falls in OpenSim within 1.3 s
ANGLES = [0, 6, 7, 8, 9, 10, 11]  # observation indices: pelvis tilt, then LEG_JOINTS
GRID = 7  # poses per crossed joint for the moment arms
MUSCLE_SECONDS = 0.5  # each muscle alone, sampled every control step
STEP_EXCITATION = [(0.0, 0.05), (0.1, 1.0), (0.3, 0.0)]  # (time s, excitation): held from the default 0.05
SINE = (0.01, 2.0, 0.5)  # path-length amplitude (m), frequency (Hz), excitation


def patterns():
    """name -> function(step, rng) -> (18,) excitations."""
    return {
        **{f"constant {c:g}": (lambda t, rng, c=c: np.full(18, float(c))) for c in (0, 0.2, 0.5, 1)},
        **{f"random seed {s}": (lambda t, rng: rng.uniform(0, 1, 18)) for s in range(3)},
    }


def _seed(name: str) -> int:
    return int(name.rsplit(" ", 1)[1]) if name.startswith("random") else 0


def replay(env, pattern, seed: int, steps: int) -> dict:
    """Observations (T + 1, 41) from the reset (no obstacles) until the fall or ``steps``, and the fall time (s)."""
    obs = env.reset(obstacles=np.zeros((0, 3)))
    rng = np.random.default_rng(seed)
    trace, fall = [obs], None
    for t in range(steps):
        obs, _, done, _ = env.step(pattern(t, rng))
        trace.append(obs)
        if obs[2] < FALL_HEIGHT:
            fall = (t + 1) * CONTROL_DT
        if done:
            break
    return {"obs": np.array(trace), "fall_s": fall}


def compare_replays(ref: dict, ours: dict) -> dict:
    """Errors of a replay ``ours`` against OpenSim's ``ref`` (``replay`` outputs)."""
    a, b = ours["obs"], ref["obs"]
    n = min(len(a), len(b))  # until the first of the two falls
    angles = np.rad2deg(a[:n, ANGLES] - b[:n, ANGLES])
    translation = 100 * (a[:n, 1:3] - b[:n, 1:3])
    out = {
        f"angle_rms_deg_{s:.1f}s": float(np.sqrt(np.mean(angles[: min(n, round(s / CONTROL_DT) + 1)] ** 2)))
        for s in (0.3, 1.0)
    }
    return {
        **out,
        "pelvis_xy_rms_cm_1.0s": float(np.sqrt(np.mean(translation[: min(n, 101)] ** 2))),
        "compared_s": (n - 1) * CONTROL_DT,
        "fall_s": ours["fall_s"],
        "fall_x_m": float(a[-1, 1]) if ours["fall_s"] else None,
        "peak_height_m": float(a[:, 2].max()),
    }


def measure_replays(ref_env, envs: dict) -> tuple[dict, dict]:
    """({pattern: {"opensim_reference": ..., physics: errors}}, traces for the plots)."""
    steps = round(REPLAY_SECONDS / CONTROL_DT)
    out, traces = {}, {}
    for name, pattern in patterns().items():
        ref = replay(ref_env, pattern, _seed(name), steps)
        row = {
            "reference": {
                "fall_s": ref["fall_s"],
                "fall_x_m": float(ref["obs"][-1, 1]) if ref["fall_s"] else None,
                "peak_height_m": float(ref["obs"][:, 2].max()),
            }
        }
        traces[name] = {"reference": ref["obs"]}
        for physics, env in envs.items():
            ours = replay(env, pattern, _seed(name), steps)
            row[physics] = compare_replays(ref, ours)
            traces[name][physics] = ours["obs"]
        out[name] = row
    return out, traces


def measure_standing(statics, envs: dict) -> dict:
    """Vertical force (N) on each foot sphere at the default pose at rest: OpenSim's and each physics'."""
    ref = statics.standing_contact()
    out = {
        "reference": {
            f"{side}_{part}": float(ref[side]["force"][i])
            for side in "rl"
            for i, part in enumerate(("heel", "toe"))
        }
    }
    for physics, env in envs.items():
        env.reset(obstacles=np.zeros((0, 3)))
        if physics == "opensim":
            forces = dict(zip(FOOT_SPHERES, env.stepper.ground_forces(env.data).tolist()))
        else:
            m, d = env.model, env.data
            forces, wrench = {}, np.zeros(6)
            for i in range(d.ncon):
                mujoco.mj_contactForce(m, d, i, wrench)
                forces[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, d.contact[i].geom2)] = float(wrench[0])
        out[physics] = {name: forces.get(name, 0.0) for name in FOOT_SPHERES}
    return out


def _mujoco_muscle_alone(m: mujoco.MjModel, actuator: int, lengths, excitations, steps_per_sample: int):
    """Tendon force (N) of a MuJoCo muscle actuator alone at tendon lengths (m) per physics step,
    excitations per physics step; MuJoCo's activation dynamics by Euler at the model's timestep."""
    h, lr = m.opt.timestep, m.actuator_lengthrange[actuator]
    gain, bias, dyn = (
        m.actuator_gainprm[actuator, :9],
        m.actuator_biasprm[actuator, :9],
        m.actuator_dynprm[actuator, :3],
    )
    act, out = 0.05, []
    for k, (length, u) in enumerate(zip(lengths, excitations)):
        act = float(
            np.clip(act + h * mujoco.mju_muscleDynamics(float(np.clip(u, 0.01, 1.0)), act, dyn), 0.0, 1.0)
        )
        velocity = (length - lengths[k - 1]) / h if k else 0.0
        force = mujoco.mju_muscleGain(length, velocity, lr, 0.0, gain) * act + mujoco.mju_muscleBias(
            length, lr, 0.0, bias
        )
        if (k + 1) % steps_per_sample == 0:
            out.append(-force)
    return np.array(out)


def measure_muscles_alone(statics, envs: dict) -> dict:
    """Each right-leg muscle alone against OpenSim's (module doc, item 3), at OpenSim's path length
    of the default pose: RMS tendon force error per F_max and, for the opensim physics (MuJoCo's
    rigid tendon has no fiber state), RMS fiber length error per l_opt."""
    from l2r_jax.opensim.reference import muscle_response
    from l2r_jax.physics.step import Physics

    m = mdl.build(0)
    p, h = Physics.from_model(m).muscles, m.opt.timestep
    n_sub = round(CONTROL_DT / h)
    times = np.arange(1, round(MUSCLE_SECONDS / CONTROL_DT) + 1) * CONTROL_DT
    t = np.arange(1, len(times) * n_sub + 1) * h  # the ends of the physics steps
    legacy = envs.get("mujoco")
    if legacy is not None:
        legacy.reset(obstacles=np.zeros((0, 3)))
    out = {}
    for i, name in enumerate(MUSCLE_NAMES[:9]):
        one = thelen.Thelen2003.from_rows(p.rows()[i : i + 1])
        offset = float(statics.path_lengths(name, {}))
        row = {}
        for run, (steps, amplitude, frequency) in {
            "step": (STEP_EXCITATION, 0.0, 0.0),
            "sine": ([(0.0, SINE[2])], SINE[0], SINE[1]),
        }.items():
            ref = muscle_response(name, times, steps, offset, amplitude, frequency)
            change = amplitude * np.sin(2 * np.pi * frequency * t)
            u = np.array([_excitation_at(steps, tk - h) for tk in t])
            force, fiber = _thelen_alone(
                one, offset + change, u, h, ref["fiber_length0"], ref["activation0"], n_sub
            )
            fmax, lopt = p.max_isometric_force[i], p.optimal_fiber_length[i]
            row[run] = {
                "reference_peak_force_N": float(ref["tendon_force"].max()),
                "opensim": {
                    "force_rms_per_fmax": float(np.sqrt(np.mean((force - ref["tendon_force"]) ** 2)) / fmax),
                    "fiber_rms_per_lopt": float(np.sqrt(np.mean((fiber - ref["fiber_length"]) ** 2)) / lopt),
                },
            }
            if legacy is not None:
                actuator = mujoco.mj_name2id(legacy.model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
                lengths = (
                    float(legacy.data.actuator_length[actuator]) + change
                )  # MuJoCo's tendon at the same pose
                mj_force = _mujoco_muscle_alone(legacy.model, actuator, lengths, u, n_sub)
                row[run]["mujoco"] = {
                    "force_rms_per_fmax": float(
                        np.sqrt(np.mean((mj_force - ref["tendon_force"]) ** 2)) / fmax
                    )
                }
        out[name] = row
    return out


def _excitation_at(steps, t: float) -> float:
    value = steps[0][1]
    for start, u in steps:
        if t >= start - 1e-12:
            value = u
    return value


def _thelen_alone(
    p: thelen.Thelen2003,
    lengths,
    excitations,
    h: float,
    fiber0: float,
    activation0: float,
    steps_per_sample: int,
):
    """(tendon force (N), fiber length (m)) of one muscle advanced as the physics steps do
    (``physics.advance_muscles``) at path lengths and excitations per physics step, sampled every
    ``steps_per_sample`` steps."""
    from l2r_jax.physics.step import NEWTON_ITERATIONS, advance_muscles

    a, fiber, velocity = np.array([activation0]), np.array([fiber0]), np.zeros(1)
    force, fibers = [], []
    for k, (length, u) in enumerate(zip(lengths, excitations)):
        a, fiber, velocity = advance_muscles(
            np, p, u, a, fiber, velocity, np.array([length]), h, NEWTON_ITERATIONS
        )
        if (k + 1) % steps_per_sample == 0:
            force.append(thelen.tendon_force(np, p, fiber, np.array([length]))[0])
            fibers.append(fiber[0])
    return np.array(force), np.array(fibers)


def measure_moment_arms(statics, model, envs: dict) -> dict:
    """{physics: {muscle: {coordinate: RMS and max error / peak}}} against OpenSim's moment arms."""
    from l2r_jax.opensim import convert

    out = {physics: {} for physics in envs}
    for mus in model.muscles:
        coords = pathfit.crossed_coordinates(model, mus)
        q = convert.pose_grid(model, coords, GRID)
        ref = statics.moment_arms(mus.name, q)
        for physics, env in envs.items():
            if physics == "opensim":
                leg = np.zeros((len(q[coords[0]]), len(LEG_JOINTS)))
                for c in coords:
                    leg[:, LEG_JOINTS.index(c)] = q[c]
                phys = env.stepper.physics
                _, arms = pth.lengths_and_arms(np, phys.paths, leg)
                i = MUSCLE_NAMES.index(mus.name)
                ours = {
                    c: arms[:, i, list(phys.paths.variable[i]).index(LEG_JOINTS.index(c))] for c in coords
                }
            else:
                tendon = env.model.actuator(mus.name).trnid[0]
                h = 1e-5
                ours = {}
                for c in coords:
                    up, down = {**q, c: q[c] + h}, {**q, c: q[c] - h}
                    ours[c] = -(
                        convert.mujoco_path_lengths(env.model, up)[:, tendon]
                        - convert.mujoco_path_lengths(env.model, down)[:, tendon]
                    ) / (2 * h)
            out[physics][mus.name] = {}
            for c in coords:
                peak, err = np.abs(ref[c]).max(), ours[c] - ref[c]
                out[physics][mus.name][c] = {
                    "rms_rel": float(np.sqrt(np.mean(err**2)) / peak),
                    "max_rel": float(np.abs(err).max() / peak),
                    "peak_m": float(peak),
                }
    return out


def measure_ligaments(statics, lay: mdl.Layout) -> dict:
    """Max |error| (N m) of ``model.ligament_torques`` over each joint's range +- 20 deg, 0 and 1 rad/s."""
    out = {}
    for i, c in enumerate(LEG_JOINTS):
        _, lo, hi = lay.ligament_params[i, :3]
        q = np.linspace(lo - np.deg2rad(20), hi + np.deg2rad(20), 61)
        worst = 0.0
        for speed in (0.0, 1.0):
            qd = np.full_like(q, speed)
            ours = mdl.ligament_torques(
                np, np.repeat(q[:, None], 6, 1), np.repeat(qd[:, None], 6, 1), lay.ligament_params
            )[:, i]
            worst = max(worst, float(np.abs(ours - statics.ligament_torques(c, q, qd)).max()))
        out[c] = {"max_abs_error_Nm": worst}
    return out


def worst(rows: dict, key: str):
    """(name, value) of the largest ``key`` among ``rows`` (name -> dict)."""
    return max(
        ((name, row[key]) for name, row in rows.items() if row.get(key) is not None), key=lambda kv: kv[1]
    )


def table(report: dict) -> list[dict]:
    """The summary's rows: measure, target, then per physics (value, met)."""
    rp, st = report["replays"], report["statics"]
    rows = []

    def row(measure, target, values, fmt):
        rows.append({"measure": measure, "target": target, "values": values, "fmt": fmt})

    for key, target in (
        ("angle_rms_deg_0.3s", TARGETS["angle_rms_deg_0.3s"]),
        ("angle_rms_deg_1.0s", TARGETS["angle_rms_deg_1.0s"]),
    ):
        row(
            f"open-loop angles, RMS over {key[-4:-1]} s (worst pattern, deg)",
            target,
            {ph: worst({n: r[ph] for n, r in rp.items()}, key) for ph in report["physics"]},
            "{:.2f}",
        )
    zero = rp["constant 0"]
    row(
        "zero excitation: fall time error (s)",
        TARGETS["zero_fall_time_s"],
        {
            ph: ("constant 0", abs((zero[ph]["fall_s"] or np.inf) - zero["reference"]["fall_s"]))
            for ph in report["physics"]
        },
        "{:.2f}",
    )
    row(
        "zero excitation: pelvis x at the fall, error (m)",
        TARGETS["zero_fall_x_m"],
        {
            ph: (
                "constant 0",
                abs(
                    (zero[ph]["fall_x_m"] if zero[ph]["fall_x_m"] is not None else np.inf)
                    - zero["reference"]["fall_x_m"]
                ),
            )
            for ph in report["physics"]
        },
        "{:.3f}",
    )
    half = rp["constant 0.5"]
    row(
        "constant 0.5: highest pelvis height, error (m)",
        TARGETS["half_peak_height_m"],
        {
            ph: ("constant 0.5", abs(half[ph]["peak_height_m"] - half["reference"]["peak_height_m"]))
            for ph in report["physics"]
        },
        "{:.4f}",
    )
    stand = st["standing"]
    row(
        "standing: vertical force per sphere, worst relative error",
        TARGETS["standing_sphere_force_rel"],
        {
            ph: worst(
                {
                    s: {"e": abs(stand[ph][s] - stand["reference"][s]) / stand["reference"][s]}
                    for s in FOOT_SPHERES
                },
                "e",
            )
            for ph in report["physics"]
        },
        "{:.1%}",
    )
    alone = report["muscles_alone"]
    row(
        "each muscle alone: tendon force RMS / F_max (worst muscle and run)",
        TARGETS["muscle_force_rms_per_fmax"],
        {
            ph: worst(
                {f"{m} {run}": r[run][ph] for m, r in alone.items() for run in r if ph in r[run]},
                "force_rms_per_fmax",
            )
            for ph in report["physics"]
        },
        "{:.2%}",
    )
    row(
        "each muscle alone: fiber length RMS / l_opt (worst)",
        TARGETS["muscle_fiber_rms_per_lopt"],
        {
            ph: worst({f"{m} {run}": r[run][ph] for m, r in alone.items() for run in r}, "fiber_rms_per_lopt")
            if ph == "opensim"
            else None
            for ph in report["physics"]
        },
        "{:.2%}",
    )
    row(
        "moment arm RMS error / peak (worst muscle and joint)",
        None,
        {
            ph: worst(
                {f"{m} / {c}": v for m, r in st["moment_arms"][ph].items() for c, v in r.items()}, "rms_rel"
            )
            for ph in report["physics"]
        },
        "{:.1%}",
    )
    return rows


def summary(report: dict) -> str:
    physics = report["physics"]
    lines = [
        f"# Fidelity against OpenSim 4.6 (2017 semantics, accuracy {report['accuracy']:g})",
        "",
        "C MuJoCo, float64, one thread. Angles: pelvis tilt and the six joints.",
        "",
        "| measure | target | " + " | ".join(physics) + " |",
        "|---|---|" + "---|" * len(physics),
    ]
    for r in table(report):
        cells = []
        for ph in physics:
            value = r["values"][ph]
            if value is None:
                cells.append("-")
                continue
            name, v = value
            met = "" if r["target"] is None else (" met" if v <= r["target"] else " **missed**")
            cells.append(f"{r['fmt'].format(v)}{met} ({name})")
        target = "" if r["target"] is None else r["fmt"].format(r["target"])
        lines.append(f"| {r['measure']} | {target} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Open-loop replays from the 2017 reset",
        "",
        "| pattern | physics | angles RMS 0.3 s (deg) | 1.0 s (deg) | pelvis x, y RMS 1.0 s (cm) | fall (s) | "
        "x at fall (m) | highest pelvis (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in report["replays"].items():
        ref = row["reference"]
        fall = lambda r: (
            (f"{r['fall_s']:.2f}", f"{r['fall_x_m']:.3f}") if r["fall_s"] is not None else ("-", "-")
        )
        lines.append(f"| {name} | OpenSim | | | | {' | '.join(fall(ref))} | {ref['peak_height_m']:.4f} |")
        for ph in physics:
            r = row[ph]
            lines.append(
                f"| | {ph} | {r['angle_rms_deg_0.3s']:.2f} | {r['angle_rms_deg_1.0s']:.2f} | "
                f"{r['pelvis_xy_rms_cm_1.0s']:.2f} | {' | '.join(fall(r))} | {r['peak_height_m']:.4f} |"
            )
    stand = report["statics"]["standing"]
    lines += [
        "",
        "## Standing at the default pose: vertical force per sphere (N)",
        "",
        "| sphere | OpenSim | " + " | ".join(physics) + " |",
        "|---|---|" + "---|" * len(physics),
    ]
    lines += [
        f"| {s} | {stand['reference'][s]:.1f} | " + " | ".join(f"{stand[ph][s]:.1f}" for ph in physics) + " |"
        for s in FOOT_SPHERES
    ]
    lines += [
        "",
        "## Each muscle alone (right leg): RMS error of the tendon force / F_max",
        "",
        "| muscle | run | peak force OpenSim (N) | "
        + " | ".join(physics)
        + " | fiber length RMS / l_opt (opensim) |",
        "|---|---|---|" + "---|" * (len(physics) + 1),
    ]
    for name, row in report["muscles_alone"].items():
        for run, r in row.items():
            cells = " | ".join(f"{r[ph]['force_rms_per_fmax']:.2%}" if ph in r else "-" for ph in physics)
            lines.append(
                f"| {name} | {run} | {r['reference_peak_force_N']:.0f} | {cells} | "
                f"{r['opensim']['fiber_rms_per_lopt']:.2%} |"
            )
    arms = report["statics"]["moment_arms"]
    lines += [
        "",
        "## Moment arms (right leg): RMS / max error relative to the peak",
        "",
        "| muscle | joint | peak (m) | " + " | ".join(physics) + " |",
        "|---|---|---|" + "---|" * len(physics),
    ]
    first = arms[physics[0]]
    for mus, row in first.items():
        if mus.endswith("_r"):
            for c, v in row.items():
                cells = " | ".join(
                    f"{arms[ph][mus][c]['rms_rel']:.1%} / {arms[ph][mus][c]['max_rel']:.1%}" for ph in physics
                )
                lines.append(f"| {mus} | {c} | {v['peak_m']:.4f} | {cells} |")
    lig = max(v["max_abs_error_Nm"] for v in report["statics"]["ligaments"].values())
    lines += ["", f"Ligament torques (both physics): max abs error {lig:.1e} N m."]
    return "\n".join(lines) + "\n"


def plot(report: dict, traces: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {
        "reference": ("k-", "OpenSim 4.6"),
        "opensim": ("C0--", "l2r_jax, opensim physics"),
        "mujoco": ("C1:", "l2r_jax, mujoco physics"),
    }
    labels = ["pelvis_tilt", *LEG_JOINTS[:3]]
    for name, runs in traces.items():
        fig, axes = plt.subplots(2, 3, figsize=(14, 6.5), sharex=True)
        for ax, col, label in zip(axes.flat, [0, 6, 7, 8, 2, 1], labels + ["pelvis_ty (m)", "pelvis_tx (m)"]):
            for key, obs in runs.items():
                style, legend = styles[key]
                t = np.arange(len(obs)) * CONTROL_DT
                ax.plot(t, obs[:, col] if col in (1, 2) else np.rad2deg(obs[:, col]), style, label=legend)
            ax.set_title(label + ("" if col in (1, 2) else " (deg)"))
        axes.flat[0].legend(fontsize=8)
        for ax in axes[1]:
            ax.set_xlabel("time (s)")
        fig.suptitle(f"open loop from the 2017 reset, {name}")
        fig.tight_layout()
        fig.savefig(out / f"replay_{name.replace(' ', '_')}.png", dpi=80)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    for key, obs in traces["constant 0"].items():
        style, legend = styles[key]
        ax.plot(np.arange(len(obs)) * CONTROL_DT, obs[:, 2], style, label=legend)
    ax.axhline(FALL_HEIGHT, color="r", lw=0.8, ls=":")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("pelvis height (m)")
    ax.set_title("zero excitation: the fall")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "zero_excitation_fall.png", dpi=80)
    plt.close(fig)
    stand = report["statics"]["standing"]
    fig, ax = plt.subplots(figsize=(8, 4))
    width = 0.8 / (1 + len(report["physics"]))
    for j, key in enumerate(["reference", *report["physics"]]):
        ax.bar(np.arange(4) + j * width, [stand[key][s] for s in FOOT_SPHERES], width, label=styles[key][1])
    ax.set_xticks(np.arange(4) + width, FOOT_SPHERES)
    ax.set_ylabel("vertical force at rest (N)")
    ax.set_title("standing at the default pose")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "standing_sphere_forces.png", dpi=80)
    plt.close(fig)


def run(out: Path, accuracy: float = 1e-3, physics=PHYSICS) -> dict:
    from l2r_jax.opensim import original, osim
    from l2r_jax.opensim.reference import OsimStatics, ReferenceEnv

    out.mkdir(parents=True, exist_ok=True)
    ref = ReferenceEnv(accuracy=accuracy)
    envs = {ph: CpuRunEnv(physics=ph) for ph in physics}
    obs_ref = ref.reset(obstacles=np.zeros((0, 3)))
    statics, model = OsimStatics(), osim.load(original.fetch())
    report = {
        "accuracy": accuracy,
        "physics": list(physics),
        "targets": TARGETS,
        "reset": {
            ph: float(np.abs(env.reset(obstacles=np.zeros((0, 3))) - obs_ref).max())
            for ph, env in envs.items()
        },
    }
    report["replays"], traces = measure_replays(ref, envs)
    report["statics"] = {
        "standing": measure_standing(statics, envs),
        "moment_arms": measure_moment_arms(statics, model, envs),
        "ligaments": measure_ligaments(statics, next(iter(envs.values())).layout),
    }
    report["muscles_alone"] = measure_muscles_alone(statics, envs)
    (out / "fidelity.json").write_text(json.dumps(report, indent=2))
    (out / "summary.md").write_text(summary(report))
    plot(report, traces, out)
    return report


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path, help="folder for fidelity.json, summary.md, PNGs")
    p.add_argument("--accuracy", type=float, default=1e-3, help="OpenSim integrator accuracy (2017: 1e-3)")
    p.add_argument("--physics", nargs="+", choices=PHYSICS, default=list(PHYSICS))
    args = p.parse_args(argv)
    if args.accuracy <= 0:
        p.error("--accuracy must be positive")
    run(args.out, args.accuracy, physics=tuple(args.physics))
    print((args.out / "summary.md").read_text())


if __name__ == "__main__":
    main()
