"""Simbody's ``HuntCrossleyForce`` as OpenSim 4.6 runs it, for the planar model, over numpy or jax.numpy.

Restated from Simbody's ``HuntCrossleyForceImpl`` (``calcForce`` and its ``Parameters``). Simbody
stores each surface's stiffness E (OpenSim's ``stiffness`` property, N/m^2) as e = E^(2/3). For a
point contact of penetration depth d (m) between surfaces 1 and 2 of effective radius R (m):

    s1 = e2 / (e1 + e2),  k = e1 s1           (two equal surfaces: k^(3/2) = E / 2^(3/2))
    c  = c1 s1 + c2 (1 - s1)                  (dissipation, s/m)
    fH = 4/3 k d sqrt(R k d)                  (Hertz)
    f  = fH (1 + 3/2 c vn)                    vn: approach speed (m/s), > 0 while penetrating deeper
    friction = f (min(vr, 1) (mu_d + 2 (mu_s - mu_d) / (1 + vr^2)) + mu_v |vt|),  vr = |vt| / v_trans,
               against the tangential slip velocity vt (m/s) of the body point at the contact point

(The E^(2/3) in ``Parameters`` is easy to miss: read ``calcForce`` alone and the law looks
100 times stiffer for the foot spheres; OpenSim's measured standing forces, 297 N under each heel
and 487 N under each toe, agree with it as stated here, and a test checks them.)

Simbody returns from the whole contact set at the first contact whose f <= 0 (the dissipation
exceeding the elastic force while separating faster than 1 / (1.5 c)): that contact and every
later contact of its set get no force (``apply_early_return``). The contact point lies halfway
between the two surfaces' deepest points (for k1 == k2).

Sign conventions here: forces act on the foot sphere (surface 2); normals point from surface 1
(the ground or an obstacle) into the sphere.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class Material:
    """Hunt-Crossley parameters of one contact pair, combined as Simbody combines two surfaces."""

    stiffness: float  # k of the combined pair: (N/m^2)^(2/3), raised to 3/2 in the law
    dissipation: float  # c (s/m)
    static_friction: float
    dynamic_friction: float
    viscous_friction: float  # s/m
    transition_velocity: float  # m/s

    @classmethod
    def combine(
        cls,
        stiffness1: float,
        dissipation1: float,
        stiffness2: float,
        dissipation2: float,
        friction1: tuple[float, float, float] = (0.0, 0.0, 0.0),
        friction2: tuple[float, float, float] | None = None,
        transition_velocity: float = 0.01,
    ) -> Material:
        """Two surfaces' OpenSim parameters combined: stiffness (N/m^2), dissipation (s/m), and
        (static, dynamic, viscous) friction, each pair of coefficients as 2 a b / (a + b) (0 when
        both are 0); ``friction2`` defaults to ``friction1``."""
        e1, e2 = stiffness1 ** (2.0 / 3.0), stiffness2 ** (2.0 / 3.0)
        s1 = e2 / (e1 + e2)
        friction2 = friction1 if friction2 is None else friction2
        mean = [2 * a * b / (a + b) if a + b != 0 else 0.0 for a, b in zip(friction1, friction2)]
        return cls(e1 * s1, dissipation1 * s1 + dissipation2 * (1 - s1), *mean, transition_velocity)


def hertz_force(xp, material: Material, radius, depth):
    """fH (N): 4/3 k d sqrt(R k d), 0 where not in contact (depth <= 0). ``radius``: effective (m)."""
    d = xp.maximum(depth, 0.0)
    k = material.stiffness
    return 4.0 / 3.0 * k * d * xp.sqrt(radius * k * d)


def normal_force(xp, material: Material, radius, depth, approach_speed):
    """f (N): Hertz times (1 + 3/2 c vn); <= 0 means Simbody's early return (see module doc)."""
    return hertz_force(xp, material, radius, depth) * (1.0 + 1.5 * material.dissipation * approach_speed)


def friction_force(xp, material: Material, normal, slip_speed):
    """Magnitude (N) of the friction against a slip speed |vt| (m/s) >= 0 for normal force ``normal``."""
    vr = slip_speed / material.transition_velocity
    mu_s, mu_d = material.static_friction, material.dynamic_friction
    return normal * (
        xp.minimum(vr, 1.0) * (mu_d + 2.0 * (mu_s - mu_d) / (1.0 + vr * vr))
        + material.viscous_friction * slip_speed
    )


def apply_early_return(xp, in_contact, normal):
    """(..., n) mask of the contacts of one set (in Simbody's order along the last axis) that get
    their force: those before the first contact in contact with a normal force <= 0."""
    stops = in_contact & (normal <= 0.0)
    return ~(xp.cumsum(stops.astype(np.int32), axis=-1) > 0)


# -- the planar model's contacts -----------------------------------------------------------
#
# The foot spheres move in the x-y plane; ``jac`` holds, per sphere, the rows (x, y, omega_z) of the
# Jacobian of its centre's velocity and its body's angular velocity (nv columns), so that a force
# (Fx, Fy) at a point p of the body maps to the generalized force Jx(p)^T Fx + Jy(p)^T Fy with
# Jx(p) = J_x - (p - c)_y J_omega and Jy(p) = J_y + (p - c)_x J_omega. Each function returns that
# generalized force (nv,), the damping matrix (nv, nv) -d(force)/d(qvel) of the velocity terms (the
# dissipation and the friction ramp) and the stiffness matrix (nv, nv) -d(force)/d(qpos) of the
# normal forces, for a step implicit in both.


def friction_slope(xp, material: Material, normal, slip_speed):
    """d(friction)/d|vt| (N s/m) at slip speed |vt| (m/s), floored at 0 (for the implicit step)."""
    vr = slip_speed / material.transition_velocity
    mu_s, mu_d = material.static_friction, material.dynamic_friction
    decay = -4.0 * (mu_s - mu_d) * vr / (1.0 + vr * vr) ** 2  # d/dvr of 2 (mu_s - mu_d) / (1 + vr^2)
    ramp = xp.where(vr < 1.0, mu_d + 2.0 * (mu_s - mu_d) / (1.0 + vr * vr) + vr * decay, decay)
    return xp.maximum(normal * (ramp / material.transition_velocity + material.viscous_friction), 0.0)


def ground_contacts(xp, material: Material, centres, radius, jac, qvel, sets: int):
    """Foot spheres against the ground half-space y < 0, with Simbody's early return per contact set.

    centres: (..., n, 3) sphere centres (m); radius: (n,) (m); jac: (..., n, 3, nv); qvel: (..., nv).
    The spheres come in ``sets`` contact sets of equal size, in Simbody's order within each (heel
    before toe). Returns (generalized force (..., nv), damping (..., nv, nv), stiffness (..., nv, nv),
    vertical force on each sphere (..., n) (N)). The contact point lies under the centre, halfway
    down the penetration."""
    depth = radius - centres[..., 1]
    lever = radius - 0.5 * depth  # height of the centre above the contact point
    jx = jac[..., 0, :] + lever[..., None] * jac[..., 2, :]  # (..., n, nv)
    jy = jac[..., 1, :]
    vx, vy = xp.einsum("...nv,...v->...n", jx, qvel), xp.einsum("...nv,...v->...n", jy, qvel)
    in_contact = depth > 0.0
    hertz = hertz_force(xp, material, radius, depth)
    normal = hertz * (1.0 + 1.5 * material.dissipation * -vy)
    shape = in_contact.shape[:-1] + (sets, -1)
    keep = apply_early_return(xp, in_contact.reshape(shape), normal.reshape(shape)).reshape(in_contact.shape)
    on = in_contact & keep
    normal = xp.where(on, normal, 0.0)
    slip = xp.abs(vx)
    fx = -xp.sign(vx) * friction_force(xp, material, normal, slip)
    force = xp.einsum("...nv,...n->...v", jx, fx) + xp.einsum("...nv,...n->...v", jy, normal)
    damp_y = xp.where(on, 1.5 * material.dissipation * hertz, 0.0)
    damp_x = xp.where(on, friction_slope(xp, material, normal, slip), 0.0)
    damping = _gram(xp, jy, damp_y) + _gram(xp, jx, damp_x)
    stiffness = _gram(xp, jy, 1.5 * normal / xp.maximum(depth, 1e-12))  # d f / d depth of d^(3/2)
    return force, damping, stiffness, normal


def _gram(xp, rows, weights):
    """sum_r weights_r rows_r^T rows_r: (..., nv, nv) from rows (..., r, nv) and weights (..., r)."""
    return xp.swapaxes(rows * weights[..., None], -1, -2) @ rows


def obstacle_contacts(xp, material: Material, centres, radius, jac, qvel, obstacles, obstacle_radius):
    """Foot spheres against fixed obstacle spheres centred in the plane z = 0 (no friction).

    obstacles: (..., k, 2) centres (x, y) (m); obstacle_radius: (..., k) (m); the rest as
    ``ground_contacts``. Sphere-sphere contact in 3-D (the feet sit at z = +-0.09 m). Simbody's early
    return needs a dissipation term below -1, unreachable with the obstacles' c = 1e-5 s/m short of
    separation speeds near 7e4 m/s: not modelled here. Returns (generalized force (..., nv),
    damping (..., nv, nv), stiffness (..., nv, nv))."""
    planar = xp.concatenate([obstacles, xp.zeros_like(obstacles[..., :1])], axis=-1)  # (..., k, 3)
    delta = centres[..., None, :, :] - planar[..., :, None, :]  # (..., k, n, 3)
    dist = xp.sqrt(xp.sum(delta * delta, axis=-1))
    depth = obstacle_radius[..., :, None] + radius - dist
    normal_dir = delta / xp.maximum(dist, 1e-12)[..., None]  # from the obstacle into the sphere
    offset = -(radius - 0.5 * depth)[..., None] * normal_dir  # contact point - sphere centre
    jac = jac[..., None, :, :, :]  # (..., 1, n, 3, nv)
    jx = jac[..., 0, :] - offset[..., 1:2] * jac[..., 2, :]  # (..., k, n, nv)
    jy = jac[..., 1, :] + offset[..., 0:1] * jac[..., 2, :]
    jn = normal_dir[..., 0:1] * jx + normal_dir[..., 1:2] * jy  # normal velocity row
    effective = obstacle_radius[..., :, None] * radius / (obstacle_radius[..., :, None] + radius)
    hertz = hertz_force(xp, material, effective, depth)
    approach = -xp.einsum("...knv,...v->...kn", jn, qvel)
    normal = xp.where(depth > 0.0, hertz * (1.0 + 1.5 * material.dissipation * approach), 0.0)
    rows = jn.reshape(jn.shape[:-3] + (-1, jn.shape[-1]))  # (..., k n, nv)
    flat = lambda a: a.reshape(rows.shape[:-1])
    force = xp.einsum("...r,...rv->...v", flat(normal), rows)
    damping = _gram(xp, rows, flat(1.5 * material.dissipation * hertz))
    stiffness = _gram(xp, rows, flat(1.5 * normal / xp.maximum(depth, 1e-12)))
    return force, damping, stiffness
