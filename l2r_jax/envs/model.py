"""The simulated model: the generated MJCF plus obstacles, and the laws MuJoCo lacks.

Everything here is shared by the MJX environment and by plain-MuJoCo users (CPU runner,
tests): one definition of the model layout, the ligament law and the obstacle bodies.
Functions over arrays take ``xp`` (``numpy`` or ``jax.numpy``) so that both use the same code.
"""

from __future__ import annotations

import dataclasses
import operator
from pathlib import Path

import mujoco
import numpy as np

from l2r_jax.envs.task import OBSTACLE_MASS, OBSTACLE_RADIUS_2017, PARKED_OBSTACLE, PHYSICS
from l2r_jax.mjcf import custom_numeric
from l2r_jax.names import FOOT_SPHERES, LEG_JOINTS, MUSCLE_NAMES
from l2r_jax.physics import contact
from l2r_jax.physics import step as opensim_physics

MODEL_PATH = Path(__file__).resolve().parents[2] / "models" / "gait9dof18musc.xml"  # install with pip -e

# The 9 independent coordinates, in the observation's order.
PELVIS = ("pelvis_tilt", "pelvis_tx", "pelvis_ty")
OBSERVED_BODIES = ("head", "pelvis", "torso", "toes_l", "toes_r", "talus_l", "talus_r")


@dataclasses.dataclass(frozen=True)
class Layout:
    """Indices into MuJoCo arrays, read from the compiled model by name."""

    qpos: np.ndarray  # (9,) pelvis tilt, x, y, then LEG_JOINTS
    qvel: np.ndarray  # (9,)
    ligament_dofs: np.ndarray  # (6,) dof of each ligament's coordinate
    ligament_params: (
        np.ndarray
    )  # (6, 5) K (N m/rad), q_low, q_up (rad), damping (N m s/rad), transition (rad)
    observed_bodies: np.ndarray  # (7,) body ids, OBSERVED_BODIES order
    human_root: int  # pelvis body id: subtree_com[human_root] is the human's centre of mass
    human_bodies: np.ndarray  # ids of the human's bodies (obstacles excluded)
    obstacle_bodies: np.ndarray  # (n,) mocap body ids
    obstacle_mocap: np.ndarray  # (n,) mocap indices
    obstacle_geoms: np.ndarray  # (n,) geom ids


def build(
    max_obstacles: int = 0,
    model_path: str | Path | None = None,
    solver_iterations: int | None = None,
    ls_iterations: int | None = None,
    physics: str = "opensim",
    timestep: float | None = None,
) -> mujoco.MjModel:
    """Compile the MJCF (default ``MODEL_PATH``) with ``max_obstacles`` obstacle slots, for ``physics``,
    and optionally other constraint-solver and line-search iteration caps than the MJCF's, and
    another physics timestep (s) than the physics' own (opensim: ``physics.TIMESTEP``; mujoco: the
    MJCF's); the knee equalities' time constant follows it (2 steps).

    Each obstacle is a mocap body (mass 1e-4 kg, like the original) holding a sphere. Positions and,
    when the 2017 quirk is off, radii are set per episode in ``mjData.mocap_pos`` and
    ``mjModel.geom_size``.

    ``physics="opensim"`` (``l2r_jax.physics.step``): the MJCF's MuJoCo muscles, their tendons and the
    foot contact pairs are removed (their laws are computed outside MuJoCo), and ``mjData.userdata``
    holds the muscle state. ``physics="mujoco"``: the MJCF's own muscles and soft contacts, and each
    obstacle collides with the four foot spheres through explicit pairs (no friction).
    """
    if physics not in PHYSICS:
        raise ValueError(f"physics must be one of {PHYSICS}, got {physics!r}")
    model_path = MODEL_PATH if model_path is None else model_path
    if not 0 <= max_obstacles <= 20:
        raise ValueError(f"max_obstacles must be in [0, 20] (the 2017 generator's cap), got {max_obstacles}")
    if not Path(model_path).is_file():
        raise FileNotFoundError(
            f"no MJCF at {model_path}; install l2r_jax from its repository (pip install -e .)"
        )
    spec = mujoco.MjSpec.from_file(str(model_path))
    if timestep is None and physics == "opensim":
        timestep = opensim_physics.TIMESTEP
    if timestep is not None:
        spec.option.timestep = timestep
        for equality in spec.equalities:  # the converter's knee coupling: time constant 2 physics steps
            equality.solref = [2 * timestep, equality.solref[1]]
    for i in range(max_obstacles):
        body = spec.worldbody.add_body(
            name=f"obstacle_{i}", mocap=True, pos=[PARKED_OBSTACLE[0], PARKED_OBSTACLE[1], 0.0]
        )
        body.mass = OBSTACLE_MASS
        body.inertia = [1e-8, 1e-8, 1e-8]
        body.explicitinertial = True
        body.add_geom(
            name=f"obstacle_{i}",
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[OBSTACLE_RADIUS_2017, 0, 0],
            rgba=[0.6, 0.4, 0.2, 1],
            contype=0,
            conaffinity=0,
        )
        for foot in FOOT_SPHERES if physics == "mujoco" else ():
            # OpenSim's Hunt-Crossley obstacle (stiffness 1e7) is far stiffer than the feet:
            # the stiffest soft contact that stays stable at this timestep.
            spec.add_pair(
                name=f"obstacle_{i}-{foot}",
                geomname1=f"obstacle_{i}",
                geomname2=foot,
                condim=1,
                solref=[2 * spec.option.timestep, 1.0],
            )
    if physics == "opensim":
        for element in (*spec.actuators, *spec.tendons, *spec.pairs):
            spec.delete(element)
        for key in spec.keys:
            key.act = np.zeros(0)
        spec.nuserdata = opensim_physics.USERDATA_SIZE
    m = spec.compile()
    if solver_iterations is not None:
        m.opt.iterations = solver_iterations
    if ls_iterations is not None:
        m.opt.ls_iterations = ls_iterations
    return m


def at_rest(
    m: mujoco.MjModel, d: mujoco.MjData | None = None, *, userdata=None, mocap_pos=None
) -> mujoco.MjData:
    """``d`` (a new MjData if None) at the start of an episode: keyframe 0 (the 2017 initial pose,
    zero velocity), then ``userdata`` (the OpenSim-like physics' muscle state) and ``mocap_pos``
    ((nmocap, 3) m: the obstacles) where given, forward-computed (positions, contacts, forces)."""
    d = mujoco.MjData(m) if d is None else d
    mujoco.mj_resetDataKeyframe(m, d, 0)
    if userdata is not None:
        d.userdata[:] = userdata
    if mocap_pos is not None:
        d.mocap_pos[:] = mocap_pos
    mujoco.mj_forward(m, d)
    return d


def set_pose(m: mujoco.MjModel, d: mujoco.MjData, coordinates: dict[str, float]) -> None:
    """``d.qpos`` at the keyframe with the named joints at ``coordinates`` (rad or m, OpenSim's
    coordinate names, which the MJCF's joints keep; names the MJCF lacks, such as the locked
    lumbar, are skipped) and each knee slide where its joint equality puts it; no forward pass."""
    mujoco.mj_resetDataKeyframe(m, d, 0)
    for name, value in coordinates.items():
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name) >= 0:
            d.joint(name).qpos[0] = value
    for e in range(m.neq):
        if m.eq_type[e] == mujoco.mjtEq.mjEQ_JOINT:
            slide, knee = m.jnt_qposadr[m.eq_obj1id[e]], m.jnt_qposadr[m.eq_obj2id[e]]
            offset = np.polynomial.polynomial.polyval(d.qpos[knee] - m.qpos0[knee], m.eq_data[e, :5])
            d.qpos[slide] = m.qpos0[slide] + offset


def layout(m: mujoco.MjModel) -> Layout:
    def jid(name):
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)

    def bid(name):
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise ValueError(f"model has no body {name!r}")
        return i

    joints = [jid(n) for n in PELVIS + LEG_JOINTS]
    if min(joints) < 0:
        raise ValueError(f"model lacks one of the joints {PELVIS + LEG_JOINTS}")
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu)]
    if m.nu and tuple(names) != MUSCLE_NAMES:
        raise ValueError(f"actuators must be {MUSCLE_NAMES} in this order, got {names}")
    ligament_joints = [jid(n) for n in LEG_JOINTS]
    params = [custom_numeric(m, f"ligament:{n}") for n in LEG_JOINTS]
    obstacles = [
        i
        for i in range(m.nbody)
        if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) or "").startswith("obstacle_")
    ]
    root = bid("pelvis")
    return Layout(
        qpos=m.jnt_qposadr[joints].copy(),
        qvel=m.jnt_dofadr[joints].copy(),
        ligament_dofs=m.jnt_dofadr[ligament_joints].copy(),
        ligament_params=np.array(params),
        observed_bodies=np.array([bid(n) for n in OBSERVED_BODIES]),
        human_root=root,
        human_bodies=np.array([i for i in range(m.nbody) if m.body_rootid[i] == root]),
        obstacle_bodies=np.array(obstacles, dtype=int),
        obstacle_mocap=m.body_mocapid[obstacles].astype(int) if obstacles else np.zeros(0, int),
        obstacle_geoms=np.array([m.body_geomadr[i] for i in obstacles], dtype=int),
    )


def _quintic_step(xp, x):
    x = xp.clip(x, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def _limit_force(xp, q, qdot, k, q_low, q_up, damping, transition):
    """The ligament law, elementwise over arrays."""
    ramp_up = _quintic_step(xp, (q - q_up) / transition)
    ramp_low = _quintic_step(xp, (q_low - q) / transition)
    return -k * ramp_up * (q - q_up) + k * ramp_low * (q_low - q) - damping * (ramp_up + ramp_low) * qdot


def ligament_torques(xp, q, qdot, params):
    """OpenSim ``CoordinateLimitForce`` generalized forces (N m), shape (..., 6).

    q, qdot: (..., 6) coordinates (rad) and speeds (rad/s); params: (6, 5) from ``Layout``.
    Stiffness ramps from 0 to K by the quintic step over ``transition`` beyond each limit;
    damping acts in proportion to the ramp.
    """
    return _limit_force(xp, q, qdot, *(params[:, i] for i in range(5)))


def ligament_torques_floats(q, qdot, params) -> list[float]:
    """``ligament_torques`` of one state on Python floats (C MuJoCo loops): 6 floats (N m).

    q, qdot: 6 floats each (rad, rad/s); params: 6 rows (K, q_low, q_up, damping, transition),
    e.g. ``Layout.ligament_params.tolist()``. Equal to the array law bit for bit (a test checks):
    beyond a limit only that side's ramp is non-zero, so only its terms are evaluated, in the
    array law's order; between the limits the torque is 0 (also for a non-finite qdot, where the
    array law gives NaN); a NaN angle gives NaN.
    """
    out = []
    for a, b, (k, q_low, q_up, damping, transition) in zip(q, qdot, params):
        if a > q_up:
            sign, beyond = -1.0, a - q_up
        elif a < q_low:
            sign, beyond = 1.0, q_low - a
        else:
            out.append(0.0 if a == a else a)
            continue
        x = beyond / transition
        if x > 1.0:
            x = 1.0
        ramp = x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
        out.append(sign * k * ramp * beyond - damping * ramp * b)
    return out


class LigamentReader:
    """``torques(d)``: the 6 ligament torques (N m, Python floats) at C MuJoCo data ``d``;
    ``torques.dofs``: the dof each acts on (ints)."""

    def __init__(self, lay: Layout):
        self._q = operator.itemgetter(*lay.qpos[3:].tolist())
        self._v = operator.itemgetter(*lay.qvel[3:].tolist())
        self._params = lay.ligament_params.tolist()
        self.dofs = lay.ligament_dofs.tolist()

    def __call__(self, d: mujoco.MjData) -> list[float]:
        return self.of(d.qpos, d.qvel)

    def of(self, qpos: np.ndarray, qvel: np.ndarray) -> list[float]:
        """The torques at full ``qpos``, ``qvel`` arrays (e.g. views of MjData kept across steps)."""
        return ligament_torques_floats(self._q(qpos.tolist()), self._v(qvel.tolist()), self._params)


def com_velocity(xp, cvel, xipos, root_com, body_mass):
    """Centre-of-mass velocity (m/s), (3,), of the bodies whose arrays are given.

    cvel: (n, 6) MuJoCo com-based velocities [angular, linear] about ``root_com`` (the
    subtree centre of mass of their root); xipos: (n, 3) body centres of mass; body_mass: (n,).
    """
    v = cvel[:, 3:] + xp.cross(cvel[:, :3], xipos - root_com)
    return (body_mass[:, None] * v).sum(axis=0) / body_mass.sum()


def control_step(
    m: mujoco.MjModel, d: mujoco.MjData, ligaments: LigamentReader, ctrl, n_substeps: int
) -> None:
    """C MuJoCo twin of ``RunEnv``'s physics: ``n_substeps`` steps with ligament torques
    (``LigamentReader(layout(m))``), then positions, centre of mass and its velocity refreshed
    for the observation (in place)."""
    d.ctrl[:] = ctrl
    qfrc, qpos, qvel, dofs = d.qfrc_applied, d.qpos, d.qvel, ligaments.dofs  # views, updated by mj_step
    qfrc[:] = 0.0  # mj_step only reads it
    for _ in range(n_substeps):
        for i, t in zip(dofs, ligaments.of(qpos, qvel)):  # faster than one fancy-indexed assignment
            qfrc[i] = t
        mujoco.mj_step(m, d)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_comVel(m, d)


class OpenSimStepper:
    """C MuJoCo twin of ``RunEnv``'s OpenSim-like physics (``l2r_jax.physics.step``): ``step(datas, ...)``
    runs the physics steps of one control step on a batch of ``mjData`` in place; the laws are
    evaluated for the whole batch at once in numpy, MuJoCo's stages env by env."""

    def __init__(self, m: mujoco.MjModel, lay: Layout, physics: opensim_physics.Physics | None = None):
        self.m, self.layout = m, lay
        self.physics = opensim_physics.Physics.from_model(m) if physics is None else physics

    def sphere_jacobians(self, d: mujoco.MjData) -> np.ndarray:
        """(4, 3, nv) rows x, y, omega_z of each foot sphere's body Jacobian at its centre."""
        phys = self.physics
        return opensim_physics.sphere_jacobians(
            np, phys, d.cdof, d.subtree_com[phys.root_body], d.geom_xpos[phys.sphere_geoms]
        )

    def ground_forces(self, d: mujoco.MjData) -> np.ndarray:
        """(4,) vertical ground force on each foot sphere (N, FOOT_SPHERES order) at ``d``'s
        positions and velocities (kinematics computed)."""
        phys = self.physics
        return contact.ground_contacts(
            np,
            phys.ground,
            d.geom_xpos[phys.sphere_geoms],
            phys.sphere_radius,
            self.sphere_jacobians(d),
            d.qvel,
            opensim_physics.FOOT_SETS,
        )[3]

    def step(
        self,
        datas: list[mujoco.MjData],
        excitation,
        n_substeps: int,
        strength_scale,
        obstacles=None,
        obstacle_radius=None,
    ) -> None:
        """``n_substeps`` physics steps of each env of ``datas`` (B) with its ``excitation`` (B, 18) in
        [0, 1], strength_scale (B, 18), obstacles (B, k, 2) centres and (B, k) radii that collide, or
        None; then positions, centre of mass and its velocity refreshed for the observation."""
        with np.errstate(
            all="ignore"
        ):  # a state gone bad ends its episode (the env checks), silently as in C
            self._step(
                datas,
                np.asarray(excitation),
                n_substeps,
                np.asarray(strength_scale),
                obstacles,
                obstacle_radius,
            )
        for d in datas:
            mujoco.mj_kinematics(self.m, d)
            mujoco.mj_comPos(self.m, d)
            mujoco.mj_comVel(self.m, d)

    def _step(self, datas, excitation, n_substeps, strength_scale, obstacles, obstacle_radius) -> None:
        m, phys, lay = self.m, self.physics, self.layout
        leg_q, leg_v, geoms, root = phys.leg_qpos, phys.leg_dofs, phys.sphere_geoms, phys.root_body
        n, nv = len(datas), m.nv
        qpos, qvel, userdata = (
            np.stack([getattr(d, name) for d in datas]) for name in ("qpos", "qvel", "userdata")
        )
        qacc, centres = np.zeros((n, nv)), np.zeros((n, len(geoms), 3))
        cdof, root_com, mass = np.zeros((n, nv, 6)), np.zeros((n, 3)), np.zeros((n, nv, nv))
        for _ in range(
            n_substeps
        ):  # the batch arrays hold the state; MuJoCo's data gets what its stages read
            for i, d in enumerate(datas):
                mujoco.mj_fwdPosition(m, d)
                mujoco.mj_fwdVelocity(m, d)
                centres[i], cdof[i], root_com[i] = d.geom_xpos[geoms], d.cdof, d.subtree_com[root]
            jac = opensim_physics.sphere_jacobians(np, phys, cdof, root_com, centres)
            q, qd = qpos[:, leg_q], qvel[:, leg_v]
            userdata, leg_force = opensim_physics.muscle_step(
                np, phys, excitation, userdata, q, qd, strength_scale
            )
            force, damping, stiffness = opensim_physics.contact_forces(
                np, phys, centres, jac, qvel, obstacles, obstacle_radius
            )
            force[:, leg_v] += leg_force + ligament_torques(np, q, qd, lay.ligament_params)
            for i, d in enumerate(datas):
                d.qfrc_applied[:] = force[i]
                mujoco.mj_fwdActuation(m, d)
                mujoco.mj_fwdAcceleration(m, d)
                mujoco.mj_fwdConstraint(m, d)
                mujoco.mj_fullM(m, d, mass[i])
                qacc[i] = d.qacc
            qpos, qvel = _integrate(phys.timestep, mass, damping, stiffness, qacc, qpos, qvel)
            for i, d in enumerate(datas):
                d.qacc_warmstart[:] = qacc[i]
                d.qpos[:], d.qvel[:] = qpos[i], qvel[i]
                d.time += phys.timestep
        for i, d in enumerate(datas):
            d.userdata[:] = userdata[i]


def _integrate(h, mass, damping, stiffness, qacc, qpos, qvel):
    """``physics.integrate`` in numpy, whose solve raises on a singular matrix (a state gone bad):
    such an env gets NaN, which ends its episode, and the others their step."""
    try:
        return opensim_physics.integrate(np, h, mass, damping, stiffness, qacc, qpos, qvel)
    except np.linalg.LinAlgError:
        out = [np.full_like(qpos, np.nan), np.full_like(qvel, np.nan)]
        for i in range(len(qpos)):
            try:
                out[0][i], out[1][i] = opensim_physics.integrate(
                    np, h, mass[i], damping[i], stiffness[i], qacc[i], qpos[i], qvel[i]
                )
            except np.linalg.LinAlgError:
                pass
        return tuple(out)
