"""Fidelity of the MJCF against the original simulator, OpenSim 4.6: a measured report.

    python -m l2r_jax.fidelity --out fidelity/          # needs pip install -e ".[reference]"

Writes ``fidelity.json``, ``summary.md`` and PNG plots. The MJCF side runs in C MuJoCo
(``CpuRunEnv``), which MJX follows to 1e-13 in float64 (tests). Measures:

1. reset observation: max |difference| over the 41 values;
2. moment arms of each muscle about each joint it crosses, over a grid of the ligaments' joint
   ranges: RMS and max error relative to the muscle's peak moment arm;
3. isometric tendon force at full activation (OpenSim: compliant tendon, equilibrated) over the
   same grid: RMS and max error relative to F_max cos(pennation);
4. ligament torque curves over each joint's range +- 20 deg, at 0 and 1 rad/s;
5. standing at the default pose: vertical ground force per foot and penetration;
6. open-loop replays from the default pose (0.5 s): constant excitations 0, 0.2, 1; random ones
   redrawn every 10 ms (3 seeds); an alternating flexor/extensor pattern: RMS joint-angle error
   over the first 0.3 s and over 0.5 s, pelvis error, fall times;
7. speed: OpenSim control steps/s (accuracy 1e-3 and 5e-5), C MuJoCo one thread, MJX on the
   default JAX device.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from l2r_jax import convert, model as mdl
from l2r_jax.cpu_env import CpuRunEnv

TARGETS = {"moment_arm_rms_rel": 0.10, "isometric_rms_rel": 0.15, "standing_force_rel": 0.10,
           "replay_joint_rms_deg_0.3s": 5.0}
REPLAY_SECONDS = 0.5
GRID = 7  # poses per crossed joint
JOINTS = mdl.LEG_JOINTS


def patterns():
    """name -> function(step, rng) -> (18,) excitations."""
    flexors = np.zeros(18)
    flexors[[1, 3, 8, 10, 12, 17]] = 1.0  # bifemsh, iliopsoas, tib_ant, both legs
    return {
        "constant 0": lambda t, rng: np.zeros(18),
        "constant 0.2": lambda t, rng: np.full(18, 0.2),
        "constant 1": lambda t, rng: np.ones(18),
        **{f"random seed {s}": (lambda t, rng: rng.uniform(0, 1, 18)) for s in range(3)},
        "alternating 100 ms": lambda t, rng: flexors if (t // 10) % 2 == 0 else 1.0 - flexors,
    }


def _seed(name: str) -> int:
    return int(name.rsplit(" ", 1)[1]) if name.startswith("random") else 0


def replay(env, pattern, seed, steps):
    """Joint angles (steps + 1, 6) rad, pelvis (steps + 1, 3), and the fall time (s) or None."""
    obs = env.reset(obstacles=np.zeros((0, 3)))
    rng = np.random.default_rng(seed)
    joints, pelvis, fall = [obs[6:12]], [obs[:3]], None
    for t in range(steps):
        obs, _, done, info = env.step(pattern(t, rng))
        joints.append(obs[6:12])
        pelvis.append(obs[:3])
        if obs[2] < 0.65 and fall is None:
            fall = (t + 1) * 0.01
        if done and not obs[2] < 0.65:
            break
    return np.array(joints), np.array(pelvis), fall


def measure_replays(ref, cpu):
    steps = round(REPLAY_SECONDS / 0.01)
    out, traces = {}, {}
    for name, pattern in patterns().items():
        j_ref, p_ref, fall_ref = replay(ref, pattern, _seed(name), steps)
        j_mj, p_mj, fall_mj = replay(cpu, pattern, _seed(name), steps)
        n = min(len(j_ref), len(j_mj))
        err = np.rad2deg(j_mj[:n] - j_ref[:n])
        early = min(n, 31)
        out[name] = {
            "joint_rms_deg_0.3s": float(np.sqrt(np.mean(err[:early] ** 2))),
            "joint_rms_deg_0.5s": float(np.sqrt(np.mean(err ** 2))),
            "joint_rms_deg_0.3s_per_joint": dict(zip(JOINTS, np.sqrt(np.mean(err[:early] ** 2, axis=0)).tolist())),
            "pelvis_rms_0.5s": dict(zip(("tilt_rad", "x_m", "y_m"),
                                        np.sqrt(np.mean((p_mj[:n] - p_ref[:n]) ** 2, axis=0)).tolist())),
            "fall_s": {"opensim": fall_ref, "mujoco": fall_mj},
        }
        traces[name] = (j_ref[:n], j_mj[:n], p_ref[:n], p_mj[:n])
    return out, traces


def measure_statics(statics, model, m):
    """Moment arms, isometric forces, ligaments, standing contact. ``statics``: OpenSim
    (``reference.OsimStatics``); ``model``: the parsed .osim, for the pose grids; ``m``: the MJCF."""
    arms, iso = {}, {}
    for mus in model.muscles:
        coords = convert.crossed_coordinates(model, mus)
        q = convert.pose_grid(model, coords, GRID)
        ref_arms = statics.moment_arms(mus.name, q)
        tendon = m.actuator(mus.name).trnid[0]
        arms[mus.name] = {}
        for c in coords:
            h = 1e-5
            up, down = dict(q), dict(q)
            up[c], down[c] = q[c] + h, q[c] - h
            mj = -(convert.mujoco_path_lengths(m, up)[:, tendon] - convert.mujoco_path_lengths(m, down)[:, tendon]) / (2 * h)
            peak = np.abs(ref_arms[c]).max()
            err = mj - ref_arms[c]
            arms[mus.name][c] = {"rms_rel": float(np.sqrt(np.mean(err ** 2)) / peak),
                                 "max_rel": float(np.abs(err).max() / peak), "peak_m": float(peak)}
        f0 = mus.max_isometric_force * np.cos(mus.pennation_angle)
        ref_force = statics.isometric_tendon_force(mus.name, q, 1.0)
        mj_force = mujoco_isometric_force(m, mus.name, convert.mujoco_path_lengths(m, q)[:, tendon])
        err = (mj_force - ref_force) / f0
        iso[mus.name] = {"rms_rel": float(np.sqrt(np.mean(err ** 2))), "max_rel": float(np.abs(err).max())}
    lay = mdl.layout(m)
    ligaments = {}
    for i, c in enumerate(JOINTS):
        k, lo, hi = lay.ligament_params[i, :3]
        q = np.linspace(lo - np.deg2rad(20), hi + np.deg2rad(20), 61)
        worst = 0.0
        for speed in (0.0, 1.0):
            qd = np.full_like(q, speed)
            ours = np.array([mdl.ligament_torques(np, np.full(6, a), np.full(6, b), lay.ligament_params)[i]
                             for a, b in zip(q, qd)])
            worst = max(worst, float(np.abs(ours - statics.ligament_torques(c, q, qd)).max()))
        ligaments[c] = {"max_abs_error_Nm": worst}
    return {"moment_arms": arms, "isometric": iso, "ligaments": ligaments,
            "standing": measure_standing(statics, m)}


def mujoco_isometric_force(m, actuator: str, length: np.ndarray) -> np.ndarray:
    """MuJoCo muscle tendon force (N) at full activation, at rest, at actuator lengths (m)."""
    import mujoco

    a = m.actuator(actuator).id
    lr, gain, bias = m.actuator_lengthrange[a], m.actuator_gainprm[a, :9], m.actuator_biasprm[a, :9]
    return np.array([-(mujoco.mju_muscleGain(L, 0.0, lr, 0.0, gain) + mujoco.mju_muscleBias(L, lr, 0.0, bias))
                     for L in length])


def measure_standing(statics, m):
    import mujoco

    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    ours = {"r": {}, "l": {}}
    force = np.zeros(6)
    for i in range(d.ncon):
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, d.contact[i].geom2)
        mujoco.mj_contactForce(m, d, i, force)
        ours[name[0]][name[2:]] = {"force_N": float(force[0]), "penetration_m": float(-d.contact[i].dist)}
    ref = statics.standing_contact()
    out = {}
    for side in ("r", "l"):
        ref[side] = {k: np.asarray(v).tolist() for k, v in ref[side].items()}
        total_ref = sum(ref[side]["force"])
        total = sum(v["force_N"] for v in ours[side].values())
        out[side] = {"opensim": ref[side], "mujoco": ours[side], "opensim_total_N": total_ref,
                     "mujoco_total_N": total, "rel_error": (total - total_ref) / total_ref}
    return out


def measure_speed(accuracies=(1e-3, 5e-5), steps=100):
    from l2r_jax.reference import ReferenceEnv

    out = {}
    rng = np.random.default_rng(0)
    for acc in accuracies:
        env = ReferenceEnv(accuracy=acc)
        env.reset(obstacles=np.zeros((0, 3)))
        t = time.perf_counter()
        n = 0
        for _ in range(steps):
            _, _, done, _ = env.step(rng.uniform(0, 1, 18))
            n += 1
            if done:
                env.reset(obstacles=np.zeros((0, 3)))
        out[f"opensim_accuracy_{acc:g}"] = n / (time.perf_counter() - t)
    cpu = CpuRunEnv()
    cpu.reset(seed=0)
    t = time.perf_counter()
    for _ in range(steps * 20):
        _, _, done, _ = cpu.step(rng.uniform(0, 1, 18))
        if done:
            cpu.reset(seed=0)
    out["c_mujoco_one_thread"] = steps * 20 / (time.perf_counter() - t)
    out.update(measure_mjx_speed())
    return out


def measure_mjx_speed(num_envs=(1, 256), steps=50):
    import jax

    from l2r_jax.env import RunEnv
    from l2r_jax.speed import mjx_rate

    env = RunEnv()
    device = jax.devices()[0].device_kind
    return {f"mjx_{device}_num_envs_{n}": mjx_rate(env, n, steps)[0] for n in num_envs}


def worst(table: dict, key: str) -> tuple[str, float]:
    """(name, value) of the largest ``key`` in a {name: {sub: {key: v}}} or {name: {key: v}} table."""
    items = []
    for name, row in table.items():
        if key in row:
            items.append((name, row[key]))
        else:
            items += [(f"{name} / {sub}", v[key]) for sub, v in row.items()]
    return max(items, key=lambda kv: kv[1])


def summary(report) -> str:
    st, rp, sp = report["statics"], report["replays"], report["speed"]
    arm = worst({k: v for k, v in st["moment_arms"].items() if k.endswith("_r")}, "rms_rel")
    iso = worst({k: v for k, v in st["isometric"].items() if k.endswith("_r")}, "rms_rel")
    stand = max(abs(v["rel_error"]) for v in st["standing"].values())
    replay = {k: v["joint_rms_deg_0.3s"] for k, v in rp.items() if not k.startswith("alternating")}
    replay_worst = max(replay.items(), key=lambda kv: kv[1])
    ok = lambda v, t: "met" if v <= t else "**missed**"
    lines = [
        "# Fidelity: l2r_jax MJCF (C MuJoCo) against OpenSim 4.6", "",
        f"OpenSim accuracy {report['accuracy']:g}; grid {GRID} poses per crossed joint over the ligaments' ranges.", "",
        "| measure | worst case | value | target | |", "|---|---|---|---|---|",
        f"| reset observation, max abs difference | | {report['reset']['max_abs_diff']:.2e} | | |",
        f"| moment arm RMS error / peak | {arm[0]} | {arm[1]:.1%} | 10% | {ok(arm[1], 0.10)} |",
        f"| isometric force RMS error / F0 | {iso[0]} | {iso[1]:.1%} | 15% | {ok(iso[1], 0.15)} |",
        f"| standing vertical force per foot | | {stand:.1%} | 10% | {ok(stand, 0.10)} |",
        f"| open-loop joint RMS over 0.3 s (constant, random) | {replay_worst[0]} | {replay_worst[1]:.1f} deg | 5 deg | {ok(replay_worst[1], 5.0)} |",
        f"| ligament torque max abs error | | {max(v['max_abs_error_Nm'] for v in st['ligaments'].values()):.2e} N m | exact | |",
        "", "## Moment arms (right leg): RMS / max error relative to peak", "",
        "| muscle | joint | RMS | max | peak (m) |", "|---|---|---|---|---|",
    ]
    for mus, row in st["moment_arms"].items():
        if mus.endswith("_r"):
            lines += [f"| {mus} | {c} | {v['rms_rel']:.1%} | {v['max_rel']:.1%} | {v['peak_m']:.4f} |" for c, v in row.items()]
    lines += ["", "## Isometric force at full activation (right leg), relative to F_max cos(pennation)", "",
              "| muscle | RMS | max |", "|---|---|---|"]
    lines += [f"| {k} | {v['rms_rel']:.1%} | {v['max_rel']:.1%} |" for k, v in st["isometric"].items() if k.endswith("_r")]
    lines += ["", "## Standing at the default pose", "", "| foot | OpenSim heel, toe (N) | MuJoCo heel, toe (N) | total error |",
              "|---|---|---|---|"]
    for side, v in st["standing"].items():
        lines.append(f"| {side} | {v['opensim']['force'][0]:.0f}, {v['opensim']['force'][1]:.0f} | "
                     f"{v['mujoco']['heel']['force_N']:.0f}, {v['mujoco']['toe']['force_N']:.0f} | {v['rel_error']:.1%} |")
    lines += ["", "## Open-loop replays from the default pose", "",
              "| pattern | joint RMS 0.3 s (deg) | joint RMS 0.5 s (deg) | pelvis y RMS (m) | fall OpenSim (s) | fall MuJoCo (s) |",
              "|---|---|---|---|---|---|"]
    for k, v in rp.items():
        f = v["fall_s"]
        lines.append(f"| {k} | {v['joint_rms_deg_0.3s']:.1f} | {v['joint_rms_deg_0.5s']:.1f} | "
                     f"{v['pelvis_rms_0.5s']['y_m']:.3f} | {f['opensim'] or '-'} | {f['mujoco'] or '-'} |")
    lines += ["", "## Speed (control steps of 10 ms per second)", "", "| simulator | steps/s |", "|---|---|"]
    lines += [f"| {k} | {v:,.0f} |" for k, v in sp.items()]
    return "\n".join(lines) + "\n"


def plot(report, traces, out: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for name in ("constant 0", "random seed 0"):
        j_ref, j_mj, p_ref, p_mj = traces[name]
        t = np.arange(len(j_ref)) * 0.01
        fig, axes = plt.subplots(2, 4, figsize=(14, 6), sharex=True)
        for ax, i, label in zip(axes.flat, range(7), JOINTS + ("pelvis_ty",)):
            ref, mj = (j_ref[:, i], j_mj[:, i]) if i < 6 else (p_ref[:, 2], p_mj[:, 2])
            scale = np.rad2deg if i < 6 else (lambda x: x)
            ax.plot(t, scale(ref), "k-", label="OpenSim 4.6")
            ax.plot(t, scale(mj), "C1--", label="l2r_jax (MuJoCo)")
            ax.set_title(label + (" (deg)" if i < 6 else " (m)"))
        axes.flat[7].axis("off")
        axes.flat[0].legend()
        for ax in axes[1]:
            ax.set_xlabel("time (s)")
        fig.suptitle(f"open loop, {name}")
        fig.tight_layout()
        fig.savefig(out / f"replay_{name.replace(' ', '_')}.png", dpi=90)
        plt.close(fig)
    arms = report["statics"]["moment_arms"]
    names = [k for k in arms if k.endswith("_r")]
    fig, ax = plt.subplots(figsize=(10, 4))
    labels, values = [], []
    for k in names:
        for c, v in arms[k].items():
            labels.append(f"{k[:-2]}\n{c.split('_')[0]}")
            values.append(100 * v["rms_rel"])
    ax.bar(range(len(values)), values, color=["C3" if v > 10 else "C2" for v in values])
    ax.axhline(10, color="k", ls=":", label="target 10%")
    ax.set_xticks(range(len(values)), labels, fontsize=7)
    ax.set_ylabel("moment arm RMS error / peak (%)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "moment_arms.png", dpi=90)
    plt.close(fig)


def run(out: Path, accuracy: float = 1e-3, speed: bool = True):
    from l2r_jax import original, osim
    from l2r_jax.reference import OsimStatics, ReferenceEnv

    out.mkdir(parents=True, exist_ok=True)
    ref, cpu = ReferenceEnv(accuracy=accuracy), CpuRunEnv()
    obs_ref, obs_mj = ref.reset(obstacles=np.zeros((0, 3))), cpu.reset(obstacles=np.zeros((0, 3)))
    report = {
        "accuracy": accuracy,
        "reset": {"max_abs_diff": float(np.abs(obs_ref - obs_mj).max()),
                  "argmax": int(np.abs(obs_ref - obs_mj).argmax())},
        "statics": measure_statics(OsimStatics(), osim.load(original.fetch()), cpu.model),
    }
    report["replays"], traces = measure_replays(ref, cpu)
    report["speed"] = measure_speed() if speed else {}
    (out / "fidelity.json").write_text(json.dumps(report, indent=2))
    (out / "summary.md").write_text(summary(report))
    plot(report, traces, out)
    return report


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path, help="folder for fidelity.json, summary.md, PNGs")
    p.add_argument("--accuracy", type=float, default=1e-3, help="OpenSim integrator accuracy (2017: 1e-3)")
    p.add_argument("--no-speed", action="store_true", help="skip the timing section")
    args = p.parse_args(argv)
    if args.accuracy <= 0:
        p.error("--accuracy must be positive")
    run(args.out, args.accuracy, speed=not args.no_speed)
    print((args.out / "summary.md").read_text())


if __name__ == "__main__":
    main()
