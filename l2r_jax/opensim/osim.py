"""Reading an OpenSim 3.x ``.osim`` model of a planar chain, and evaluating it in numpy.

This is the converter's view of the original ``gait9dof18musc.osim``: bodies, joints, muscles
with their path points (fixed, conditional and moving), ligaments and contact spheres. It also
evaluates the original geometry without OpenSim (forward kinematics of the planar chain and the
muscle path lengths), so that the converter can fit and measure its approximations.

Conventions are OpenSim's: y up, x forward, z to the right; m, rad, kg, N.
Only what the gait models use is supported: every joint rotates about z, every
``orientation_in_parent`` is zero, custom joints translate in x and y along splines of one
coordinate. Anything else raises ``ValueError``, never a silent approximation.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np


class SimmSpline:
    """OpenSim's ``SimmSpline``: the cubic spline of Forsythe, Malcolm and Moler (1977).

    End conditions: the third derivative at each end equals that of the cubic through the
    four nearest knots. Outside the knots the spline is extended linearly with its end slope.
    Two knots give a straight line.
    """

    def __init__(self, x, y):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if x.ndim != 1 or x.shape != y.shape or len(x) < 2 or np.any(np.diff(x) <= 0):
            raise ValueError(f"SimmSpline needs >= 2 strictly increasing knots, got x={x}")
        if len(x) == 3:
            raise ValueError("SimmSpline with 3 knots is not supported")
        self.x, self.y = x, y
        self.b, self.c, self.d = self._coefficients(x, y)

    @staticmethod
    def _coefficients(x, y):
        n = len(x)
        b, c, d = np.zeros(n), np.zeros(n), np.zeros(n)
        if n == 2:
            b[:] = (y[1] - y[0]) / (x[1] - x[0])
            return b, c, d
        # Tridiagonal system: b diagonal, d off-diagonal, c right-hand side.
        d[0] = x[1] - x[0]
        c[1] = (y[1] - y[0]) / d[0]
        for i in range(1, n - 1):
            d[i] = x[i + 1] - x[i]
            b[i] = 2.0 * (d[i - 1] + d[i])
            c[i + 1] = (y[i + 1] - y[i]) / d[i]
            c[i] = c[i + 1] - c[i]
        b[0], b[-1] = -d[0], -d[-2]
        c0 = c[2] / (x[3] - x[1]) - c[1] / (x[2] - x[0])
        cn = c[-2] / (x[-1] - x[-3]) - c[-3] / (x[-2] - x[-4])
        c[0] = c0 * d[0] ** 2 / (x[3] - x[0])
        c[-1] = -cn * d[-2] ** 2 / (x[-1] - x[-4])
        for i in range(1, n):
            t = d[i - 1] / b[i - 1]
            b[i] -= t * d[i - 1]
            c[i] -= t * c[i - 1]
        c[-1] /= b[-1]
        for i in range(n - 2, -1, -1):
            c[i] = (c[i] - d[i] * c[i + 1]) / b[i]
        b[-1] = (y[-1] - y[-2]) / d[-2] + d[-2] * (c[-2] + 2.0 * c[-1])
        for i in range(n - 1):
            b[i] = (y[i + 1] - y[i]) / d[i] - d[i] * (c[i + 1] + 2.0 * c[i])
            d[i] = (c[i + 1] - c[i]) / d[i]
            c[i] *= 3.0
        c[-1] *= 3.0
        d[-1] = d[-2]
        return b, c, d

    def __call__(self, q):
        q = np.asarray(q, dtype=float)
        k = np.clip(np.searchsorted(self.x, q, side="right") - 1, 0, len(self.x) - 1)
        dx = q - self.x[k]
        inside = self.y[k] + dx * (self.b[k] + dx * (self.c[k] + dx * self.d[k]))
        below = self.y[0] + (q - self.x[0]) * self.b[0]
        above = self.y[-1] + (q - self.x[-1]) * self.b[-1]
        return np.where(q < self.x[0], below, np.where(q > self.x[-1], above, inside))

    def derivative(self, q):
        """dy/dq: the end slopes outside the knots (``SimmSpline::calcDerivative``)."""
        q = np.asarray(q, dtype=float)
        k = np.clip(np.searchsorted(self.x, q, side="right") - 1, 0, len(self.x) - 1)
        dx = q - self.x[k]
        inside = self.b[k] + dx * (2.0 * self.c[k] + 3.0 * dx * self.d[k])
        return np.where(q < self.x[0], self.b[0], np.where(q > self.x[-1], self.b[-1], inside))


@dataclasses.dataclass(frozen=True)
class Coordinate:
    name: str
    default: float  # rad or m
    range: tuple[float, float]
    locked: bool


@dataclasses.dataclass(frozen=True)
class Body:
    name: str
    parent: str | None
    mass: float  # kg
    com: np.ndarray  # (3,) m, body frame
    inertia: np.ndarray  # (3,) kg m^2, principal moments about the centre of mass
    joint_type: str  # PlanarJoint, PinJoint, CustomJoint, WeldJoint; "" for ground
    joint_name: str
    location_in_parent: np.ndarray  # (3,) m
    coordinates: tuple[Coordinate, ...]
    translation_splines: tuple[SimmSpline, SimmSpline] | None  # CustomJoint: x(q), y(q) in parent


@dataclasses.dataclass(frozen=True)
class PathPoint:
    name: str
    body: str
    location: np.ndarray  # (3,) m, body frame (for moving points, the value at the default pose)
    condition: tuple[str, float, float] | None = None  # (coordinate, low, high): active inside
    moving: tuple[str, SimmSpline, SimmSpline, SimmSpline] | None = None  # (coordinate, x, y, z)

    def location_at(self, q: np.ndarray) -> np.ndarray:
        """Location in the body frame, (..., 3), for moving points at coordinate values q (the
        caller clamps q to the coordinate's range, as OpenSim does for the location)."""
        if self.moving is None:
            return np.broadcast_to(self.location, np.shape(q) + (3,))
        _, sx, sy, sz = self.moving
        return np.stack([sx(q), sy(q), sz(q)], axis=-1)

    def location_slope(self, q: np.ndarray) -> np.ndarray:
        """d(location)/dq in the body frame, (..., 3), at q not clamped (OpenSim's ``getdPointdQ``)."""
        if self.moving is None:
            return np.zeros(np.shape(q) + (3,))
        _, sx, sy, sz = self.moving
        return np.stack([s.derivative(q) for s in (sx, sy, sz)], axis=-1)

    def is_active(self, q: np.ndarray) -> np.ndarray:
        """Whether a conditional point is on the path at its coordinate's values q: inside its range
        widened by 1e-5 (``ConditionalPathPoint::isActive``); always True for other points."""
        if self.condition is None:
            return np.ones(np.shape(q), bool)
        _, lo, hi = self.condition
        return (q >= lo - CONDITION_TOLERANCE) & (q <= hi + CONDITION_TOLERANCE)


@dataclasses.dataclass(frozen=True)
class Muscle:
    name: str
    path: tuple[PathPoint, ...]
    max_isometric_force: float  # N
    optimal_fiber_length: float  # m
    tendon_slack_length: float  # m
    pennation_angle: float  # rad, at optimal fiber length
    max_contraction_velocity: float  # optimal fiber lengths per s
    activation_time_constant: float  # s
    deactivation_time_constant: float  # s
    fmax_tendon_strain: float
    fmax_muscle_strain: float
    kshape_active: float
    kshape_passive: float
    af: float
    flen: float
    fv_linear_extrap_threshold: float
    maximum_pennation_angle: float  # rad
    minimum_activation: float
    default_activation: float
    default_fiber_length: float  # m


@dataclasses.dataclass(frozen=True)
class Ligament:
    """``CoordinateLimitForce``, in the file's units (N m/deg, N m s/deg, deg)."""

    name: str
    coordinate: str
    upper_stiffness: float
    upper_limit: float
    lower_stiffness: float
    lower_limit: float
    damping: float
    transition: float


@dataclasses.dataclass(frozen=True)
class ContactSphere:
    name: str
    body: str
    location: np.ndarray  # (3,) m
    radius: float  # m


@dataclasses.dataclass(frozen=True)
class HuntCrossley:
    name: str
    geometry: tuple[str, ...]
    stiffness: float  # N/m^1.5 (Hertz)
    dissipation: float  # s/m
    static_friction: float
    dynamic_friction: float
    viscous_friction: float
    transition_velocity: float  # m/s


@dataclasses.dataclass(frozen=True)
class OsimModel:
    name: str
    credits: str
    gravity: np.ndarray
    bodies: tuple[Body, ...]  # parents before children
    muscles: tuple[Muscle, ...]
    ligaments: tuple[Ligament, ...]
    contact_spheres: tuple[ContactSphere, ...]
    contact_forces: tuple[HuntCrossley, ...]

    def body(self, name: str) -> Body:
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)

    @property
    def coordinates(self) -> dict[str, Coordinate]:
        return {c.name: c for b in self.bodies for c in b.coordinates}


# Thelen2003Muscle defaults of OpenSim 4.6 (Thelen2003Muscle::constructProperties) for
# properties a file may leave out.
_THELEN_DEFAULTS = dict(
    FmaxTendonStrain=0.04,
    FmaxMuscleStrain=0.6,
    KshapeActive=0.45,
    KshapePassive=5.0,
    Af=0.25,
    Flen=1.4,
    fv_linear_extrap_threshold=0.95,
    maximum_pennation_angle=float(np.arccos(0.1)),
    minimum_activation=0.01,
    activation_time_constant=0.015,
    deactivation_time_constant=0.05,
)
DEFAULT_FIBER_LENGTH = 0.1  # m: every muscle's fiber-length state after initializeState (the Muscle default)
DEFAULT_ACTIVATION = 0.05  # likewise, the activation state
CONDITION_TOLERANCE = 1e-5  # a conditional point is active this far outside its range


def _vec(text: str) -> np.ndarray:
    return np.array([float(v) for v in text.split()])


def _spline(el: ET.Element) -> SimmSpline:
    s = el.find("SimmSpline")
    if s is None:
        raise ValueError(f"only SimmSpline functions are supported, got {[c.tag for c in el]}")
    return SimmSpline(_vec(s.findtext("x")), _vec(s.findtext("y")))


def _coordinate(el: ET.Element) -> Coordinate:
    return Coordinate(
        name=el.get("name"),
        default=float(el.findtext("default_value", "0")),
        range=tuple(_vec(el.findtext("range"))),
        locked=el.findtext("locked", "false").strip() == "true",
    )


def _body(el: ET.Element) -> Body:
    name = el.get("name")
    inertia = np.array([float(el.findtext(f"inertia_{a}", "0")) for a in ("xx", "yy", "zz")])
    off_diag = [float(el.findtext(f"inertia_{a}", "0")) for a in ("xy", "xz", "yz")]
    if any(off_diag):
        raise ValueError(f"body {name}: products of inertia are not supported")
    holder = el.find("Joint")  # OpenSim 3's <Joint> holds the body's one joint, or nothing
    joints = [] if holder is None else list(holder)
    if not joints:
        return Body(
            name,
            None,
            float(el.findtext("mass")),
            _vec(el.findtext("mass_center")),
            inertia,
            "",
            "",
            np.zeros(3),
            (),
            None,
        )
    (joint,) = joints
    for tag in ("orientation_in_parent", "orientation", "location"):
        if np.any(_vec(joint.findtext(tag, "0 0 0"))):
            raise ValueError(f"joint {joint.get('name')}: non-zero {tag} is not supported")
    coords = tuple(_coordinate(c) for c in joint.iter("Coordinate"))
    splines = None
    if joint.tag == "CustomJoint":
        splines = _custom_joint_splines(joint, coords)
    elif joint.tag not in ("PlanarJoint", "PinJoint", "WeldJoint"):
        raise ValueError(f"joint type {joint.tag} is not supported")
    return Body(
        name=name,
        parent=joint.findtext("parent_body"),
        mass=float(el.findtext("mass")),
        com=_vec(el.findtext("mass_center")),
        inertia=inertia,
        joint_type=joint.tag,
        joint_name=joint.get("name"),
        location_in_parent=_vec(joint.findtext("location_in_parent")),
        coordinates=coords,
        translation_splines=splines,
    )


def _custom_joint_splines(joint: ET.Element, coords) -> tuple[SimmSpline, SimmSpline]:
    """Check a custom joint is a z rotation by its coordinate plus x, y splines of it."""
    (coord,) = coords
    axes = {a.get("name"): a for a in joint.iter("TransformAxis")}
    rot = axes["rotation1"]
    if (
        rot.findtext("coordinates").strip() != coord.name
        or not np.allclose(_vec(rot.findtext("axis")), [0, 0, 1])
        or not np.allclose(_vec(rot.find("function/LinearFunction/coefficients").text), [1, 0])
    ):
        raise ValueError(f"joint {joint.get('name')}: rotation1 must be the coordinate about z")
    for name in ("rotation2", "rotation3", "translation3"):
        if axes[name].findtext("coordinates", "").strip():
            raise ValueError(f"joint {joint.get('name')}: {name} must be constant zero")
    splines = []
    for name, axis in (("translation1", [1, 0, 0]), ("translation2", [0, 1, 0])):
        if not np.allclose(_vec(axes[name].findtext("axis")), axis):
            raise ValueError(f"joint {joint.get('name')}: {name} must be along {axis}")
        splines.append(_spline(axes[name].find("function")))
    return tuple(splines)


def _path_point(el: ET.Element) -> PathPoint:
    kw = dict(name=el.get("name"), body=el.findtext("body"), location=_vec(el.findtext("location")))
    if el.tag == "ConditionalPathPoint":
        lo, hi = _vec(el.findtext("range"))
        kw["condition"] = (el.findtext("coordinate").strip(), lo, hi)
    elif el.tag == "MovingPathPoint":
        coords = {el.findtext(f"{a}_coordinate").strip() for a in "xyz"}
        if len(coords) != 1:
            raise ValueError(f"moving point {kw['name']}: one coordinate for x, y, z expected")
        kw["moving"] = (coords.pop(), *(_spline(el.find(f"{a}_location")) for a in "xyz"))
    elif el.tag != "PathPoint":
        raise ValueError(f"path point type {el.tag} is not supported")
    return PathPoint(**kw)


def _muscle(el: ET.Element) -> Muscle:
    if el.find("GeometryPath/PathWrapSet/objects/*") is not None:
        raise ValueError(f"muscle {el.get('name')}: wrap objects are not supported")
    points = tuple(_path_point(p) for p in el.find("GeometryPath/PathPointSet/objects"))

    def prop(tag):
        return float(el.findtext(tag, str(_THELEN_DEFAULTS.get(tag, "nan"))))

    return Muscle(
        name=el.get("name"),
        path=points,
        max_isometric_force=prop("max_isometric_force"),
        optimal_fiber_length=prop("optimal_fiber_length"),
        tendon_slack_length=prop("tendon_slack_length"),
        pennation_angle=prop("pennation_angle_at_optimal"),
        max_contraction_velocity=prop("max_contraction_velocity"),
        activation_time_constant=prop("activation_time_constant"),
        deactivation_time_constant=prop("deactivation_time_constant"),
        fmax_tendon_strain=prop("FmaxTendonStrain"),
        fmax_muscle_strain=prop("FmaxMuscleStrain"),
        kshape_active=prop("KshapeActive"),
        kshape_passive=prop("KshapePassive"),
        af=prop("Af"),
        flen=prop("Flen"),
        fv_linear_extrap_threshold=prop("fv_linear_extrap_threshold"),
        maximum_pennation_angle=prop("maximum_pennation_angle"),
        minimum_activation=prop("minimum_activation"),
        default_activation=float(el.findtext("default_activation", str(DEFAULT_ACTIVATION))),
        default_fiber_length=float(el.findtext("default_fiber_length", str(DEFAULT_FIBER_LENGTH))),
    )


def load(path: str | Path) -> OsimModel:
    """Parse an ``.osim`` file (OpenSim document version 3.x layout)."""
    # OpenSim 3 writes tags such as <HuntCrossleyForce::ContactParametersSet>, which are not XML.
    root = ET.fromstring(Path(path).read_text().replace("::", "__"))
    model = root.find("Model")
    if model is None:
        raise ValueError(f"{path}: no <Model> element; is this an OpenSim model file?")
    bodies = [_body(b) for b in model.find("BodySet/objects")]
    order, placed = [], set()
    while len(order) < len(bodies):  # parents before children
        added = [b for b in bodies if b.name not in placed and (b.parent is None or b.parent in placed)]
        if not added:
            raise ValueError(f"{path}: the body tree is not connected")
        order += added
        placed |= {b.name for b in added}
    forces = model.find("ForceSet/objects")
    muscles = tuple(_muscle(m) for m in forces.iter("Thelen2003Muscle"))
    ligaments = tuple(
        Ligament(
            name=f.get("name"),
            coordinate=f.findtext("coordinate").strip(),
            **{
                k: float(f.findtext(k))
                for k in (
                    "upper_stiffness",
                    "upper_limit",
                    "lower_stiffness",
                    "lower_limit",
                    "damping",
                    "transition",
                )
            },
        )
        for f in forces.iter("CoordinateLimitForce")
    )
    contact_forces = tuple(
        HuntCrossley(
            name=f.get("name"),
            geometry=tuple(f.findtext(".//geometry").split()),
            stiffness=float(f.findtext(".//stiffness")),
            dissipation=float(f.findtext(".//dissipation")),
            static_friction=float(f.findtext(".//static_friction")),
            dynamic_friction=float(f.findtext(".//dynamic_friction")),
            viscous_friction=float(f.findtext(".//viscous_friction")),
            transition_velocity=float(f.findtext("transition_velocity")),
        )
        for f in forces.iter("HuntCrossleyForce")
    )
    spheres = tuple(
        ContactSphere(
            s.get("name"), s.findtext("body_name"), _vec(s.findtext("location")), float(s.findtext("radius"))
        )
        for s in model.iter("ContactSphere")
    )
    return OsimModel(
        name=model.get("name"),
        credits=(model.findtext("credits") or "").strip(),
        gravity=_vec(model.findtext("gravity")),
        bodies=tuple(order),
        muscles=muscles,
        ligaments=ligaments,
        contact_spheres=spheres,
        contact_forces=contact_forces,
    )


def _rotz(theta):
    c, s = np.cos(theta), np.sin(theta)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def body_frames(model: OsimModel, q: dict[str, np.ndarray]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Ground-frame (rotation (..., 3, 3), origin (..., 3)) of every body.

    ``q`` maps coordinate names to values (broadcastable arrays); missing coordinates take
    their default. Locked coordinates always take their default.
    """
    coords = model.coordinates
    shape = np.broadcast_shapes(*(np.shape(v) for v in q.values())) if q else ()

    def value(name):
        c = coords[name]
        v = c.default if c.locked else q.get(name, c.default)
        return np.broadcast_to(np.asarray(v, dtype=float), shape)

    frames = {}
    for b in model.bodies:
        if b.parent is None:
            frames[b.name] = (np.broadcast_to(np.eye(3), shape + (3, 3)), np.zeros(shape + (3,)))
            continue
        rp, op = frames[b.parent]
        offset = np.broadcast_to(b.location_in_parent, shape + (3,))
        angle = np.zeros(shape)
        if b.joint_type == "PlanarJoint":
            tilt, tx, ty = (value(c.name) for c in b.coordinates)
            angle = tilt
            offset = offset + np.stack([tx, ty, np.zeros(shape)], -1)
        elif b.joint_type == "PinJoint":
            angle = value(b.coordinates[0].name)
        elif b.joint_type == "CustomJoint":
            angle = value(b.coordinates[0].name)
            sx, sy = b.translation_splines
            offset = offset + np.stack([sx(angle), sy(angle), np.zeros(shape)], -1)
        origin = op + np.einsum("...ij,...j->...i", rp, offset)
        frames[b.name] = (np.einsum("...ij,...jk->...ik", rp, _rotz(angle)), origin)
    return frames


def _coordinate_value(model: OsimModel, q: dict[str, np.ndarray], name: str, shape) -> np.ndarray:
    return np.broadcast_to(np.asarray(q.get(name, model.coordinates[name].default), dtype=float), shape)


def _path_length(
    model: OsimModel,
    muscle: Muscle,
    q: dict[str, np.ndarray],
    at: dict[str, np.ndarray],
    clamp_moving: bool = True,
):
    """Path length at poses ``q`` with the active points and moving-point locations of poses ``at``,
    moving points displaced along their slope by q - at (``at`` = ``q``: the length itself); with
    ``clamp_moving`` False, moving points follow their splines beyond their coordinate's range."""
    frames = body_frames(model, q)
    shape = next(iter(frames.values()))[1].shape[:-1]
    points, active = [], []
    for p in muscle.path:
        r, o = frames[p.body]
        local = p.location
        if p.moving is not None:
            name = p.moving[0]
            value, value_at = (_coordinate_value(model, d, name, shape) for d in (q, at))
            lo, hi = model.coordinates[name].range if clamp_moving else (-np.inf, np.inf)
            local = (
                p.location_at(np.clip(value_at, lo, hi))
                + p.location_slope(value_at) * (value - value_at)[..., None]
            )
        points.append(o + np.einsum("...ij,...j->...i", r, np.broadcast_to(local, shape + (3,))))
        active.append(
            p.is_active(_coordinate_value(model, at, p.condition[0], shape))
            if p.condition
            else np.ones(shape, bool)
        )
    length = np.zeros(shape)
    last = points[0]
    for pt, on in zip(points[1:], active[1:]):
        seg = np.linalg.norm(pt - last, axis=-1)
        length = length + np.where(on, seg, 0.0)
        last = np.where(on[..., None], pt, last)
    return length


def path_length(
    model: OsimModel, muscle: Muscle, q: dict[str, np.ndarray], clamp_moving: bool = True
) -> np.ndarray:
    """Length (m) of the muscle's geometry path (``GeometryPath::getLength``): straight segments
    between active points; conditional points active within their range +- 1e-5; moving points
    placed at their coordinate clamped to its range. With ``clamp_moving`` False, moving points
    follow their splines (extended linearly) beyond the range instead: a path whose slope there is
    OpenSim's moment arm (``path_moment_arm``) though its length is not OpenSim's, the target of
    the MuJoCo tendons' fit (``l2r_jax.opensim.convert``)."""
    return _path_length(model, muscle, q, q, clamp_moving)


def path_moment_arm(
    model: OsimModel, muscle: Muscle, q: dict[str, np.ndarray], coordinate: str, h: float = 1e-6
) -> np.ndarray:
    """Moment arm (m) about ``coordinate`` as OpenSim applies the tension (``computeMomentArm``):
    -dL/dq with the active points of the pose, and moving points moving along their spline's slope
    at the unclamped coordinate (``getdPointdQ``). Equal to -dL/dq except where a moving point's
    coordinate is outside its range (there the length stays, the slope does not)."""
    up, down = dict(q), dict(q)
    value = np.asarray(q.get(coordinate, model.coordinates[coordinate].default), dtype=float)
    up[coordinate], down[coordinate] = value + h, value - h
    return -(_path_length(model, muscle, up, q) - _path_length(model, muscle, down, q)) / (2 * h)


def thelen_curves(muscle: Muscle, fiber: np.ndarray):
    """Thelen 2003 active and passive force-length multipliers at normalized fiber length."""
    active = np.exp(-((fiber - 1.0) ** 2) / muscle.kshape_active)
    kpe, e0 = muscle.kshape_passive, muscle.fmax_muscle_strain
    passive = np.where(fiber > 1.0, (np.exp(kpe * (fiber - 1.0) / e0) - 1.0) / (np.exp(kpe) - 1.0), 0.0)
    return active, passive


def thelen_tendon_force(muscle: Muscle, strain: np.ndarray) -> np.ndarray:
    """Thelen 2003 tendon force per max isometric force: exponential toe, then linear."""
    e0 = muscle.fmax_tendon_strain
    e_toe, f_toe, k_toe, k_lin = 0.609 * e0, 1.0 / 3.0, 3.0, 1.712 / e0
    toe = f_toe / (np.exp(k_toe) - 1.0) * (np.exp(k_toe * np.clip(strain, 0, e_toe) / e_toe) - 1.0)
    return np.where(strain > e_toe, k_lin * (strain - e_toe) + f_toe, np.where(strain > 0, toe, 0.0))


def static_tendon_force(muscle: Muscle, length: np.ndarray, activation: float, compliant: bool = True):
    """Tendon force (N) of the muscle held at musculotendon length ``length`` (m), at rest.

    Compliant: the fiber length where tendon and fiber forces balance (bisection), OpenSim's
    static equilibrium. Rigid: the tendon stays at its slack length.
    """
    lo, ls, a0 = muscle.optimal_fiber_length, muscle.tendon_slack_length, muscle.pennation_angle
    h = lo * np.sin(a0)
    length = np.asarray(length, dtype=float)

    def fiber_force_along(l_f):  # fiber force projected on the tendon, N
        cos_a = np.sqrt(np.maximum(l_f**2 - h**2, 0.0)) / l_f
        active, passive = thelen_curves(muscle, l_f / lo)
        return muscle.max_isometric_force * (activation * active + passive) * cos_a

    if not compliant:
        l_f = np.sqrt(h**2 + np.maximum(length - ls, 0.0) ** 2)
        return fiber_force_along(np.maximum(l_f, h + 1e-9))
    low = np.full_like(length, h + 1e-9)
    high = np.sqrt(h**2 + np.maximum(length - ls, 0.0) ** 2) + 1e-9  # tendon at slack: most fiber
    for _ in range(60):
        mid = 0.5 * (low + high)
        along = np.sqrt(np.maximum(mid**2 - h**2, 0.0))
        tendon = muscle.max_isometric_force * thelen_tendon_force(muscle, (length - along - ls) / ls)
        fiber = fiber_force_along(mid)
        low, high = np.where(tendon > fiber, mid, low), np.where(tendon > fiber, high, mid)
    along = np.sqrt(np.maximum((0.5 * (low + high)) ** 2 - h**2, 0.0))
    return muscle.max_isometric_force * thelen_tendon_force(muscle, (length - along - ls) / ls)
