"""Fit the piecewise polynomial paths of ``l2r_jax.physics.paths`` to the original model's geometry.

Numpy and the converter's reading of the ``.osim`` (``l2r_jax.opensim.osim``, whose path lengths and
moment arms equal OpenSim's own to 1e-10 m: a test checks them against OpenSim 4.6). For each
muscle: the coordinates it crosses; its switch coordinate (the one its conditional and moving
points depend on) and the breakpoints on it inside the fitted box (the conditional points'
range ends +- 1e-5, the moving points' coordinate-range ends); then, per piece, a least-squares
polynomial of the path length on a grid strictly inside the piece, and where OpenSim's moment arm
is not -dL/dq, a least-squares polynomial of the difference.
"""

from __future__ import annotations

import numpy as np

from l2r_jax.opensim import osim
from l2r_jax.physics.paths import MusclePath, exponents

FIT_MARGIN = np.deg2rad(5.0)  # rad: the fitted box reaches this far beyond the ligaments' limits
GRID = {1: 241, 2: 49}  # grid points per coordinate, by the number of crossed coordinates
ARM_CORRECTION_MIN = 1e-7  # m: a smaller difference between OpenSim's arm and -dL/dq is not fitted
EDGE_GAP = 1e-4  # rad: grid points keep this distance from a piece's ends (the switches)


def joint_ranges(model: osim.OsimModel) -> dict[str, tuple[float, float]]:
    """Range (rad) of each ligament-guarded coordinate: its CoordinateLimitForce's limits."""
    return {
        lig.coordinate: (np.deg2rad(lig.lower_limit), np.deg2rad(lig.upper_limit)) for lig in model.ligaments
    }


def crossed_coordinates(model: osim.OsimModel, muscle: osim.Muscle) -> list[str]:
    """Ligament-guarded coordinates whose value changes the muscle's path length."""
    out = []
    for name, (lo, hi) in joint_ranges(model).items():
        lengths = [osim.path_length(model, muscle, {name: np.array(v)}) for v in np.linspace(lo, hi, 5)]
        if np.ptp(lengths) > 1e-9:
            out.append(name)
    return out


def switch_and_breaks(model: osim.OsimModel, muscle: osim.Muscle, box: dict[str, tuple[float, float]]):
    """(switch coordinate or None, breakpoints (rad) inside its box) of a muscle's path."""
    names, breaks = set(), []
    for p in muscle.path:
        if p.condition is not None:
            name, lo, hi = p.condition
            names.add(name)
            breaks += [lo - osim.CONDITION_TOLERANCE, hi + osim.CONDITION_TOLERANCE]
        if p.moving is not None:
            name = p.moving[0]
            names.add(name)
            breaks += list(model.coordinates[name].range)
    if len(names) > 1:
        raise ValueError(
            f"{muscle.name}: conditional and moving points depend on {sorted(names)}; "
            "one switch coordinate per muscle is supported"
        )
    if not names:
        return None, np.zeros(0)
    (name,) = names
    if name not in box:
        raise ValueError(f"{muscle.name}: its path switches on {name}, which it does not cross")
    lo, hi = box[name]
    return name, np.array(sorted({b for b in breaks if lo < b < hi}))


def _design(x: list[np.ndarray], table: np.ndarray) -> np.ndarray:
    """(n_points, M) monomials of the scaled variables ``x``."""
    out = np.ones((x[0].size, len(table)))
    for v, xv in enumerate(x):
        out *= xv[:, None] ** table[:, v]
    return out


def fit_muscle_path(model: osim.OsimModel, muscle: osim.Muscle, degree: int) -> MusclePath:
    """The piecewise polynomial path of one muscle, fitted over the ligaments' ranges +- FIT_MARGIN."""
    coords = crossed_coordinates(model, muscle)
    ranges = joint_ranges(model)
    box = {c: (ranges[c][0] - FIT_MARGIN, ranges[c][1] + FIT_MARGIN) for c in coords}
    switch, breaks = switch_and_breaks(model, muscle, box)
    ends = [box[switch][0], *breaks, box[switch][1]] if switch else [None, None]
    table = exponents(len(coords), degree)
    lower, upper, length, correction = [], [], [], []
    for k in range(len(ends) - 1):
        piece = dict(box)
        if switch:
            piece[switch] = (ends[k], ends[k + 1])
        axes = [
            np.linspace(piece[c][0] + EDGE_GAP, piece[c][1] - EDGE_GAP, GRID[len(coords)]) for c in coords
        ]
        grid = np.meshgrid(*axes, indexing="ij")
        q = {c: g.ravel() for c, g in zip(coords, grid)}
        centre = np.array([(piece[c][0] + piece[c][1]) / 2 for c in coords])
        half = np.array([(piece[c][1] - piece[c][0]) / 2 for c in coords])
        design = _design([(q[c] - m) / h for c, m, h in zip(coords, centre, half)], table)
        coef = np.linalg.lstsq(design, osim.path_length(model, muscle, q), rcond=None)[0]
        rows = []
        for c in coords:  # OpenSim's arm less -dL/dq (moving points beyond their range)
            h = 1e-6
            up, down = {**q, c: q[c] + h}, {**q, c: q[c] - h}
            slope = (osim.path_length(model, muscle, up) - osim.path_length(model, muscle, down)) / (2 * h)
            gap = osim.path_moment_arm(model, muscle, q, c) + slope
            rows.append(
                np.linalg.lstsq(design, gap, rcond=None)[0]
                if np.abs(gap).max() > ARM_CORRECTION_MIN
                else np.zeros(len(table))
            )
        lower.append(centre - half)
        upper.append(centre + half)
        length.append(coef)
        correction.append(np.stack(rows))
    return MusclePath(
        tuple(coords),
        switch,
        degree,
        breaks,
        np.array(lower),
        np.array(upper),
        np.array(length),
        np.array(correction),
    )
