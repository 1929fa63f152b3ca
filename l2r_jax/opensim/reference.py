"""The graded 2017 ``RunEnv`` on the real simulator, OpenSim 4.6: the reference for fidelity checks.

    env = ReferenceEnv(difficulty=1)          # needs `pip install -e ".[reference]"` (opensim==4.6)
    obs = env.reset(seed=0)                   # (41,) float64, the layout of ``l2r_jax.envs.mjx_env.observation``
    obs, reward, done, info = env.step(np.zeros(18))

Semantics of osim-rl 1.5.1 (``runenv-2017`` spec): control step 0.01 s; excitations (clipped to
[0, 1], NaN -> 0) held constant over the step by a ``PrescribedController`` of ``Constant``s; a new
``opensim.Manager`` per step, Runge-Kutta-Merson at ``accuracy``; reset = default pose at rest, no
muscle equilibration; an integrator failure ends the episode with reward -500. Reward (m):
change of pelvis x - 1e-7 sqrt(sum of squared ligament torques (N m)); done: pelvis y < 0.65 m or
``max_episode_steps``. Obstacles are locked bodies of 1e-4 kg (they count in the centre of mass)
with a Hunt-Crossley sphere (``task.OBSTACLE_HUNT_CROSSLEY``: stiffness 1e7, dissipation 1e-5 s/m, no
friction) against the four foot spheres; under ``quirks_2017`` every sphere has radius 0.1 m and the left strength scales
glut_max_l. Units: m, rad, s, N, kg.

Statics of the bare model (no controller, no obstacles), for checking the MuJoCo port piece by piece:
``moment_arms``, ``path_lengths``, ``isometric_tendon_force``, ``ligament_torques``, ``standing_contact``
(module functions sharing one ``OsimStatics`` per model path; the class holds the model, and
``OsimStatics.ground_contact`` gives the foot forces at any pose and speeds). ``muscle_response``:
one muscle of the model alone, over time.
"""

from __future__ import annotations

import dataclasses
import functools
import types
from pathlib import Path

import numpy as np

from l2r_jax.envs.model import LEG_JOINTS, OBSERVED_BODIES, PELVIS
from l2r_jax.envs.obstacles import num_obstacles, obstacles_2017
from l2r_jax.envs.task import (
    CONTROL_DT,
    LEFT_PSOAS,
    LEFT_PSOAS_2017,
    OBSTACLE_HUNT_CROSSLEY,
    OBSTACLE_MASS,
    OBSTACLE_RADIUS_2017,
    RIGHT_PSOAS,
    UNUSED_RADIUS,
    EnvConfig,
    course_ahead,
    episode_end,
    fill_slots,
    observation,
    obstacles_ahead,
)
from l2r_jax.envs.task import reward as task_reward
from l2r_jax.names import FOOT_SPHERES, MUSCLE_NAMES
from l2r_jax.opensim import original

FAILURE_REWARD = -500.0  # the 2017 step's reward when the integrator fails
# ``observation`` indexes its arrays by this layout: q, qd (9,) in PELVIS + LEG_JOINTS order, bodies (7, 3).
_LAYOUT = types.SimpleNamespace(qpos=np.arange(9), qvel=np.arange(9), observed_bodies=np.arange(7))


def _import_opensim():
    try:
        import opensim
    except ImportError as e:
        raise ImportError(
            'ReferenceEnv needs OpenSim 4.6 (Python 3.11): pip install -e ".[reference]"'
        ) from e
    return opensim


def _load_model(osim, path):
    """The model, loaded without its warnings (one per missing mesh file).

    Leaves OpenSim's log level at 'warn' or above: 4.6's Manager logs every integration at 'info'.
    """
    level = max(osim.Logger.getLevel(), osim.Logger.Level_Warn)
    osim.Logger.setLevel(osim.Logger.Level_Error)
    try:
        return osim.Model(str(path))
    finally:
        osim.Logger.setLevel(level)


def _add_controller(osim, model):
    """A ``PrescribedController`` with one ``Constant`` per muscle, in action order."""
    brain = osim.PrescribedController()
    for name in MUSCLE_NAMES:
        brain.addActuator(model.getMuscles().get(name))
        brain.prescribeControlForActuator(
            name, osim.Constant(0.0)
        )  # 4.6 refuses the (int, Function) overload
    model.addController(brain)
    return brain


def _constants(osim, brain):
    """The controller's Constants, action order. initSystem reallocates them: fetch them after each."""
    functions = brain.get_ControlFunctions()
    return [osim.Constant.safeDownCast(functions.get(i)) for i in range(functions.getSize())]


def _add_obstacle(osim, model, i: int):
    """Obstacle slot ``i``: a body on a locked planar joint, its sphere and its contact force.

    Returns the joint's (x, y) coordinates and the sphere.
    """
    body = osim.Body(f"obstacle_{i}", OBSTACLE_MASS, osim.Vec3(0), osim.Inertia(1, 1, 1e-4, 0, 0, 0))
    joint = osim.PlanarJoint(
        f"obstacle_{i}_joint", model.getGround(), osim.Vec3(0), osim.Vec3(0), body, osim.Vec3(0), osim.Vec3(0)
    )
    for k in range(3):  # rotation, x, y
        joint.upd_coordinates(k).setDefaultLocked(True)
    model.addBody(body)
    model.addJoint(joint)
    sphere = osim.ContactSphere(OBSTACLE_RADIUS_2017, osim.Vec3(0), body)
    sphere.setName(f"obstacle_{i}")
    model.addContactGeometry(sphere)
    force = osim.HuntCrossleyForce()
    force.setName(f"obstacle_{i}_force")
    for geometry in (f"obstacle_{i}", *FOOT_SPHERES):
        force.addGeometry(geometry)
    stiffness, dissipation, static, dynamic, viscous, transition = OBSTACLE_HUNT_CROSSLEY
    force.setStiffness(stiffness)
    force.setDissipation(dissipation)
    force.setStaticFriction(static)
    force.setDynamicFriction(dynamic)
    force.setViscousFriction(viscous)
    force.setTransitionVelocity(transition)
    model.addForce(force)
    return (joint.upd_coordinates(1), joint.upd_coordinates(2)), sphere


class ReferenceEnv:
    """``ReferenceEnv(config=None, *, accuracy=1e-3, osim_path=None, **settings)`` on OpenSim:
    ``CpuRunEnv``'s interface (``reset(seed)``, ``step(action)``, ``obstacles_ahead``,
    ``activations``) over the 2017 env. Of the ``EnvConfig`` (``config`` with ``settings`` such as
    ``difficulty=2`` instead) it simulates difficulty, obstacles, quirks and episode length; the
    physics fields do not apply (OpenSim is the physics), ``obs`` and ``frame_skip`` are for the
    runner. ``osim_path``: the original ``gait9dof18musc.osim``; default
    ``l2r_jax.opensim.original.fetch()``.
    """

    def __init__(
        self,
        config: EnvConfig | None = None,
        *,
        accuracy: float = 1e-3,
        osim_path: str | Path | None = None,
        **settings,
    ):
        self.config = config = dataclasses.replace(EnvConfig.of(config), **settings)
        difficulty, max_obstacles, quirks_2017 = config.difficulty, config.max_obstacles, config.quirks_2017
        if not accuracy > 0:
            raise ValueError(f"accuracy must be positive, got {accuracy!r}")
        self.accuracy = accuracy
        osim = self._osim = _import_opensim()
        model = self._model = _load_model(osim, osim_path or original.fetch())
        self._coordinates = [
            model.getCoordinateSet().get(i) for i in range(model.getCoordinateSet().getSize())
        ]
        self._observed_coordinates = [model.getCoordinateSet().get(n) for n in PELVIS + LEG_JOINTS]
        self._bodies = [model.getBodySet().get(n) for n in OBSERVED_BODIES]
        limits = [
            osim.CoordinateLimitForce.safeDownCast(model.getForceSet().get(i))
            for i in range(model.getForceSet().getSize())
        ]
        by_coordinate = {f.get_coordinate(): f for f in limits if f is not None}
        self._ligaments = [by_coordinate[n] for n in LEG_JOINTS]
        self._scaled = [
            model.getMuscles().get(i) for i in (LEFT_PSOAS_2017 if quirks_2017 else LEFT_PSOAS, RIGHT_PSOAS)
        ]  # left, right
        self._max_force = [m.getMaxIsometricForce() for m in self._scaled]  # N
        self._muscles = [model.getMuscles().get(name) for name in MUSCLE_NAMES]  # action order
        self._brain = _add_controller(osim, model)
        self.n_slots = num_obstacles(difficulty, max_obstacles)
        self._slots = [_add_obstacle(osim, model, i) for i in range(self.n_slots)]
        self._rng = np.random.default_rng()  # seeds for reset(seed=None)
        self.reset()

    # -- episode set-up ------------------------------------------------------------------

    @property
    def obstacles(self) -> np.ndarray:
        """(n_slots, 3) this episode's x, y_centre, observed radius (m), x-sorted, then parked slots."""
        return self._obstacles.copy()

    @property
    def strength(self) -> tuple[float, float]:
        """(left, right) multipliers of max isometric force."""
        return self._strength

    def reset(self, seed: int | None = None, obstacles=None, strength=None) -> np.ndarray:
        """Default pose at rest, a new course; returns the observation (41,).

        The course: ``obstacles`` ((k, 3) x, y_centre, r; k <= ``n_slots``) with strengths 1, or else
        ``obstacles_2017(seed)`` (a random seed when None); ``strength`` (left, right) overrides either.
        """
        if obstacles is None:
            seed = int(self._rng.integers(2**32)) if seed is None else seed
            drawn, drawn_strength = obstacles_2017(seed, self.config.difficulty, self.config.max_obstacles)
        else:
            drawn, drawn_strength = np.asarray(obstacles, dtype=float).reshape(-1, 3), (1.0, 1.0)
        left, right = drawn_strength if strength is None else map(float, strength)
        self._obstacles, self._active = fill_slots(np, drawn, self.n_slots)
        self._ahead = course_ahead(self._obstacles, self._active)
        self._strength = (float(left), float(right))
        self._state = self._initial_state()
        self._steps = 0
        return self._observe()

    def _initial_state(self):
        """Write the course into the model's properties, re-initialize the system (about 5 ms)."""
        for ((x_coord, y_coord), sphere), (x, y, r), active in zip(
            self._slots, self._obstacles, self._active
        ):
            x_coord.setDefaultValue(float(x))
            y_coord.setDefaultValue(float(y))
            if not self.config.quirks_2017:
                sphere.setRadius(float(r) if active else UNUSED_RADIUS)
        for muscle, f0, s in zip(self._scaled, self._max_force, self._strength):
            muscle.setMaxIsometricForce(s * f0)
        state = self._osim.State(self._model.initSystem())
        self._controls = _constants(self._osim, self._brain)
        self._model.realizeVelocity(state)
        return state

    # -- dynamics ------------------------------------------------------------------------

    def step(self, action) -> tuple[np.ndarray, float, bool, dict]:
        """One 0.01 s control step with excitations ``action`` (18,); returns (obs, reward, done, info)."""
        u = np.asarray(action, dtype=float).reshape(-1)
        if u.shape != (len(MUSCLE_NAMES),):
            raise ValueError(
                f"action must have {len(MUSCLE_NAMES)} excitations, got shape {np.shape(action)}"
            )
        u = np.clip(np.nan_to_num(u, nan=0.0), 0.0, 1.0)
        for control, value in zip(self._controls, u):
            control.setValue(float(value))
        pelvis_x = self._observed_coordinates[1].getValue(self._state)
        state = self._integrate(CONTROL_DT * (self._steps + 1))
        self._steps += 1
        failed = state is None
        if not failed:
            self._state = state
        obs = self._observe()
        fell, done, truncation = episode_end(
            np, obs[2], self._steps, self.config.max_episode_steps, not failed
        )
        if failed:
            reward = FAILURE_REWARD
        else:
            reward = float(task_reward(np, obs[1] - pelvis_x, self.ligament_torques())[0])
        info = {
            "steps": self._steps,
            "time": self._state.getTime(),
            "integrator_failed": failed,
            "nonfinite_sim": failed,  # the simulation could not go on: CpuRunEnv's name for it
            "fell": bool(fell),
            "truncation": bool(truncation),
        }
        return obs, float(reward), bool(done), info

    def obstacles_ahead(self, pelvis_x: float, n: int) -> list[list[float]]:
        """``task.obstacles_ahead`` of this episode's course: what the observations see ahead."""
        return obstacles_ahead(self._ahead, pelvis_x, n)

    def activations(self) -> np.ndarray:
        """(18,) the muscles' activation states, action order."""
        return np.array([m.getActivation(self._state) for m in self._muscles])

    def _integrate(self, final_time: float):
        """A new Manager from the current state to ``final_time``; None if the integration fails."""
        osim = self._osim
        manager = osim.Manager(self._model)
        manager.setIntegratorMethod(osim.Manager.IntegratorMethod_RungeKuttaMerson)
        manager.setIntegratorAccuracy(self.accuracy)
        manager.setWriteToStorage(False)  # unused; saves about 5 %
        manager.setPerformAnalyses(False)
        manager.initialize(self._state)
        try:
            state = osim.State(manager.integrate(final_time))  # copy: the Manager owns the returned state
        except RuntimeError:
            return None
        self._model.realizeVelocity(state)
        return state if np.all(np.isfinite(state.getY().to_numpy())) else None

    # -- readouts ------------------------------------------------------------------------

    def _observe(self) -> np.ndarray:
        s = self._state
        q = np.array([c.getValue(s) for c in self._observed_coordinates])
        qd = np.array([c.getSpeedValue(s) for c in self._observed_coordinates])
        bodies = np.array([b.getPositionInGround(s).to_numpy() for b in self._bodies])
        com = self._model.calcMassCenterPosition(s).to_numpy()
        com_vel = self._model.calcMassCenterVelocity(s).to_numpy()
        return observation(
            np, q, qd, bodies, com, com_vel, self._obstacles, self._active, np.array(self._strength), _LAYOUT
        )

    def coordinates(self) -> dict[str, float]:
        """Every generalized coordinate of the human (rad or m), by OpenSim name, obstacles excluded."""
        return {c.getName(): c.getValue(self._state) for c in self._coordinates}

    def ligament_torques(self) -> np.ndarray:
        """(6,) ligament generalized forces (N m): hip_r, knee_r, ankle_r, hip_l, knee_l, ankle_l."""
        return np.array([f.calcLimitForce(self._state) for f in self._ligaments])


# -- statics of the bare model -------------------------------------------------------------


class OsimStatics:
    """``OsimStatics(osim_path=None)``: the bare model (no controller, no obstacles) and one state.

    Every query poses the model from its defaults: coordinates not named keep their default value
    (the pelvis at (-0.05 rad, 0, 0.91 m)), speeds 0. Coordinate arrays broadcast against each other
    (one pose per element); results have their broadcast shape. ``osim_path`` as in ``ReferenceEnv``.
    """

    def __init__(self, osim_path: str | Path | None = None):
        osim = self._osim = _import_opensim()
        model = self._model = _load_model(osim, osim_path or original.fetch())
        self._state = model.initSystem()
        coordinates = model.getCoordinateSet()
        self._coordinates = {
            c.getName(): c for c in (coordinates.get(i) for i in range(coordinates.getSize()))
        }
        self._defaults = {n: c.getDefaultValue() for n, c in self._coordinates.items()}
        self._muscles = {
            m.getName(): m for m in (model.getMuscles().get(i) for i in range(model.getMuscles().getSize()))
        }
        forces = model.getForceSet()
        limits = [osim.CoordinateLimitForce.safeDownCast(forces.get(i)) for i in range(forces.getSize())]
        self._ligaments = {f.get_coordinate(): f for f in limits if f is not None}

    def _pick(self, table: dict, name: str, what: str):
        if name not in table:
            raise KeyError(f"no {what} {name!r} in the model; it has {sorted(table)}")
        return table[name]

    def _poses(self, coords: dict, *extra):
        """Yield (index, extras at index) after posing the state (realized to Velocity) at each pose."""
        for name in coords:
            if self._pick(self._coordinates, name, "coordinate").getLocked(self._state):
                raise ValueError(f"coordinate {name!r} is locked")
        arrays = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (*coords.values(), *extra)))
        shape = arrays[0].shape if arrays else ()
        names, n = list(coords), len(coords)
        for index in np.ndindex(shape):
            self._pose({name: a[index] for name, a in zip(names, arrays[:n])})
            yield index, [a[index] for a in arrays[n:]]

    def _pose(self, q: dict, qdot: dict | None = None):
        """The default pose overridden by ``q``, speeds 0 overridden by ``qdot``; realized to Velocity."""
        qdot = qdot or {}
        for name, c in self._coordinates.items():
            if not c.getLocked(self._state):
                c.setValue(self._state, float(q.get(name, self._defaults[name])), False)
                c.setSpeedValue(self._state, float(qdot.get(name, 0.0)))
        self._model.realizeVelocity(self._state)

    def moment_arms(self, muscle: str, coords: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """``muscle``'s moment arm (m) about each coordinate in ``coords``, posed at ``coords``."""
        m = self._pick(self._muscles, muscle, "muscle")
        out = {name: np.empty(np.broadcast_shapes(*map(np.shape, coords.values()))) for name in coords}
        for index, _ in self._poses(coords):
            for name, arm in out.items():
                arm[index] = m.computeMomentArm(self._state, self._coordinates[name])
        return out

    def path_lengths(self, muscle: str, coords: dict[str, np.ndarray]) -> np.ndarray:
        """``muscle``'s musculotendon path length (m) at each pose."""
        m = self._pick(self._muscles, muscle, "muscle")
        return self._each(coords, lambda: m.getGeometryPath().getLength(self._state))

    def isometric_tendon_force(
        self, muscle: str, coords: dict[str, np.ndarray], activation=1.0
    ) -> np.ndarray:
        """Tendon force (N) of ``muscle`` at activation ``activation`` (broadcasts with the poses; every
        other muscle 0.01) after ``equilibrateMuscles`` at zero speed; NaN where equilibrium fails."""
        m = self._pick(self._muscles, muscle, "muscle")

        def force(a):
            for other in self._muscles.values():
                other.setActivation(self._state, float(a) if other is m else 0.01)
            try:
                self._model.equilibrateMuscles(self._state)
            except RuntimeError:
                return np.nan
            self._model.realizeDynamics(self._state)
            return m.getTendonForce(self._state)

        return self._each(coords, force, activation)

    def _each(self, coords, fn, *extra) -> np.ndarray:
        """``fn(*extras at the pose)`` at each pose, as an array of the broadcast shape."""
        out = np.empty(np.broadcast_shapes(*map(np.shape, (*coords.values(), *extra))))
        for index, rest in self._poses(coords, *extra):
            out[index] = fn(*rest)
        return out

    def ligament_torques(self, coordinate: str, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """Generalized force (N m) of ``coordinate``'s CoordinateLimitForce at value ``q`` (rad) and
        speed ``qdot`` (rad/s), broadcast; every other coordinate at its default, at rest."""
        ligament = self._pick(self._ligaments, coordinate, "CoordinateLimitForce on coordinate")
        q, qdot = np.broadcast_arrays(np.asarray(q, dtype=float), np.asarray(qdot, dtype=float))
        out = np.empty(q.shape)
        for index in np.ndindex(q.shape):
            self._pose({coordinate: q[index]}, {coordinate: qdot[index]})
            out[index] = ligament.calcLimitForce(self._state)
        return out

    def standing_contact(self) -> dict[str, dict[str, np.ndarray]]:
        """Default pose at rest: ``{"r"|"l": {"force": (heel, toe) vertical ground force on each sphere
        (N, up), "penetration": (heel, toe) depth of each sphere's bottom below the ground y = 0 (m)}}``."""
        return self.ground_contact({}, {})

    def ground_contact(self, q: dict, qdot: dict) -> dict[str, dict[str, np.ndarray]]:
        """``standing_contact`` at the default pose overridden by ``q`` (rad, m) and speeds ``qdot``
        (0 where not given): forces from the HuntCrossleyForce ``foot_r``/``foot_l`` records of each
        sphere's body."""
        self._pose(q, qdot)
        self._model.realizeDynamics(self._state)
        geometry = self._model.getContactGeometrySet()
        out = {}
        for side in "rl":
            force = self._model.getForceSet().get(f"foot_{side}")
            labels, values = force.getRecordLabels(), force.getRecordValues(self._state)
            record = {labels.get(i): values.get(i) for i in range(labels.getSize())}
            forces, depths = [], []
            for part in ("heel", "toe"):
                sphere = self._osim.ContactSphere.safeDownCast(geometry.get(f"{side}_{part}"))
                frame = sphere.getFrame()
                centre = frame.findStationLocationInGround(self._state, sphere.get_location()).to_numpy()
                forces.append(record[f"foot_{side}.{frame.getName()}.force.Y"])
                depths.append(sphere.getRadius() - centre[1])
            out[side] = {"force": np.array(forces), "penetration": np.array(depths)}
        return out


@functools.lru_cache(maxsize=4)
def _statics(osim_path: str | None) -> OsimStatics:
    return OsimStatics(osim_path)


def _shared(osim_path) -> OsimStatics:
    return _statics(None if osim_path is None else str(osim_path))


def moment_arms(muscle: str, coords: dict[str, np.ndarray], osim_path=None) -> dict[str, np.ndarray]:
    """``OsimStatics.moment_arms`` (m) on a shared model."""
    return _shared(osim_path).moment_arms(muscle, coords)


def path_lengths(muscle: str, coords: dict[str, np.ndarray], osim_path=None) -> np.ndarray:
    """``OsimStatics.path_lengths`` (m) on a shared model."""
    return _shared(osim_path).path_lengths(muscle, coords)


def isometric_tendon_force(
    muscle: str, coords: dict[str, np.ndarray], activation=1.0, osim_path=None
) -> np.ndarray:
    """``OsimStatics.isometric_tendon_force`` (N) on a shared model."""
    return _shared(osim_path).isometric_tendon_force(muscle, coords, activation)


def ligament_torques(coordinate: str, q: np.ndarray, qdot: np.ndarray, osim_path=None) -> np.ndarray:
    """``OsimStatics.ligament_torques`` (N m) on a shared model."""
    return _shared(osim_path).ligament_torques(coordinate, q, qdot)


def standing_contact(osim_path=None) -> dict[str, dict[str, np.ndarray]]:
    """``OsimStatics.standing_contact`` (N, m) on a shared model."""
    return _shared(osim_path).standing_contact()


# -- one muscle alone -----------------------------------------------------------------------


def muscle_response(
    muscle: str,
    times,
    excitation_steps,
    length_offset: float,
    length_amplitude: float = 0.0,
    length_frequency: float = 0.0,
    accuracy: float = 1e-8,
    equilibrate: bool = True,
    osim_path=None,
) -> dict[str, np.ndarray]:
    """OpenSim 4.6's ``Thelen2003Muscle`` ``muscle`` of the original model, alone: built anew with
    the model's properties between the ground and a block whose slider coordinate prescribes the
    path length L(t) = length_offset + length_amplitude sin(2 pi length_frequency t) (m), excited by
    the piecewise-constant ``excitation_steps`` [(time s, excitation), ...] (the first at time 0),
    started at its default activation, in equilibrium (``equilibrateMuscles``) or, without
    ``equilibrate``, at its default fiber length as the 2017 reset leaves it, and integrated by a
    Runge-Kutta-Merson Manager at ``accuracy``.

    Returns arrays at ``times`` (s, increasing, > 0): ``tendon_force`` (N), ``fiber_length`` (m),
    ``activation``, ``path_length`` (m); and the start: ``fiber_length0`` (m), ``activation0``."""
    osim = _import_opensim()
    full = _load_model(osim, osim_path or original.fetch())  # kept alive: ``source`` lives in it
    names = [full.getMuscles().get(i).getName() for i in range(full.getMuscles().getSize())]
    if muscle not in names:
        raise KeyError(f"no muscle {muscle!r} in the model; it has {names}")
    source = osim.Thelen2003Muscle.safeDownCast(full.getMuscles().get(muscle))
    model = osim.Model()
    model.setGravity(osim.Vec3(0))
    block = osim.Body("block", 1.0, osim.Vec3(0), osim.Inertia(1, 1, 1, 0, 0, 0))
    joint = osim.SliderJoint(
        "slider", model.getGround(), osim.Vec3(0), osim.Vec3(0), block, osim.Vec3(0), osim.Vec3(0)
    )
    coordinate = joint.upd_coordinates(0)
    coordinate.setDefaultValue(length_offset)
    coordinate.setPrescribedFunction(
        osim.Sine(length_amplitude, 2 * np.pi * length_frequency, 0.0, length_offset)
    )
    coordinate.setDefaultIsPrescribed(True)
    model.addBody(block)
    model.addJoint(joint)
    alone = osim.Thelen2003Muscle(
        muscle,
        source.getMaxIsometricForce(),
        source.getOptimalFiberLength(),
        source.getTendonSlackLength(),
        source.getPennationAngleAtOptimalFiberLength(),
    )
    for prop in (
        "max_contraction_velocity",
        "activation_time_constant",
        "deactivation_time_constant",
        "FmaxTendonStrain",
        "FmaxMuscleStrain",
        "KshapeActive",
        "KshapePassive",
        "Af",
        "Flen",
        "fv_linear_extrap_threshold",
        "maximum_pennation_angle",
        "minimum_activation",
    ):
        getattr(alone, "set_" + prop)(getattr(source, "get_" + prop)())
    alone.setDefaultActivation(source.getDefaultActivation())
    alone.setDefaultFiberLength(source.getDefaultFiberLength())
    alone.addNewPathPoint("origin", model.getGround(), osim.Vec3(0))
    alone.addNewPathPoint("insertion", block, osim.Vec3(0))
    model.addForce(alone)
    brain = osim.PrescribedController()
    brain.addActuator(alone)
    steps = osim.PiecewiseConstantFunction()
    for t, u in excitation_steps:
        steps.addPoint(float(t), float(u))
    steps.addPoint(float(np.max(times)) + 1.0, float(excitation_steps[-1][1]))
    brain.prescribeControlForActuator(muscle, steps)
    model.addController(brain)
    state = model.initSystem()
    if equilibrate:
        model.equilibrateMuscles(state)
    start = (alone.getFiberLength(state), alone.getActivation(state))
    manager = osim.Manager(model)
    manager.setIntegratorMethod(osim.Manager.IntegratorMethod_RungeKuttaMerson)
    manager.setIntegratorAccuracy(accuracy)
    manager.setWriteToStorage(False)
    manager.setPerformAnalyses(False)
    manager.initialize(state)
    out = {k: [] for k in ("tendon_force", "fiber_length", "activation", "path_length")}
    for t in times:
        s = manager.integrate(float(t))
        model.realizeDynamics(s)
        out["tendon_force"].append(alone.getTendonForce(s))
        out["fiber_length"].append(alone.getFiberLength(s))
        out["activation"].append(alone.getActivation(s))
        out["path_length"].append(alone.getLength(s))
    return {**{k: np.array(v) for k, v in out.items()}, "fiber_length0": start[0], "activation0": start[1]}
