"""OpenSim 4.6's ``Thelen2003Muscle`` with its compliant tendon, over numpy or jax.numpy.

The laws as OpenSim computes them (``Thelen2003Muscle.cpp``, ``MuscleFirstOrderActivationDynamicModel``,
``MuscleFixedWidthPennationModel``; restated in ``shared/spec/opensim-physics.md`` section 2). Every
function takes ``xp`` (``numpy`` or ``jax.numpy``) and a ``Thelen2003`` of per-muscle parameters;
arrays broadcast over a trailing muscle axis. Units: m, s, N; normalized lengths are per optimal
fiber length, velocities per ``max_contraction_velocity`` optimal fiber lengths per second.

State of each muscle: ``activation`` (the raw state; OpenSim clamps it to [minimum_activation, 1]
wherever it is used, never the state itself) and ``fiber_length`` (m, likewise clamped to the
minimum fiber length where used). The tendon force, the only force the muscle applies to the
skeleton, depends on the fiber length and the musculotendon length alone:
``tendon_force(...) = F_max f_SE(strain)``. The fiber's velocity comes from inverting the
force-velocity curve in closed form (``fiber_velocity``): no fiber damping, no iteration.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

# Constants of OpenSim's Thelen tendon curve (calcfse): exponential toe up to F_TOE, then linear.
K_TOE = 3.0
F_TOE = 0.33
EPS = 2.220446049250313e-16  # SimTK::Eps: pennation below this counts as none

PARAMETERS = (
    "max_isometric_force",  # N
    "optimal_fiber_length",  # m
    "tendon_slack_length",  # m
    "pennation_angle",  # rad, at the optimal fiber length
    "max_contraction_velocity",  # optimal fiber lengths per s
    "activation_time_constant",  # s
    "deactivation_time_constant",  # s
    "minimum_activation",
    "fmax_tendon_strain",  # tendon strain at F_max
    "fmax_muscle_strain",  # passive fiber strain at F_max
    "kshape_active",
    "kshape_passive",
    "af",  # force-velocity shape factor
    "flen",  # eccentric force-velocity asymptote, per F_max a f_AL
    "fv_linear_extrap_threshold",  # fraction of the eccentric asymptote where extrapolation starts
    "maximum_pennation_angle",  # rad
    "default_activation",  # the state after OpenSim's initializeState
    "default_fiber_length",  # m, likewise (0.1 m for every muscle of this model: the Muscle default)
)

# OpenSim 4.6's defaults for Thelen2003Muscle properties that a model file may leave out.
DEFAULTS = {
    "fmax_tendon_strain": 0.04,
    "fmax_muscle_strain": 0.6,
    "kshape_active": 0.45,
    "kshape_passive": 5.0,
    "af": 0.25,
    "flen": 1.4,
    "fv_linear_extrap_threshold": 0.95,
    "maximum_pennation_angle": math.acos(0.1),
    "activation_time_constant": 0.015,
    "deactivation_time_constant": 0.05,
    "minimum_activation": 0.01,
    "max_contraction_velocity": 10.0,
    "default_activation": 0.05,
    "default_fiber_length": 0.1,
}


@dataclasses.dataclass(frozen=True, eq=False)
class Thelen2003:
    """Parameters of n muscles, one (n,) float64 array per name of ``PARAMETERS``, plus the derived
    constants OpenSim computes once (``extendFinalizeFromProperties``)."""

    max_isometric_force: np.ndarray
    optimal_fiber_length: np.ndarray
    tendon_slack_length: np.ndarray
    pennation_angle: np.ndarray
    max_contraction_velocity: np.ndarray
    activation_time_constant: np.ndarray
    deactivation_time_constant: np.ndarray
    minimum_activation: np.ndarray
    fmax_tendon_strain: np.ndarray
    fmax_muscle_strain: np.ndarray
    kshape_active: np.ndarray
    kshape_passive: np.ndarray
    af: np.ndarray
    flen: np.ndarray
    fv_linear_extrap_threshold: np.ndarray
    maximum_pennation_angle: np.ndarray
    default_activation: np.ndarray
    default_fiber_length: np.ndarray

    def __post_init__(self):
        n = None
        for name in PARAMETERS:
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.ndim != 1 or (n is not None and value.shape[0] != n):
                raise ValueError(
                    f"muscle parameter {name} must be a 1-D array of one value per muscle, "
                    f"got shape {value.shape}"
                )
            if not np.all(np.isfinite(value)):
                raise ValueError(f"muscle parameter {name} has non-finite values: {value}")
            n = value.shape[0]
            object.__setattr__(self, name, value)
        for name in (
            "max_isometric_force",
            "optimal_fiber_length",
            "tendon_slack_length",
            "max_contraction_velocity",
            "activation_time_constant",
            "deactivation_time_constant",
            "fmax_tendon_strain",
            "fmax_muscle_strain",
            "kshape_active",
            "af",
        ):
            if np.any(getattr(self, name) <= 0):
                raise ValueError(f"muscle parameter {name} must be positive, got {getattr(self, name)}")
        if np.any(self.flen <= 1):
            raise ValueError(f"muscle parameter flen must exceed 1, got {self.flen}")
        if np.any((self.minimum_activation < 0.01) | (self.minimum_activation >= 1)):
            raise ValueError(
                f"minimum_activation must be in [0.01, 1) as OpenSim requires, got {self.minimum_activation}"
            )
        if np.any((self.pennation_angle < 0) | (self.pennation_angle >= np.pi / 2)):
            raise ValueError(f"pennation_angle must be in [0, pi/2), got {self.pennation_angle}")
        if np.any((self.maximum_pennation_angle < 0) | (self.maximum_pennation_angle > np.pi / 2)):
            raise ValueError(
                f"maximum_pennation_angle must be in [0, pi/2], got {self.maximum_pennation_angle}"
            )

    @classmethod
    def from_rows(cls, rows) -> Thelen2003:
        """From an (n, len(PARAMETERS)) table, columns in ``PARAMETERS`` order."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != len(PARAMETERS):
            raise ValueError(f"muscle parameter table must be (n, {len(PARAMETERS)}), got {rows.shape}")
        return cls(*rows.T)

    def rows(self) -> np.ndarray:
        """(n, len(PARAMETERS)) table, the inverse of ``from_rows``."""
        return np.stack([getattr(self, name) for name in PARAMETERS], axis=1)

    @property
    def size(self) -> int:
        return self.max_isometric_force.shape[0]

    # -- derived constants (MuscleFixedWidthPennationModel, calcfse) ----------------------

    @functools.cached_property
    def fiber_height(self) -> np.ndarray:
        """m: the constant height of the pennation parallelogram, l_opt sin(pennation at l_opt)."""
        return self.optimal_fiber_length * np.sin(self.pennation_angle)

    @functools.cached_property
    def min_fiber_length(self) -> np.ndarray:
        """m: height / sin(maximum pennation), or 1 % of l_opt when the maximum pennation is 0.

        The test is on the maximum pennation angle, not the muscle's: an unpennated muscle
        (glut_max) with the default maximum has a minimum fiber length of 0."""
        pennated = self.maximum_pennation_angle > 1e-14  # SimTK::SignificantReal
        return np.where(
            pennated,
            self.fiber_height / np.where(pennated, np.sin(self.maximum_pennation_angle), 1.0),
            0.01 * self.optimal_fiber_length,
        )

    @functools.cached_property
    def toe_strain(self) -> np.ndarray:
        """Tendon strain where the toe ends: 99 e0 e^3 / (166 e^3 - 67), OpenSim's exact value."""
        e3 = math.exp(3.0)
        return 99.0 * self.fmax_tendon_strain * e3 / (166.0 * e3 - 67.0)

    @functools.cached_property
    def max_sin_pennation(self) -> np.ndarray:
        return np.sin(self.maximum_pennation_angle)

    @functools.cached_property
    def cos_pennation_outside(self) -> np.ndarray:
        """cos(pennation) where the fiber is at or below its minimum length: cos(maximum), 1 if unpennated."""
        return np.where(self.pennation_angle > EPS, np.cos(self.maximum_pennation_angle), 1.0)

    @functools.cached_property
    def passive_denominator(self) -> np.ndarray:
        return np.exp(self.kshape_passive) - 1.0

    @functools.cached_property
    def fv_eccentric_coefficient(self) -> np.ndarray:
        """(2 + 2/Af) / (Flen - 1), of Thelen's eccentric eq. 7."""
        return (2.0 + 2.0 / self.af) / (self.flen - 1.0)

    @functools.cached_property
    def fv_extrapolation_start(self) -> np.ndarray:
        """The force-velocity multiplier where the eccentric extrapolation starts: threshold Flen."""
        return self.fv_linear_extrap_threshold * self.flen

    @functools.cached_property
    def fv_extrapolation_value(self) -> np.ndarray:
        f = self.fv_extrapolation_start
        return (f - 1.0) / (self.fv_eccentric_coefficient * (self.flen - f))

    @functools.cached_property
    def fv_extrapolation_slope(self) -> np.ndarray:
        f = self.fv_extrapolation_start
        return (self.flen - 1.0) / (self.fv_eccentric_coefficient * (self.flen - f) ** 2)

    @functools.cached_property
    def linear_stiffness(self) -> np.ndarray:
        """Slope of f_SE (per unit strain) beyond the toe: 0.67 / (e0 - toe strain)."""
        return 0.67 / (self.fmax_tendon_strain - self.toe_strain)


# -- activation ---------------------------------------------------------------------------


def clamp_activation(xp, p: Thelen2003, activation):
    """The activation OpenSim uses: the state clamped to [minimum_activation, 1]."""
    return xp.clip(activation, p.minimum_activation, 1.0)


def activation_rate(xp, p: Thelen2003, excitation, activation):
    """da/dt (1/s): (u - a) / tau, tau = tau_act (0.5 + 1.5 a) when u > a, else tau_deact / (0.5 + 1.5 a),
    with a the clamped activation. OpenSim does not clamp the excitation u."""
    a = clamp_activation(xp, p, activation)
    scale = 0.5 + 1.5 * a
    tau = xp.where(excitation > a, p.activation_time_constant * scale, p.deactivation_time_constant / scale)
    return (excitation - a) / tau


# -- fiber and tendon geometry ------------------------------------------------------------


def clamp_fiber_length(xp, p: Thelen2003, fiber_length):
    """The fiber length OpenSim uses (m): the state, at least the minimum fiber length."""
    return xp.maximum(fiber_length, p.min_fiber_length)


def pennation(xp, p: Thelen2003, fiber_length):
    """(cos(phi), d cos(phi)/dl (1/m), d(l cos(phi))/dl) at a clamped fiber length (m), fixed-width
    pennation: phi = asin(height / l), or the maximum angle where h / l reaches sin(maximum) or l
    is at its minimum (``calcPennationAngle``); phi = 0 for unpennated muscles."""
    sin_phi = p.fiber_height / xp.maximum(fiber_length, 1e-30)
    within = (fiber_length > p.min_fiber_length) & (sin_phi < p.max_sin_pennation) & (p.pennation_angle > EPS)
    cos_in = xp.sqrt(xp.maximum(1.0 - sin_phi * sin_phi, 1e-30))
    cos_outside = p.cos_pennation_outside
    cos_phi = xp.where(within, cos_in, cos_outside)
    d_cos = xp.where(within, sin_phi * sin_phi / (xp.maximum(fiber_length, 1e-30) * cos_in), 0.0)
    d_along = xp.where(within, 1.0 / cos_in, cos_outside)
    return cos_phi, d_cos, d_along


def tendon_strain(xp, p: Thelen2003, fiber_length, cos_phi, mt_length):
    """(l_MT - l cos(phi)) / l_slack - 1, at a clamped fiber length (m) and path length l_MT (m)."""
    return (mt_length - fiber_length * cos_phi) / p.tendon_slack_length - 1.0


# -- force curves: (value, slope) ----------------------------------------------------------


def tendon_force_multiplier(xp, p: Thelen2003, strain):
    """(f_SE, df_SE/dstrain): tendon force per F_max, 0 when slack; F_TOE (e^(3 eps/eps_toe) - 1) /
    (e^3 - 1) in the toe; linear beyond, of slope ``linear_stiffness``; C1, and 1 at strain e0."""
    toe_strain = p.toe_strain
    toe_exp = xp.exp(K_TOE * xp.minimum(strain, toe_strain) / toe_strain)
    toe_scale = F_TOE / (math.exp(K_TOE) - 1.0)
    beyond, taut = strain > toe_strain, strain > 0.0
    force = xp.where(
        beyond,
        p.linear_stiffness * (strain - toe_strain) + F_TOE,
        xp.where(taut, toe_scale * (toe_exp - 1.0), 0.0),
    )
    slope = xp.where(
        beyond, p.linear_stiffness, xp.where(taut, toe_scale * K_TOE / toe_strain * toe_exp, 0.0)
    )
    return force, slope


def active_force_length(xp, p: Thelen2003, norm_length):
    """(f_AL, df_AL/dl~): exp(-(l~ - 1)^2 / KshapeActive), always > 0."""
    force = xp.exp(-((norm_length - 1.0) ** 2) / p.kshape_active)
    return force, -2.0 * (norm_length - 1.0) / p.kshape_active * force


def passive_force_length(xp, p: Thelen2003, norm_length):
    """(f_PE, df_PE/dl~): (exp(k_PE (l~ - 1) / e0M) - 1) / (exp(k_PE) - 1) beyond the optimal
    length, else 0."""
    growth = xp.exp(p.kshape_passive * xp.maximum(norm_length - 1.0, 0.0) / p.fmax_muscle_strain)
    denominator = p.passive_denominator
    slope = xp.where(norm_length > 1.0, p.kshape_passive / p.fmax_muscle_strain * growth / denominator, 0.0)
    return (growth - 1.0) / denominator, slope


def force_velocity_inverse(xp, p: Thelen2003, fv):
    """(g, dg/dfv): the normalized fiber velocity per (0.25 + 0.75 a) for a force-velocity
    multiplier fv = (f_SE / cos(pennation) - f_PE) / (a f_AL), OpenSim's ``calcdlceN`` divided by
    its k_a = 0.25 + 0.75 a. Thelen's eqs. (6, 7) between 0 and fv_linear_extrap_threshold Flen:

        g = (fv - 1) / (1 + fv / Af)                         0 < fv <= 1 (concentric)
        g = (fv - 1) / ((2 + 2/Af) (Flen - fv) / (Flen - 1))  1 < fv < threshold Flen (eccentric)

    and beyond either end the tangent there (a C1 linear extrapolation, as OpenSim's in force)."""
    eccentric, f_end = p.fv_eccentric_coefficient, p.fv_extrapolation_start
    g_end, slope_end = p.fv_extrapolation_value, p.fv_extrapolation_slope
    concentric_slope0 = 1.0 + 1.0 / p.af  # dg/dfv at fv = 0, where g = -1
    fc = xp.clip(fv, 0.0, 1.0)
    fe = xp.clip(fv, 1.0, f_end)
    concentric = (fc - 1.0) / (1.0 + fc / p.af)
    d_concentric = concentric_slope0 / (1.0 + fc / p.af) ** 2
    eccentric_g = (fe - 1.0) / (eccentric * (p.flen - fe))
    d_eccentric = (p.flen - 1.0) / (eccentric * (p.flen - fe) ** 2)
    g = xp.where(
        fv <= 0.0,
        -1.0 + concentric_slope0 * fv,
        xp.where(fv <= 1.0, concentric, xp.where(fv < f_end, eccentric_g, g_end + slope_end * (fv - f_end))),
    )
    dg = xp.where(
        fv <= 0.0,
        concentric_slope0,
        xp.where(fv <= 1.0, d_concentric, xp.where(fv < f_end, d_eccentric, slope_end)),
    )
    return g, dg


# -- the muscle ---------------------------------------------------------------------------


def fiber_velocity(xp, p: Thelen2003, activation, fiber_length, mt_length):
    """(dl/dt (m/s), d(dl/dt)/dl (1/s)) of the fiber-length state at path length ``mt_length`` (m).

    The closed-form inverse of the force-velocity curve at the force the tendon carries
    (``calcFiberVelocityInfo``): v = max_contraction_velocity l_opt (0.25 + 0.75 a) g(fv); 0 while
    the state is at or below the minimum fiber length and would shorten (``isFiberStateClamped``).
    The slope, exact between the curves' kinks, is for implicit integration (``implicit_fiber_step``).
    """
    a = clamp_activation(xp, p, activation)
    above_min = fiber_length > p.min_fiber_length
    length = clamp_fiber_length(xp, p, fiber_length)
    l_opt = p.optimal_fiber_length
    cos_phi, d_cos, d_along = pennation(xp, p, length)
    f_se, d_f_se = tendon_force_multiplier(xp, p, tendon_strain(xp, p, length, cos_phi, mt_length))
    f_pe, d_f_pe = passive_force_length(xp, p, length / l_opt)
    f_al, d_f_al = active_force_length(xp, p, length / l_opt)
    # fv = A / (a f_AL) with A = f_SE / cos(phi) - f_PE, and its slope in l
    active_force = f_se / cos_phi - f_pe
    d_active = (
        -d_f_se * d_along / (p.tendon_slack_length * cos_phi) - f_se * d_cos / cos_phi**2 - d_f_pe / l_opt
    )
    afl = a * f_al
    fv = active_force / afl
    d_fv = (d_active - fv * a * d_f_al / l_opt) / afl
    g, dg = force_velocity_inverse(xp, p, fv)
    scale = p.max_contraction_velocity * l_opt * (0.25 + 0.75 * a)
    clamped = ~above_min & (g <= 0.0)
    return xp.where(clamped, 0.0, scale * g), xp.where(above_min, scale * dg * d_fv, 0.0)


def tendon_force_per_fmax(xp, p: Thelen2003, fiber_length, mt_length):
    """f_SE: the tendon force per F_max at a fiber-length state (m) and path length (m)."""
    length = clamp_fiber_length(xp, p, fiber_length)
    strain = tendon_strain(xp, p, length, pennation(xp, p, length)[0], mt_length)
    return tendon_force_multiplier(xp, p, strain)[0]


def tendon_force(xp, p: Thelen2003, fiber_length, mt_length, strength=1.0):
    """Tendon tension (N) pulling the path's ends together: strength F_max f_SE. ``strength``
    scales F_max (the 2017 psoas strengths); the fiber dynamics do not depend on it."""
    return strength * p.max_isometric_force * tendon_force_per_fmax(xp, p, fiber_length, mt_length)


# -- integration --------------------------------------------------------------------------


def activation_step(xp, p: Thelen2003, excitation, activation, dt):
    """The activation state after ``dt`` (s) of constant excitation: one classic Runge-Kutta step
    (the fastest time constant, tau_act 0.5 a_min, is 5 ms for this model; at dt = 2.5 ms a rise
    from 0.05 at full excitation is 7.5e-4 off after 10 ms, an explicit midpoint step 0.026)."""
    k1 = activation_rate(xp, p, excitation, activation)
    k2 = activation_rate(xp, p, excitation, activation + 0.5 * dt * k1)
    k3 = activation_rate(xp, p, excitation, activation + 0.5 * dt * k2)
    k4 = activation_rate(xp, p, excitation, activation + dt * k3)
    return activation + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def implicit_fiber_step(xp, p: Thelen2003, activation, fiber_length, mt_length, dt, guess, iterations: int):
    """(fiber length (m), its velocity (m/s)) after ``dt`` (s): backward Euler, l' = l + dt v(l', a, L),
    at the activation ``activation`` and path length ``mt_length`` (m) of the step's end.

    The fiber ODE is stiff (its rate reaches 10^4 1/s at low activation) and its curves have kinks,
    so the step solves the implicit equation by ``iterations`` Newton steps from ``guess`` (the last
    step's velocity times ``dt`` is a good one), kept within [l, l + dt v(l)]: where v falls with l,
    as it does but near the minimum fiber length (the pennation reaching its maximum), the root lies
    there, and an iterate thrown past that kink cannot run away. The residual's slope 1 - dt dv/dl
    is clamped to >= 1 (a contraction where dv/dl > 0)."""
    v, _ = fiber_velocity(xp, p, activation, fiber_length, mt_length)
    explicit = fiber_length + dt * v
    low, high = xp.minimum(fiber_length, explicit), xp.maximum(fiber_length, explicit)
    x = xp.clip(fiber_length + dt * guess, low, high)
    for _ in range(iterations):
        v, dv = fiber_velocity(xp, p, activation, x, mt_length)
        x = xp.clip(x - (x - fiber_length - dt * v) / xp.maximum(1.0 - dt * dv, 1.0), low, high)
    return x, (x - fiber_length) / dt
