"""Convert the OpenSim ``gait9dof18musc.osim`` into the MJCF that l2r_jax simulates.

    python -m l2r_jax.convert gait9dof18musc.osim -o models/gait9dof18musc.xml

The MJCF keeps OpenSim's frame (y up, x forward, z right; gravity along -y) so that
coordinates, positions and the 41-value observation read the same in both simulators.

Skeleton
    Bodies, masses, centres of mass and principal inertias are copied. The planar pelvis is
    slide x, slide y, hinge z (qpos order tx, ty, tilt). Hips and ankles are hinges about z,
    with their ranges recorded but not enforced (OpenSim does not clamp them; the ligaments
    resist). The locked lumbar joint becomes a fixed rotation of the torso; welds become
    fixed bodies. The knee's custom joint (tibia translating along splines of the knee angle)
    becomes slide x, slide y, hinge z, with each slide coupled to the knee angle by a
    quartic ``equality joint`` fitted to OpenSim's spline; only 9 degrees of freedom are
    independent. The equalities use MuJoCo's hardest impedance (solimp 0.9999): with the
    default (0.9-0.95) the muscles pull the tibia up to 27 mm off the spline, with 0.9999 about 1 mm.

Muscles (rigid-tendon Thelen 2003 mapped onto MuJoCo's muscle model)
    Each muscle is a MuJoCo muscle actuator (``dyn/gain/bias = muscle``) on a spatial tendon
    through sites at the path points, in the challenge's action order. With a rigid tendon,
    musculotendon length L, tendon slack length l_s, optimal fiber length l_o and pennation
    a_o at l_o (constant fiber height h = l_o sin a_o):

        fiber length      l_f = sqrt(h^2 + (L - l_s)^2),   normalized l~ = l_f / l_o
        tendon force      F   = F_max (a FL(l~) FV(v~) + FP(l~)) cos a

    MuJoCo's normalized length is affine in L. We take its slope at the optimum,
    L0 = l_o / cos a_o, so that MuJoCo's length 1 is L_opt = l_s + l_o cos a_o:

        l_mj = 1 + (L - L_opt) / L0,    force = F_max cos a_o,    vmax = v_max (l_o/s) = 15

    ``range`` = (0.5, 1.6) and ``lengthrange`` = L_opt + (range - 1) L0 encode this affine map
    (MuJoCo uses them for nothing else). ``lmin``, ``lmax`` and ``fpmax``
    are least-squares fits of MuJoCo's active and passive curves to Thelen's
    (exp(-(l~-1)^2/KshapeActive) and (exp(KshapePassive (l~-1)/FmaxMuscleStrain)-1)/(exp(KshapePassive)-1)),
    pennation included, over normalized lengths 0.5-1.6. ``fvmax`` = Flen (1.4);
    ``timeconst`` = (activation, deactivation) time constants: MuJoCo's muscle activation
    law, tau_act (0.5 + 1.5 a) and tau_deact / (0.5 + 1.5 a), is Thelen's. The control range
    is [0.01, 1]: OpenSim's minimum activation 0.01 acts as a floor on the excitation.

    Conditional path points (active only inside a coordinate range) and moving path points
    (the quadriceps insertion moves along splines of the knee angle) cannot be expressed by
    MuJoCo sites. For each muscle the converter tries every keep/drop choice of conditional
    points, moves kept conditional points and moving points to fixed locations fitted by least
    squares to the original moment arms and lengths, and keeps the choice with the smallest
    moment-arm error. For gastroc, vasti and iliopsoas (``WRAPS``) a wrapping cylinder
    (axis z) takes the place of the conditional point, which stands for the path bending over
    bone: its axis, radius and a few neighbouring points are fitted in MuJoCo to the original
    moment arms and length changes. A constant length offset left by a fit is absorbed by the
    muscle's length map (``fit_muscle``). The errors are measured on the generated MJCF in
    MuJoCo and reported.

Ligaments
    The six CoordinateLimitForces are stored as ``custom/numeric`` entries
    ``ligament:<coordinate>`` = (K, q_low, q_up, damping, transition) in SI units
    (N m/rad, rad, N m s/rad, rad); ``l2r_jax.envs.model.ligament_torques`` evaluates the exact law
    and the environment applies it as a generalized force every physics step.

Contact
    The four foot spheres (r = 0.05 m) touch the ground plane through explicit contact pairs
    (no broad phase) with friction 0.8. OpenSim's Hunt-Crossley force, F = (4/3) E_eff sqrt(R)
    d^1.5 with E_eff = E / 2^1.5, has no MuJoCo equivalent; the pair stiffness (direct
    ``solref``) is tuned by bisection so that the total vertical force at the default pose
    and zero velocity equals the Hunt-Crossley force at the same penetrations.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
from pathlib import Path

import numpy as np

from l2r_jax.envs.task import OBSTACLE_HUNT_CROSSLEY
from l2r_jax.names import FOOT_SPHERES, MUSCLE_NAMES
from l2r_jax.opensim import osim, pathfit
from l2r_jax.opensim.pathfit import crossed_coordinates, joint_ranges
from l2r_jax.physics import muscle as thelen
from l2r_jax.physics.paths import NO_SWITCH

NORMALIZED_RANGE = (0.5, 1.6)  # MuJoCo muscle ``range``; with ``lengthrange`` it fixes the affine map


@dataclasses.dataclass(frozen=True)
class ConvertConfig:
    timestep: float = 0.00125  # s, physics step: 8 per control step (docs/model.md)
    iterations: int = 8  # constraint solver iterations (8 converge; with 4, MJX drifts from C MuJoCo)
    ls_iterations: int = 8  # line-search iterations
    mu: float = 0.8  # foot-ground friction (static = dynamic in the file)
    contact_dampratio: float = 1.0  # foot-ground damping ratio of the MuJoCo soft contact
    grid_points: int = 15  # per joint, for path fitting and error measurement
    path_degree: int = (
        12  # OpenSim-like physics: total degree of the path polynomials (l2r_jax.physics.paths)
    )


def _deg(x):
    return np.deg2rad(x)


def fit_polynomial(spline: osim.SimmSpline, lo: float, hi: float, degree: int = 4):
    """Least-squares polynomial (coefficients, lowest power first) of a spline on [lo, hi]."""
    q = np.linspace(lo, hi, 400)
    coef = np.polynomial.polynomial.polyfit(q, spline(q), degree)
    err = np.abs(np.polynomial.polynomial.polyval(q, coef) - spline(q)).max()
    return coef, err


def _tendon_target_length(model: osim.OsimModel, muscle: osim.Muscle, q) -> np.ndarray:
    """The length the MuJoCo tendons are fitted to: moving points unclamped (``osim.path_length``)."""
    return osim.path_length(model, muscle, q, clamp_moving=False)


def pose_grid(model: osim.OsimModel, coords: list[str], n: int) -> dict[str, np.ndarray]:
    """Regular grid over the joint ranges, slightly (and asymmetrically) inside their ends. The
    odd offsets keep grid points, the midpoint too, off round angles such as the conditional
    points' switches (range ends; 45 deg, the middle of the hip's range), where a
    finite-difference moment arm would straddle the switch and mean nothing."""
    ranges = joint_ranges(model)
    axes = np.meshgrid(
        *(np.linspace(lo + 1.23e-3, hi - 2.71e-3, n) for lo, hi in (ranges[c] for c in coords)), indexing="ij"
    )
    return {c: a.ravel() for c, a in zip(coords, axes)}


def moment_arms(model, muscle, q, coords, h=1e-6):
    """-dL/dq (m) for each coordinate, shape (len(coords), n_poses)."""
    out = []
    for c in coords:
        up, down = dict(q), dict(q)
        up[c], down[c] = q[c] + h, q[c] - h
        out.append(
            -(_tendon_target_length(model, muscle, up) - _tendon_target_length(model, muscle, down)) / (2 * h)
        )
    return np.stack(out)


def fit_path(model: osim.OsimModel, muscle: osim.Muscle, n: int):
    """Fixed-point path that best reproduces the muscle's moment arms; see the module doc.

    Every keep/drop choice of the conditional points is tried; kept conditional points and
    moving points are moved to the fixed locations (in their bodies' x-y planes) that best fit
    the original moment arms and lengths; the choice with the smallest summed RMS error wins.
    """
    from scipy.optimize import least_squares

    coords = crossed_coordinates(model, muscle)
    q = pose_grid(model, coords, n)
    length_ref = _tendon_target_length(model, muscle, q)
    arm_ref = moment_arms(model, muscle, q, coords)
    peak = np.abs(arm_ref).max(axis=1, keepdims=True)
    conditional = [i for i, p in enumerate(muscle.path) if p.condition is not None]
    best = None
    for keep in itertools.product((True, False), repeat=len(conditional)):
        dropped = {i for i, k in zip(conditional, keep) if not k}
        kept = [i for i in range(len(muscle.path)) if i not in dropped]
        points = [dataclasses.replace(muscle.path[i], condition=None) for i in kept]
        # Moving points and kept conditional points become fixed points at fitted locations.
        free = [j for j, i in enumerate(kept) if muscle.path[i].moving is not None or i in conditional]

        def candidate(x, points=points, free=free):
            pts = list(points)
            for j, i in enumerate(free):
                loc = np.array([x[2 * j], x[2 * j + 1], pts[i].location[2]])
                pts[i] = dataclasses.replace(pts[i], moving=None, location=loc)
            return dataclasses.replace(muscle, path=tuple(pts))

        x = np.concatenate([points[i].location[:2] for i in free]) if free else np.zeros(0)
        if free:

            def residual(x):
                c = candidate(x)
                arm_err = (moment_arms(model, c, q, coords) - arm_ref) / peak
                len_err = (_tendon_target_length(model, c, q) - length_ref) / 0.05  # 5 cm ~ one peak error
                return np.concatenate([arm_err.ravel(), len_err])

            x = least_squares(residual, x).x
        fitted = candidate(x)
        arm_rms = np.sqrt(((moment_arms(model, fitted, q, coords) - arm_ref) ** 2).mean(axis=1)) / peak[:, 0]
        score = float(arm_rms.sum())
        if best is None or score < best[0]:
            best = (score, fitted, keep)
    return best[1], {
        "kept_conditional": [muscle.path[i].name for i, k in zip(conditional, best[2]) if k],
        "dropped_conditional": [muscle.path[i].name for i, k in zip(conditional, best[2]) if not k],
        "moving_replaced": [p.name for p in muscle.path if p.moving is not None],
    }


@dataclasses.dataclass(frozen=True)
class Wrap:
    """A wrapping cylinder in place of one conditional path point of a muscle (both legs)."""

    point: str  # the conditional point it replaces (the suffix of its name, e.g. "P2")
    side: float  # rad: direction from the axis, in the body's x-y plane, of the side the path wraps on
    refit: tuple[str, ...]  # fixed points fitted again together with the cylinder


# A conditional point models a path that bends over bone in part of a joint's range; a cylinder
# (axis z, the joints' axis) the straight path wraps around only where it would cut through
# reproduces that smoothly. Measured gains (docs/model.md): the moment-arm RMS error.
WRAPS = {
    "gastroc": Wrap("P2", np.pi, ("P1",)),  # behind the femoral condyles, near knee extension
    "vasti": Wrap("P3", 0.0, ("P2", "P4")),  # over the front of the knee (patella), in flexion
    "iliopsoas": Wrap("P3", 0.0, ("P2",)),  # over the pelvic brim
}
WRAP_HALF_LENGTH = 0.02  # m, drawn only: MuJoCo wraps around the infinite cylinder
SIDE_SITE_GAP = 0.02  # m, side site's distance outside the cylinder


@dataclasses.dataclass(frozen=True)
class Cylinder:
    name: str
    body: str
    pos: np.ndarray  # (3,) m, axis point in the body frame
    radius: float  # m
    side: float  # rad, as in Wrap

    def side_site(self) -> np.ndarray:
        return self.pos + (self.radius + SIDE_SITE_GAP) * np.array(
            [np.cos(self.side), np.sin(self.side), 0.0]
        )


def site_name(muscle_name: str, point: osim.PathPoint) -> str:
    return f"{muscle_name}-{point.name.split('-')[-1]}"


def wrapped_path(muscle_name: str, fitted: osim.Muscle, original: osim.Muscle, wrap: Wrap) -> list:
    """Path elements (PathPoints, one Cylinder) of a fitted muscle: the cylinder takes the
    place, and starts at the location, of the original conditional point ``wrap.point``."""
    order = {p.name: i for i, p in enumerate(original.path)}
    point = next(p for p in original.path if p.name.split("-")[-1] == wrap.point)
    cyl = Cylinder(f"{muscle_name}-wrap", point.body, point.location.copy(), 0.03, wrap.side)
    return (
        [p for p in fitted.path if order[p.name] < order[point.name]]
        + [cyl]
        + [p for p in fitted.path if order[p.name] > order[point.name]]
    )


def fit_wrap(model: osim.OsimModel, m, muscle: osim.Muscle, cyl: Cylinder, refit: list[str], n: int):
    """Cylinder (axis point, radius) and the ``refit`` sites (x, y) that best reproduce the
    original moment arms and length changes (a constant length offset is left to
    ``fit_muscle``), evaluated in the compiled MJCF ``m`` (changed in
    place). Returns (cylinder, {site: location}, arm RMS / peak per crossed coordinate)."""
    import mujoco
    from scipy.optimize import least_squares

    geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, cyl.name)
    side = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{cyl.name}-side")
    tendon = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, muscle.name)
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in refit]
    coords = crossed_coordinates(model, muscle)
    q = pose_grid(model, coords, n)
    arm_ref = moment_arms(model, muscle, q, coords)
    length_ref = _tendon_target_length(model, muscle, q)
    peak = np.abs(arm_ref).max(axis=1, keepdims=True)
    h = 1e-5
    shifted = [q] + [{**q, c: q[c] + sign * h} for c in coords for sign in (1, -1)]
    poses = {c: np.concatenate([p[c] for p in shifted]) for c in coords}
    start = np.concatenate([cyl.pos[:2], [cyl.radius], *(m.site_pos[i, :2] for i in sites)])

    def candidate(x):
        return dataclasses.replace(cyl, pos=np.array([x[0], x[1], cyl.pos[2]]), radius=float(x[2]))

    def evaluate(x):
        c = candidate(x)
        m.geom_pos[geom], m.geom_size[geom, 0], m.site_pos[side] = c.pos, c.radius, c.side_site()
        for j, i in enumerate(sites):
            m.site_pos[i, :2] = x[3 + 2 * j : 5 + 2 * j]
        lengths = mujoco_path_lengths(m, poses)[:, tendon].reshape(len(shifted), -1)
        arms = np.stack([-(lengths[1 + 2 * i] - lengths[2 + 2 * i]) / (2 * h) for i in range(len(coords))])
        return lengths[0], arms

    def residual(x):
        lengths, arms = evaluate(x)
        change = (lengths - lengths.mean()) - (length_ref - length_ref.mean())  # offset: fit_muscle
        return np.concatenate([((arms - arm_ref) / peak).ravel(), change / 0.05])  # weight as in fit_path

    starts = [
        start + [dx, dy, r - start[2], *np.zeros(2 * len(sites))]
        for dx in (-0.02, 0.0, 0.02)
        for dy in (-0.02, 0.0, 0.02)
        for r in (0.015, 0.03, 0.05)
    ]
    x0 = min(starts, key=lambda x: float(np.sum(residual(x) ** 2)))
    reach = np.concatenate([[0.05, 0.05], [0.0], np.full(2 * len(sites), 0.03)])  # m, from the start
    lower, upper = start - reach, start + reach
    lower[2], upper[2] = 0.01, 0.06
    x = least_squares(residual, np.clip(x0, lower, upper), bounds=(lower, upper), diff_step=1e-3).x
    _, arms = evaluate(x)
    rms = np.sqrt(((arms - arm_ref) ** 2).mean(axis=1)) / peak[:, 0]
    located = {
        s: np.array([*x[3 + 2 * j : 5 + 2 * j], m.site_pos[i, 2]])
        for j, (s, i) in enumerate(zip(refit, sites))
    }
    return candidate(x), located, dict(zip(coords, map(float, rms)))


def affine_map(muscle: osim.Muscle):
    """(L_opt, L0) of the rigid-tendon map, MuJoCo length 1 + (L - L_opt) / L0: the fit's start."""
    lo, a0 = muscle.optimal_fiber_length, muscle.pennation_angle
    return muscle.tendon_slack_length + lo * np.cos(a0), lo / np.cos(a0)


FIT_ACTIVATIONS = (0.0, 0.5, 1.0)


def fit_muscle(muscle: osim.Muscle, reached: tuple[float, float], offset: float = 0.0):
    """MuJoCo muscle parameters fitted to OpenSim's compliant-tendon static force.

    Fits (L_opt, L0, lmin, lmax, fpmax), with F0 = F_max cos(pennation), so that MuJoCo's
    F0 (a FL(l) + FP(l)) at MuJoCo tendon length L matches the Thelen muscle's static tendon
    force (``osim.static_tendon_force``) at the original length L + ``offset`` (m), at
    activations 0, 0.5 and 1, over the MuJoCo lengths ``reached`` (m) +- 5 %.
    Returns (parameters, fit report with RMS errors per F0).
    """
    import mujoco
    from scipy.optimize import least_squares

    f0 = muscle.max_isometric_force * np.cos(muscle.pennation_angle)
    lo, hi = reached
    span = hi - lo
    length = np.linspace(lo - 0.05 * span, hi + 0.05 * span, 40)
    target = np.stack([osim.static_tendon_force(muscle, length + offset, a) for a in FIT_ACTIVATIONS]) / f0
    rng = np.array(NORMALIZED_RANGE)

    def model(x):
        l_opt, l0, lmin, lmax, fpmax = x
        lr = l_opt + (rng - 1) * l0
        prm = np.array([*rng, 1.0, 1.0, lmin, lmax, 1.0, fpmax, 1.4])
        gain = np.array([-mujoco.mju_muscleGain(L, 0.0, lr, 0.0, prm) for L in length])
        bias = np.array([-mujoco.mju_muscleBias(L, lr, 0.0, prm) for L in length])
        return np.stack([a * gain + bias for a in FIT_ACTIVATIONS])

    l_opt, l0 = affine_map(muscle)
    l_opt -= offset
    x0 = [l_opt, l0, 0.3, 1.7, 1.0]
    fit = least_squares(
        lambda x: (model(x) - target).ravel(),
        x0,
        bounds=([l_opt - 0.5 * l0, 0.3 * l0, 0.0, 1.1, 0.01], [l_opt + 0.5 * l0, 5.0 * l0, 0.95, 3.0, 20.0]),
    )
    err = model(fit.x) - target
    rms = {f"rms_a{a:g}": float(np.sqrt(np.mean(e**2))) for a, e in zip(FIT_ACTIVATIONS, err)}
    return fit.x, {"fitted_length_range_m": [float(length[0]), float(length[-1])], **rms}


def mujoco_path_lengths(m, coords: dict[str, np.ndarray]) -> np.ndarray:
    """Tendon lengths (n_poses, ntendon) of a compiled MJCF at coordinate values (rad).

    Coordinates left out stay at the keyframe; each knee slide follows its joint equality.
    """
    import mujoco

    from l2r_jax.envs.model import set_pose

    d = mujoco.MjData(m)
    n = len(next(iter(coords.values())))
    out = np.zeros((n, m.ntendon))
    for i in range(n):
        set_pose(m, d, {name: values[i] for name, values in coords.items()})
        mujoco.mj_fwdPosition(m, d)
        out[i] = d.ten_length
    return out


def measure_paths(model: osim.OsimModel, m, n: int = 15, h: float = 1e-5):
    """Per muscle, the MJCF's tendon length and moment-arm errors against the original paths
    over the ligaments' joint ranges: max length error (m), max length-change error (m; the
    length error less its mean, which ``fit_muscle`` absorbs) and, per crossed coordinate, the
    RMS and max moment-arm error relative to the original's peak moment arm."""
    import mujoco

    out = {}
    for mus in model.muscles:
        tendon = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, mus.name)
        if tendon < 0:
            continue
        coords = crossed_coordinates(model, mus)
        q = pose_grid(model, coords, n)
        length_err = mujoco_path_lengths(m, q)[:, tendon] - _tendon_target_length(model, mus, q)
        change_err = length_err - length_err.mean()  # the muscle map absorbs the mean (fit_muscle)
        arms_ref = moment_arms(model, mus, q, coords)
        arms = {}
        for i, c in enumerate(coords):
            up, down = dict(q), dict(q)
            up[c], down[c] = q[c] + h, q[c] - h
            arm = -(mujoco_path_lengths(m, up)[:, tendon] - mujoco_path_lengths(m, down)[:, tendon]) / (2 * h)
            peak = np.abs(arms_ref[i]).max()
            err = arm - arms_ref[i]
            arms[c] = {
                "rms_rel": float(np.sqrt(np.mean(err**2)) / peak),
                "max_rel": float(np.abs(err).max() / peak),
                "peak_m": float(peak),
            }
        out[mus.name] = {
            "length_max_error_m": float(np.abs(length_err).max()),
            "length_change_max_error_m": float(np.abs(change_err).max()),
            "moment_arm": arms,
        }
    return out


def _f(values) -> str:
    return " ".join(f"{v:.9g}" for v in np.atleast_1d(values))


def _inertial(b: osim.Body) -> str:
    return f'<inertial pos="{_f(b.com)}" mass="{b.mass:.9g}" diaginertia="{_f(b.inertia)}"/>'


def _body_xml(model, body, children, knee_fits, extras, defaults, indent):
    """MJCF lines of a body subtree, with the lines ``extras[body]`` (sites, wrapping geoms);
    appends each joint's default value to ``defaults``."""
    pad = " " * indent
    lines = []
    pos = body.location_in_parent.copy()
    attrs = ""
    joints = []
    if body.joint_type == "PlanarJoint":
        tilt, tx, ty = body.coordinates
        pos[1] += ty.default
        joints = [
            f'<joint name="{tx.name}" type="slide" axis="1 0 0"/>',
            f'<joint name="{ty.name}" type="slide" axis="0 1 0" ref="{ty.default:.9g}"/>',
            f'<joint name="{tilt.name}" type="hinge" axis="0 0 1"/>',
        ]
        defaults += [tx.default, ty.default, tilt.default]
    elif body.joint_type in ("PinJoint", "CustomJoint"):
        (c,) = body.coordinates
        if c.locked:
            attrs = f' euler="0 0 {c.default:.9g}"'
        else:
            if body.joint_type == "CustomJoint":
                (cx, _), (cy, _) = knee_fits[c.name]
                pos[:2] += [cx[0], cy[0]]
                defaults += [
                    np.polynomial.polynomial.polyval(c.default, cx),
                    np.polynomial.polynomial.polyval(c.default, cy),
                ]
                joints += [
                    f'<joint name="{c.name}_tx" type="slide" axis="1 0 0" ref="{cx[0]:.9g}"/>',
                    f'<joint name="{c.name}_ty" type="slide" axis="0 1 0" ref="{cy[0]:.9g}"/>',
                ]
            joints.append(
                f'<joint name="{c.name}" type="hinge" axis="0 0 1" range="{_f(c.range)}" limited="false"/>'
            )
            defaults.append(c.default)
    lines.append(f'{pad}<body name="{body.name}" pos="{_f(pos)}"{attrs}>')
    for j in joints:
        lines.append(f"{pad}  {j}")
    lines.append(f"{pad}  {_inertial(body)}")
    for child in children.get(body.name, []):  # bone drawn from this origin to each child's
        end = child.location_in_parent
        if np.linalg.norm(end) > 0.05:
            lines.append(f'{pad}  <geom class="bone" type="capsule" fromto="0 0 0 {_f(end)}"/>')
    if body.name == "head":
        lines.append(f'{pad}  <geom class="bone" type="sphere" size="0.1" pos="0 0.05 0"/>')
    for s in model.contact_spheres:
        if s.body == body.name:
            lines.append(
                f'{pad}  <geom name="{s.name}" class="foot" pos="{_f(s.location)}" size="{s.radius:.9g}"/>'
            )
    lines += [f"{pad}  {line}" for line in extras.get(body.name, [])]
    for child in children.get(body.name, []):
        lines += _body_xml(model, child, children, knee_fits, extras, defaults, indent + 2)
    lines.append(f"{pad}</body>")
    return lines


def build_mjcf(model: osim.OsimModel, cfg: ConvertConfig, contact_stiffness: float):
    """Return (MJCF text, conversion report)."""
    muscles = {m.name: m for m in model.muscles}
    missing = [n for n in MUSCLE_NAMES if n not in muscles]
    if missing:
        raise ValueError(f"the model lacks muscles {missing}; expected {MUSCLE_NAMES}")
    report = {"knee": {}, "muscles": {}}
    ranges = joint_ranges(model)
    knee_fits = {}
    for b in model.bodies:
        if b.joint_type == "CustomJoint":
            (c,) = b.coordinates
            lo, hi = ranges.get(c.name, c.range)
            fx, fy = (fit_polynomial(s, lo, hi) for s in b.translation_splines)
            knee_fits[c.name] = (fx, fy)
            q = np.linspace(lo, hi, 400)
            err = np.hypot(
                np.polynomial.polynomial.polyval(q, fx[0]) - b.translation_splines[0](q),
                np.polynomial.polynomial.polyval(q, fy[0]) - b.translation_splines[1](q),
            )
            report["knee"][c.name] = {"max_centre_error_m": float(err.max()), "range_rad": [lo, hi]}

    paths = {}
    for name in MUSCLE_NAMES:
        mus = muscles[name]
        fitted, info = fit_path(model, mus, cfg.grid_points)
        wrap = WRAPS.get(name.rsplit("_", 1)[0])
        paths[name] = wrapped_path(name, fitted, mus, wrap) if wrap else list(fitted.path)
        report["muscles"][name] = info

    import mujoco

    m = mujoco.MjModel.from_xml_string(_assemble(model, cfg, contact_stiffness, knee_fits, paths, []))
    for name, path in paths.items():
        for j, cyl in enumerate(path):
            if isinstance(cyl, Cylinder):
                refit = [f"{name}-{p}" for p in WRAPS[name.rsplit("_", 1)[0]].refit]
                path[j], located, rms = fit_wrap(model, m, muscles[name], cyl, refit, cfg.grid_points)
                path[:] = [
                    dataclasses.replace(p, location=located.get(site_name(name, p), p.location))
                    if isinstance(p, osim.PathPoint)
                    else p
                    for p in path
                ]
                report["muscles"][name]["wrap"] = {
                    "cylinder": cyl.name,
                    "body": cyl.body,
                    "radius_m": path[j].radius,
                    "refit": refit,
                    "moment_arm_rms_rel": rms,
                }

    actuators = []
    tendon_ids = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TENDON, n) for n in MUSCLE_NAMES}
    for name in MUSCLE_NAMES:  # m holds the fitted geometry
        mus = muscles[name]
        q = pose_grid(model, crossed_coordinates(model, mus), cfg.grid_points)
        lengths = mujoco_path_lengths(m, q)[:, tendon_ids[name]]
        offset = float(np.mean(_tendon_target_length(model, mus, q) - lengths))
        (l_opt, l0, lmin, lmax, fpmax), curve_fit = fit_muscle(mus, (lengths.min(), lengths.max()), offset)
        norm = np.array(NORMALIZED_RANGE)
        lr = l_opt + (norm - 1) * l0
        actuators.append(
            f'<muscle name="{name}" tendon="{name}" ctrlrange="0.01 1" '
            f'force="{mus.max_isometric_force * np.cos(mus.pennation_angle):.9g}" '
            f'lengthrange="{_f(lr)}" range="{_f(norm)}" lmin="{lmin:.6g}" lmax="{lmax:.6g}" '
            f'vmax="{mus.max_contraction_velocity:.9g}" fpmax="{fpmax:.6g}" fvmax="{mus.flen:.9g}" '
            f'timeconst="{mus.activation_time_constant:.9g} {mus.deactivation_time_constant:.9g}"/>'
        )
        report["muscles"][name].update(
            curve_fit, length_offset_m=offset, L_opt=l_opt, L0=l0, lmin=lmin, lmax=lmax, fpmax=fpmax
        )
    custom = opensim_physics_custom(model, cfg, report)
    return _assemble(model, cfg, contact_stiffness, knee_fits, paths, actuators, custom), report


def opensim_physics_custom(model: osim.OsimModel, cfg: ConvertConfig, report) -> list[str]:
    """``<custom>`` lines of the OpenSim-like physics (``l2r_jax.physics.step``): each muscle's Thelen
    parameters (``muscle:M``, ``l2r_jax.physics.muscle.PARAMETERS`` order) and piecewise polynomial path
    (``l2r_jax.physics.paths``), and the Hunt-Crossley parameters of the feet (from the model's foot forces)
    and of the 2017 obstacles (``hunt_crossley:foot``/``:obstacle``: stiffness, dissipation, static,
    dynamic, viscous friction, transition velocity). Records the paths' breakpoints in ``report``."""
    muscles = {m.name: m for m in model.muscles}
    lines = []
    for name in MUSCLE_NAMES:
        mus = muscles[name]
        lines.append(
            f'<numeric name="muscle:{name}" data="{_f([getattr(mus, k) for k in thelen.PARAMETERS])}"/>'
        )
        path = pathfit.fit_muscle_path(model, mus, cfg.path_degree)
        lines += [
            f'<text name="path_coordinates:{name}" data="{" ".join(path.coordinates)}"/>',
            f'<text name="path_switch:{name}" data="{path.switch or NO_SWITCH}"/>',
            *(
                f'<numeric name="path:{name}{f":{k - 1}" if k else ""}" data="{_f(data)}"/>'
                for k, data in enumerate(path.numerics())
            ),
        ]
        report["muscles"][name]["polynomial_path"] = {
            "coordinates": list(path.coordinates),
            "switch": path.switch,
            "breaks_rad": path.breaks.tolist(),
        }
    feet = {f.name: f for f in model.contact_forces}
    (first, *others) = [feet[n] for n in sorted(feet)]
    for f in others:
        if (
            f.stiffness,
            f.dissipation,
            f.static_friction,
            f.dynamic_friction,
            f.viscous_friction,
            f.transition_velocity,
        ) != (
            first.stiffness,
            first.dissipation,
            first.static_friction,
            first.dynamic_friction,
            first.viscous_friction,
            first.transition_velocity,
        ):
            raise ValueError(
                f"foot contact forces {first.name} and {f.name} differ; one foot material is supported"
            )
    foot = [
        first.stiffness,
        first.dissipation,
        first.static_friction,
        first.dynamic_friction,
        first.viscous_friction,
        first.transition_velocity,
    ]
    lines += [
        f'<numeric name="hunt_crossley:foot" data="{_f(foot)}"/>',
        f'<numeric name="hunt_crossley:obstacle" data="{_f(OBSTACLE_HUNT_CROSSLEY)}"/>',
    ]
    return lines


def _assemble(model, cfg, contact_stiffness, knee_fits, paths, actuators, custom=()) -> str:
    """MJCF text of the model with muscle paths ``paths``, actuator lines ``actuators`` and extra
    ``<custom>`` lines ``custom``."""
    extras, tendons = {}, []
    for name, path in paths.items():
        elements = []
        for e in path:
            if isinstance(e, Cylinder):
                extras.setdefault(e.body, []).extend(
                    [
                        f'<geom name="{e.name}" class="wrap" pos="{_f(e.pos)}" size="{e.radius:.9g} {WRAP_HALF_LENGTH}"/>',
                        f'<site name="{e.name}-side" pos="{_f(e.side_site())}"/>',
                    ]
                )
                elements.append(f'<geom geom="{e.name}" sidesite="{e.name}-side"/>')
            else:
                extras.setdefault(e.body, []).append(
                    f'<site name="{site_name(name, e)}" pos="{_f(e.location)}"/>'
                )
                elements.append(f'<site site="{site_name(name, e)}"/>')
        tendons.append(f'<spatial name="{name}">' + "".join(elements) + "</spatial>")
    children = {}
    for b in model.bodies:
        if b.parent is not None:
            children.setdefault(b.parent, []).append(b)
    root = children["ground"][0]
    key_qpos = []
    body_lines = _body_xml(model, root, children, knee_fits, extras, key_qpos, 4)
    act = f' act="{_f(np.full(len(actuators), 0.05))}"' if actuators else ""  # OpenSim's default activation

    equalities = []
    for cname, ((cx, _), (cy, _)) in knee_fits.items():
        for axis, coef in (("tx", cx), ("ty", cy)):
            poly = np.concatenate([[0.0], coef[1:]])  # relative to qpos0 = (ref, 0)
            equalities.append(
                f'<joint name="{cname}_{axis}" joint1="{cname}_{axis}" joint2="{cname}" '
                f'polycoef="{_f(poly)}" solref="{2 * cfg.timestep:.9g} 1" solimp="0.9999 0.9999 0.001"/>'
            )
    pairs = [
        f'<pair name="ground-{s}" geom1="ground" geom2="{s}" condim="3" '
        f'friction="{cfg.mu:.9g} {cfg.mu:.9g} 0.005 0.0001 0.0001" '
        f'solref="{-contact_stiffness:.9g} {-2 * cfg.contact_dampratio * np.sqrt(contact_stiffness):.9g}"/>'
        for s in FOOT_SPHERES
    ]
    ligaments = []
    for lig in model.ligaments:
        if lig.upper_stiffness != lig.lower_stiffness:
            raise ValueError(f"{lig.name}: unequal upper/lower stiffness is not supported")
        k = lig.upper_stiffness * 180 / np.pi
        values = [
            k,
            _deg(lig.lower_limit),
            _deg(lig.upper_limit),
            lig.damping * 180 / np.pi,
            _deg(lig.transition),
        ]
        ligaments.append(f'<numeric name="ligament:{lig.coordinate}" data="{_f(values)}"/>')

    xml = [
        '<mujoco model="gait9dof18musc">',
        '  <compiler angle="radian" autolimits="true">',
        '    <lengthrange mode="none"/>',
        "  </compiler>",
        f'  <option timestep="{cfg.timestep:.9g}" gravity="{_f(model.gravity)}" integrator="Euler" '
        f'solver="Newton" iterations="{cfg.iterations}" ls_iterations="{cfg.ls_iterations}" cone="pyramidal"/>',
        "  <custom>",
        *[f"    {line}" for line in ligaments],
        *[f"    {line}" for line in custom],
        "  </custom>",
        "  <default>",
        '    <geom contype="0" conaffinity="0"/>',
        '    <site size="0.006" rgba="0.8 0.2 0.2 1" group="3"/>',
        '    <tendon width="0.006" rgba="0.8 0.2 0.2 1"/>',
        '    <default class="bone"><geom size="0.035" rgba="0.9 0.85 0.75 1" group="1"/></default>',
        '    <default class="foot"><geom type="sphere" rgba="0.3 0.3 0.8 1" group="2"/></default>',
        '    <default class="wrap"><geom type="cylinder" rgba="0.5 0.6 0.8 0.4" group="3"/></default>',
        "  </default>",
        '  <visual><global offwidth="1280" offheight="720"/></visual>',
        "  <asset>",
        '    <texture name="grid" type="2d" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3" width="512" height="512"/>',
        '    <material name="grid" texture="grid" texrepeat="10 10" reflectance="0.1"/>',
        "  </asset>",
        "  <worldbody>",
        '    <light pos="0 5 4" dir="0 -1 -0.6" directional="true"/>',
        '    <geom name="ground" type="plane" zaxis="0 1 0" size="100 2 0.1" material="grid"/>',
        '    <camera name="track" mode="trackcom" pos="0 0.3 3.5" xyaxes="1 0 0 0 1 0"/>',
        *body_lines,
        "  </worldbody>",
        "  <contact>",
        *[f"    {p}" for p in pairs],
        "  </contact>",
        "  <equality>",
        *[f"    {e}" for e in equalities],
        "  </equality>",
        "  <tendon>",
        *[f"    {t}" for t in tendons],
        "  </tendon>",
        "  <actuator>",
        *[f"    {a}" for a in actuators],
        "  </actuator>",
        "  <keyframe>",
        f'    <key name="default" qpos="{_f(key_qpos)}"{act}/>',
        "  </keyframe>",
        "</mujoco>",
    ]
    return "\n".join(xml) + "\n"


def hunt_crossley_default_force(model: osim.OsimModel) -> float:
    """Total vertical Hunt-Crossley force (N) of the foot spheres at the default pose, at rest."""
    frames = osim.body_frames(model, {})
    hc = {g: f for f in model.contact_forces for g in f.geometry}
    total = 0.0
    for s in model.contact_spheres:
        r, o = frames[s.body]
        depth = s.radius - (o + r @ s.location)[1]
        if depth > 0:
            e_eff = hc[s.name].stiffness / 2**1.5  # two equal stiffnesses in series
            total += 4 / 3 * e_eff * np.sqrt(s.radius) * depth**1.5
    return total


def mujoco_default_force(xml: str) -> float:
    """Total normal force (N) of the foot-ground contacts at the keyframe, at rest, in MuJoCo."""
    import mujoco

    from l2r_jax.envs.model import at_rest

    m = mujoco.MjModel.from_xml_string(xml)
    d = at_rest(m)
    force = np.zeros(6)
    total = 0.0
    ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    for i in range(d.ncon):
        if ground in (d.contact[i].geom1, d.contact[i].geom2):
            mujoco.mj_contactForce(m, d, i, force)
            total += force[0]
    return total


def convert(osim_path: str | Path, cfg: ConvertConfig = ConvertConfig()):
    """Return (MJCF text, report) for an .osim file, contact stiffness tuned (module doc)."""
    model = osim.load(osim_path)
    target = hunt_crossley_default_force(model)
    xml, report = build_mjcf(model, cfg, contact_stiffness=1.0)
    lo, hi = 1e2, 1e6  # direct solref stiffness (1/s^2), bisected in log space
    for _ in range(30):
        k = np.sqrt(lo * hi)
        xml = _rebuild(xml, k, cfg)
        if mujoco_default_force(xml) < target:
            lo = k
        else:
            hi = k
    k = float(np.sqrt(lo * hi))
    xml = _rebuild(xml, k, cfg)
    report["contact"] = {
        "stiffness": k,
        "hunt_crossley_default_force_N": target,
        "mujoco_default_force_N": mujoco_default_force(xml),
    }
    header = _header(model, cfg, report)
    return xml.replace(
        '<mujoco model="gait9dof18musc">', header + '<mujoco model="gait9dof18musc">', 1
    ), report


def _rebuild(xml: str, k: float, cfg: ConvertConfig) -> str:
    """Replace the foot-ground solref of an MJCF made by build_mjcf."""
    import re

    damping = 2 * cfg.contact_dampratio * np.sqrt(k)
    return re.sub(r'(<pair name="ground-[^"]+"[^>]*solref=")[^"]*"', rf'\g<1>{-k:.9g} {-damping:.9g}"', xml)


def _header(model: osim.OsimModel, cfg: ConvertConfig, report) -> str:
    knee = max(v["max_centre_error_m"] for v in report["knee"].values())
    return (
        "<!--\n"
        "  gait9dof18musc: the NIPS 2017 Learning-to-Run model, converted for MuJoCo / MJX.\n"
        "  Generated by `python -m l2r_jax.convert gait9dof18musc.osim` (l2r_jax); do not edit by hand.\n"
        f"  Source: OpenSim model '{model.name}' from the osim-rl 3.0.11 sdist.\n"
        "  Original model: Delp, Seth, Anderson, Ong and colleagues, Stanford Neuromuscular Biomechanics\n"
        "  Laboratory (NMBL); licence Creative Commons Attribution 3.0 (CC BY 3.0),\n"
        "  http://creativecommons.org/licenses/by/3.0/ . This conversion is a derivative work under the\n"
        "  same licence. Skeleton: quartic knee translation (max error "
        f"{knee * 1000:.3f} mm); timestep {cfg.timestep} s,\n"
        f"  Newton solver, {cfg.iterations} iterations. The OpenSim-like physics (l2r_jax.physics.step) reads its\n"
        "  Thelen muscles, polynomial paths and Hunt-Crossley parameters from <custom>. The MuJoCo physics\n"
        "  uses the <muscle> actuators (rigid tendons; fixed path points and wrapping cylinders in place of\n"
        "  conditional and moving ones) and the contact pairs (foot contact stiffness "
        f"{report['contact']['stiffness']:.6g} 1/s^2, direct solref).\n"
        "-->\n"
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("osim", help="path to gait9dof18musc.osim")
    parser.add_argument("-o", "--output", required=True, help="MJCF file to write")
    parser.add_argument("--report", help="also write the conversion report as JSON here")
    parser.add_argument("--timestep", type=float, default=ConvertConfig.timestep)
    args = parser.parse_args(argv)
    if not Path(args.osim).is_file():
        parser.error(f"no such file: {args.osim}")
    xml, report = convert(args.osim, ConvertConfig(timestep=args.timestep))
    Path(args.output).write_text(xml)
    if args.report:
        Path(args.report).write_text(json.dumps(report, indent=2))
    knee = max(v["max_centre_error_m"] for v in report["knee"].values())
    print(
        f"wrote {args.output}: knee centre max error {knee * 1000:.3f} mm, "
        f"contact force at default pose {report['contact']['mujoco_default_force_N']:.1f} N "
        f"(Hunt-Crossley {report['contact']['hunt_crossley_default_force_N']:.1f} N)"
    )


if __name__ == "__main__":
    sys.exit(main())
