"""The OpenSim-like physics: OpenSim's muscles and contacts as forces on MuJoCo's skeleton.

MuJoCo (C or MJX) computes the skeleton's kinematics, mass matrix, bias forces and the knee's
equality constraints; this module adds the forces OpenSim 4.6 computes for ``gait9dof18musc``,
written over ``xp`` (numpy or jax.numpy) so that the MJX env and the C MuJoCo env share them:

- 18 ``Thelen2003Muscle`` with compliant tendons (``l2r_jax.physics.muscle``) along piecewise polynomial
  paths (``l2r_jax.physics.paths``), applying their tendon tension as generalized forces;
- Simbody's Hunt-Crossley contact of the four foot spheres with the ground and the obstacles
  (``l2r_jax.physics.contact``), applied at the contact points through the spheres' Jacobians;
- the ligaments (``l2r_jax.envs.model.ligament_torques``).

One physics step of ``timestep`` seconds (``step`` in the envs) is:

1. MuJoCo's position and velocity stages at (q, v);
2. muscles: the activation by a Runge-Kutta step, then the fiber length by a backward Euler
   step (``muscle.implicit_fiber_step``) at the path length the skeleton's velocity leads to by the
   step's end; the tendon force of the new fiber length acts over the step;
3. contacts and ligaments at (q, v); the sum goes into ``qfrc_applied``;
4. MuJoCo's acceleration and constraint stages give qacc;
5. v' = v + h (M + h D + h^2 K)^-1 M qacc, with D the contacts' damping (their dissipation and
   friction ramp: the friction ramp alone would need steps below 1 ms explicitly) and K their
   normal stiffness (the obstacles' is 14 times the ground's); q' = q + h v' (every joint is a hinge
   or a slide).

The 2017 reset does not equilibrate the muscles: every fiber starts at 0.1 m, far from equilibrium,
with tendon forces up to 147 kN (glut_max) that relax within about 0.1 ms. A fixed step cannot
follow that transient, and its impulse decides how the episode starts (without it the body falls
0.06 s later at zero excitation). ``reset_transient`` integrates it once, at the reset pose, on a
fine geometric grid over ``TRANSIENT_SECONDS``: the env starts the fibers from its end and applies
its impulse over the first physics step (``PENDING_IMPULSE``).

Muscle state lives in ``mjData.userdata`` (C and MJX alike): ``USERDATA`` names the slices.
Units: m, s, N, rad.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from l2r_jax.mjcf import custom_numeric, custom_text
from l2r_jax.names import FOOT_SPHERES, LEG_JOINTS, MUSCLE_NAMES
from l2r_jax.physics import contact, muscle, paths

N_MUSCLES = len(MUSCLE_NAMES)
# mjData.userdata: activation (18,), fiber length (18,) m, fiber velocity (18,) m/s (the last step's:
# the implicit step's first guess), and the generalized impulse still to apply on the leg joints (6,) N m s.
ACTIVATION = slice(0, N_MUSCLES)
FIBER_LENGTH = slice(N_MUSCLES, 2 * N_MUSCLES)
FIBER_VELOCITY = slice(2 * N_MUSCLES, 3 * N_MUSCLES)
PENDING_IMPULSE = slice(3 * N_MUSCLES, 3 * N_MUSCLES + len(LEG_JOINTS))
USERDATA_SIZE = PENDING_IMPULSE.stop

# Chosen by measurement (benchmarks/integration.py, against OpenSim): the physics step, 4 per 10 ms
# control step (the MJCF's 1.25 ms is the MuJoCo physics'); the reset transient integrated apart;
# the Newton iterations of each implicit fiber step, from the last step's velocity.
TIMESTEP = 2.5e-3  # s
TRANSIENT_SECONDS = 5e-4  # s
TRANSIENT_STEPS = 200  # geometric steps from 1e-3 of TRANSIENT_SECONDS / TRANSIENT_STEPS on
NEWTON_ITERATIONS = 2
FOOT_SETS = 2  # contact sets of the foot spheres (foot_r: r_heel, r_toe; foot_l: l_heel, l_toe)


@dataclasses.dataclass(frozen=True, eq=False)
class Physics:
    """What the OpenSim-like physics needs of a compiled model (``from_model``)."""

    muscles: muscle.Thelen2003
    paths: paths.PathPolynomials
    ground: contact.Material  # foot spheres against the ground
    obstacle: contact.Material  # foot spheres against an obstacle
    leg_qpos: np.ndarray  # (6,) qpos addresses of LEG_JOINTS
    leg_dofs: np.ndarray  # (6,) dof addresses of LEG_JOINTS
    sphere_geoms: np.ndarray  # (4,) FOOT_SPHERES order
    sphere_bodies: np.ndarray  # (4,)
    sphere_radius: np.ndarray  # (4,) m
    sphere_dofs: np.ndarray  # (4, nv) 1.0 where the dof moves the sphere's body, else 0.0
    root_body: int  # the body whose subtree_com MuJoCo's cdof refers to (the pelvis)
    timestep: float  # s
    newton_iterations: int  # per implicit fiber step
    reset_fiber_length: np.ndarray  # (18,) m, after the reset transient
    reset_impulse: np.ndarray  # (18, 6) N m s on the leg joints per unit strength of each muscle

    @classmethod
    def from_model(
        cls,
        m: mujoco.MjModel,
        newton_iterations: int = NEWTON_ITERATIONS,
        transient_seconds: float = TRANSIENT_SECONDS,
    ) -> Physics:
        """Read the muscles, paths and contact materials the converter stored in the MJCF's custom
        data; integrate at ``m.opt.timestep`` with ``newton_iterations`` per fiber step and the reset
        transient over ``transient_seconds`` (0: none, the fibers start at their default length)."""
        if type(newton_iterations) is not int or newton_iterations < 1:
            raise ValueError(f"newton_iterations must be an int >= 1, got {newton_iterations!r}")
        if not 0.0 <= transient_seconds < m.opt.timestep:
            raise ValueError(
                f"transient_seconds must be in [0, timestep {m.opt.timestep} s), got {transient_seconds!r}"
            )
        muscles = muscle.Thelen2003.from_rows(
            np.stack([custom_numeric(m, f"muscle:{n}") for n in MUSCLE_NAMES])
        )
        path = paths.PathPolynomials.from_paths([_path(m, n) for n in MUSCLE_NAMES])
        ground, obstacle = (_material(custom_numeric(m, f"hunt_crossley:{n}")) for n in ("foot", "obstacle"))
        if m.nq != m.nv or np.any(
            (m.jnt_type != mujoco.mjtJoint.mjJNT_HINGE) & (m.jnt_type != mujoco.mjtJoint.mjJNT_SLIDE)
        ):
            raise ValueError(
                "the OpenSim-like physics integrates q' = q + h v: every joint must be a hinge or a slide"
            )
        joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in LEG_JOINTS]
        geoms = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in FOOT_SPHERES])
        if min(joints) < 0 or geoms.min() < 0:
            raise ValueError(f"model lacks one of the joints {LEG_JOINTS} or the spheres {FOOT_SPHERES}")
        leg_qpos = m.jnt_qposadr[joints].copy()
        keyframe = m.key_qpos[0] if m.nkey else m.qpos0
        fiber, impulse = reset_transient(muscles, path, keyframe[leg_qpos], transient_seconds)
        bodies = m.geom_bodyid[geoms].copy()
        dofs = np.array(
            [[_ancestor(m, m.dof_bodyid[j], b) for j in range(m.nv)] for b in bodies], dtype=np.float64
        )
        if len(set(m.body_rootid[bodies])) != 1:
            raise ValueError("the foot spheres must hang from one root body")
        return cls(
            muscles,
            path,
            ground,
            obstacle,
            leg_qpos,
            m.jnt_dofadr[joints].copy(),
            geoms,
            bodies,
            m.geom_size[geoms, 0].copy(),
            dofs,
            int(m.body_rootid[bodies[0]]),
            float(m.opt.timestep),
            newton_iterations,
            fiber,
            impulse,
        )

    def initial_userdata(self, strength_scale) -> np.ndarray:
        """(USERDATA_SIZE,) the muscle state after a 2017 reset; ``strength_scale``: (18,) multipliers
        of max isometric force."""
        out = np.zeros(USERDATA_SIZE)
        out[ACTIVATION] = self.muscles.default_activation
        out[FIBER_LENGTH] = self.reset_fiber_length
        out[PENDING_IMPULSE] = np.asarray(strength_scale) @ self.reset_impulse
        return out


def _ancestor(m: mujoco.MjModel, ancestor: int, body: int) -> bool:
    """Whether ``ancestor`` is ``body`` or one of its parents."""
    while body > 0:
        if body == ancestor:
            return True
        body = m.body_parentid[body]
    return False


def _path(m: mujoco.MjModel, name: str) -> paths.MusclePath:
    switch = custom_text(m, f"path_switch:{name}")
    head = custom_numeric(m, f"path:{name}")
    pieces = [custom_numeric(m, f"path:{name}:{k}") for k in range(int(head[1]))]
    return paths.MusclePath.parse(
        tuple(custom_text(m, f"path_coordinates:{name}").split()),
        None if switch == paths.NO_SWITCH else switch,
        [head, *pieces],
    )


def _material(values) -> contact.Material:
    """Both surfaces of a contact pair with one OpenSim parameter row (stiffness, dissipation,
    static, dynamic, viscous friction, transition velocity), as a HuntCrossleyForce gives them."""
    stiffness, dissipation, *friction, transition = values
    return contact.Material.combine(
        stiffness, dissipation, stiffness, dissipation, tuple(friction), transition_velocity=transition
    )


def reset_transient(
    p: muscle.Thelen2003, path: paths.PathPolynomials, q_leg: np.ndarray, seconds: float = TRANSIENT_SECONDS
):
    """(fiber lengths (18,) m, impulse (18, 6) N m s per unit strength) of the muscles' relaxation
    from their default state at leg pose ``q_leg`` over ``seconds``, the skeleton held and the
    activation at its default: backward Euler on a geometric grid (float64, numpy)."""
    length, arms = paths.lengths_and_arms(np, path, np.asarray(q_leg, dtype=np.float64))
    fraction = (np.geomspace(1e-3, 1.0, TRANSIENT_STEPS + 1) - 1e-3) / (1.0 - 1e-3)
    edges = seconds * fraction
    a, fiber = p.default_activation, p.default_fiber_length.copy()
    impulse_per_fmax = np.zeros(p.size)
    for dt in np.diff(edges) if seconds > 0 else ():
        new, _ = muscle.implicit_fiber_step(np, p, a, fiber, length, dt, np.zeros(p.size), 8)
        impulse_per_fmax += (
            0.5
            * dt
            * (
                muscle.tendon_force_per_fmax(np, p, fiber, length)
                + muscle.tendon_force_per_fmax(np, p, new, length)
            )
        )
        fiber = new
    per_muscle = (
        (impulse_per_fmax * p.max_isometric_force)[:, None, None] * arms[:, :, None] * path.to_coordinates
    )
    return fiber, per_muscle.sum(axis=1)


def advance_muscles(
    xp,
    p: muscle.Thelen2003,
    excitation,
    activation,
    fiber_length,
    fiber_velocity,
    end_length,
    h: float,
    newton_iterations: int,
):
    """(activation, fiber length (m), fiber velocity (m/s)) after a physics step of h (s): the
    activation by a Runge-Kutta step, then the fiber by a backward Euler step at that activation
    and the path length ``end_length`` (m) of the step's end, from the last step's velocity."""
    activation = muscle.activation_step(xp, p, excitation, activation, h)
    fiber, velocity = muscle.implicit_fiber_step(
        xp, p, activation, fiber_length, end_length, h, fiber_velocity, newton_iterations
    )
    return activation, fiber, velocity


def muscle_step(xp, phys: Physics, excitation, userdata, q_leg, qd_leg, strength_scale):
    """(new userdata, generalized forces (..., 6) N m on the leg joints over the step) for one physics
    step with ``excitation`` (..., 18) in [0, 1]; userdata (..., USERDATA_SIZE); q_leg, qd_leg:
    (..., 6) leg coordinates and speeds; strength_scale: (..., 18) multipliers of max isometric force."""
    p, h = phys.muscles, phys.timestep
    length, arms = paths.lengths_and_arms(xp, phys.paths, q_leg)
    lengthening = -xp.sum(arms * qd_leg[..., phys.paths.variable], axis=-1)  # dL/dt (m/s)
    end_length = length + h * lengthening
    activation, fiber, velocity = advance_muscles(
        xp,
        p,
        excitation,
        userdata[..., ACTIVATION],
        userdata[..., FIBER_LENGTH],
        userdata[..., FIBER_VELOCITY],
        end_length,
        h,
        phys.newton_iterations,
    )
    tension = muscle.tendon_force(xp, p, fiber, end_length, strength_scale)
    pending = userdata[..., PENDING_IMPULSE]
    forces = paths.generalized_forces(xp, phys.paths, tension, arms) + pending / h
    return xp.concatenate([activation, fiber, velocity, xp.zeros_like(pending)], axis=-1), forces


def sphere_jacobians(xp, phys: Physics, cdof, root_com, centres):
    """(..., 4, 3, nv) rows x, y, omega_z of each foot sphere's body Jacobian at its centre, from
    MuJoCo's ``cdof`` (..., nv, 6) (angular, linear motion of each dof about ``root_com``) and the
    root body's ``subtree_com`` (..., 3): as ``mj_jac``, with the dof masks built once."""
    offset = centres - root_com[..., None, :]  # (..., 4, 3)
    wx, wy, wz = (cdof[..., None, :, k] for k in range(3))  # (..., 1, nv): angular motion of each dof
    ox, oy, oz = (offset[..., :, k, None] for k in range(3))  # (..., 4, 1)
    x = cdof[..., None, :, 3] + wy * oz - wz * oy  # x and y of linear + angular x offset
    y = cdof[..., None, :, 4] + wz * ox - wx * oz
    return xp.stack([x, y, xp.broadcast_to(wz, x.shape)], axis=-2) * phys.sphere_dofs[:, None, :]


def contact_forces(xp, phys: Physics, centres, jac, qvel, obstacles=None, obstacle_radius=None):
    """(generalized force (..., nv), damping (..., nv, nv), stiffness (..., nv, nv)) of the foot
    spheres' contacts: the ground, and the obstacles (..., k, 2) centres of radius (..., k) when
    given. centres: (..., 4, 3) sphere centres; jac: (..., 4, 3, nv) rows x, y, omega_z of each
    sphere's body Jacobian at its centre."""
    force, damping, stiffness, _ = contact.ground_contacts(
        xp, phys.ground, centres, phys.sphere_radius, jac, qvel, FOOT_SETS
    )
    if obstacles is not None and obstacles.shape[-2]:
        f, d, k = contact.obstacle_contacts(
            xp, phys.obstacle, centres, phys.sphere_radius, jac, qvel, obstacles, obstacle_radius
        )
        force, damping, stiffness = force + f, damping + d, stiffness + k
    return force, damping, stiffness


def integrate(xp, h: float, mass, damping, stiffness, qacc, qpos, qvel):
    """(qpos, qvel) after a step of h (s): v' = v + h (M + h D + h^2 K)^-1 M qacc, q' = q + h v'
    (Euler, linearly implicit in the contacts' damping D and stiffness K). mass, damping, stiffness:
    (..., nv, nv); qacc, qpos, qvel: (..., nv)."""
    rhs = xp.einsum("...ij,...j->...i", mass, qacc)[..., None]
    qvel = qvel + h * xp.linalg.solve(mass + h * damping + h * h * stiffness, rhs)[..., 0]
    return qpos + h * qvel, qvel
