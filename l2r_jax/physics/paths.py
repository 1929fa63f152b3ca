"""Musculotendon path lengths and moment arms as piecewise polynomials of the joint coordinates.

Each muscle's path length L (m) is a polynomial of the 1 to V coordinates it crosses (hip, knee,
ankle of its side), fitted by the converter (``l2r_jax.opensim.pathfit``) to the original model's own path
over the joints' ranges; its moment arms are the polynomial's exact derivatives, r = -dL/dq (m).
OpenSim's conditional path points (on the path only inside a coordinate range) and the clamp of
its moving points to their coordinate's range make the path piecewise in one coordinate, the
muscle's *switch*: there is one polynomial per interval between the switch's breakpoints, so the
switches themselves need no stand-in. Where OpenSim applies the tension along a moment arm that
is not -dL/dq (a moving point beyond its coordinate's range, ``MovingPathPoint::getdPointdQ``), a
fitted correction polynomial is added to the arm. Beyond a piece's box the length is extended
linearly (the arms stay at their value on the box's face).

Polynomials are in scaled variables x = (q - centre) / half-width of the piece's box, monomials of
total degree <= ``degree``. Evaluation is over ``xp`` (numpy or jax.numpy), for one pose (6,) or a
batch (..., 6) of the six leg coordinates in ``LEG_JOINTS`` order.

Stored in the MJCF's ``<custom>`` (converter-written, read by ``from_model``):
``<text name="path_coordinates:M" data="hip_flexion_r knee_angle_r"/>``,
``<text name="path_switch:M" data="knee_angle_r"/>`` (``NO_SWITCH`` for one piece),
``<numeric name="path:M" data="degree pieces breaks..."/>`` and, per piece k, ``<numeric
name="path:M:k" data="lower... upper... length coefficients... arm corrections..."/>``.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from l2r_jax.names import LEG_JOINTS

NO_SWITCH = "none"  # the path_switch text of a path in one piece


def exponents(n_vars: int, degree: int) -> np.ndarray:
    """(M, n_vars) exponents of the monomials of total degree <= ``degree``, in the stored order."""
    rows = [e for e in itertools.product(range(degree + 1), repeat=n_vars) if sum(e) <= degree]
    return np.array(rows, dtype=np.int64).reshape(-1, n_vars)


@dataclasses.dataclass(frozen=True)
class MusclePath:
    """One muscle's piecewise polynomial path, as fitted and stored.

    ``coordinates``: the V_m coordinates it crosses (variable order); ``switch``: the coordinate
    whose ``breaks`` (K-1 increasing values, rad) select among the K pieces, None for one piece;
    per piece k: ``lower[k]``, ``upper[k]`` (V_m,) the box of its scaled variables (rad),
    ``length[k]`` (M_m,) coefficients (m), ``arm_correction[k]`` (V_m, M_m) coefficients (m)."""

    coordinates: tuple[str, ...]
    switch: str | None
    degree: int
    breaks: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    length: np.ndarray
    arm_correction: np.ndarray

    def __post_init__(self):
        v, k = len(self.coordinates), len(self.breaks) + 1
        m = len(exponents(v, self.degree))
        shapes = {"lower": (k, v), "upper": (k, v), "length": (k, m), "arm_correction": (k, v, m)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"path {name} must have shape {shape}, got {np.shape(getattr(self, name))}")
        if self.switch is None and k != 1:
            raise ValueError("a path without a switch coordinate has one piece")
        if np.any(np.diff(self.breaks) <= 0) or np.any(self.upper <= self.lower):
            raise ValueError("path breaks must increase and every box must have upper > lower")

    def numerics(self) -> list[np.ndarray]:
        """The stored numeric data: ``path:M`` (degree, pieces, breaks), then one ``path:M:k`` per
        piece k (lower, upper, length coefficients, arm corrections); MuJoCo's XML reader takes
        at most 500 values per numeric."""
        return [
            np.concatenate([[self.degree, len(self.lower)], self.breaks]),
            *(
                np.concatenate([lo, hi, c, a.ravel()])
                for lo, hi, c, a in zip(self.lower, self.upper, self.length, self.arm_correction)
            ),
        ]

    @classmethod
    def parse(cls, coordinates: tuple[str, ...], switch: str | None, numerics: list) -> MusclePath:
        """The inverse of ``numerics``."""
        head, *pieces = (np.asarray(d, dtype=np.float64) for d in numerics)
        degree, k = int(head[0]), int(head[1])
        v = len(coordinates)
        m = len(exponents(v, degree))
        if len(pieces) != k or head.size != k + 1 or any(p.size != 2 * v + m + v * m for p in pieces):
            raise ValueError(f"path data of {coordinates} do not hold {k} pieces of degree {degree}")
        pieces = np.stack(pieces)
        return cls(
            coordinates,
            switch,
            degree,
            head[2:],
            pieces[:, :v],
            pieces[:, v : 2 * v],
            pieces[:, 2 * v : 2 * v + m],
            pieces[:, 2 * v + m :].reshape(k, v, m),
        )


@dataclasses.dataclass(frozen=True, eq=False)
class PathGroup:
    """The muscles of one number of coordinates V, padded to K pieces and M monomials."""

    muscles: np.ndarray  # (g,) indices of its muscles
    variable: np.ndarray  # (g, V) index of each variable into the leg coordinates
    switch: np.ndarray  # (g,) index into the leg coordinates of the switch (0 for one piece)
    breaks: np.ndarray  # (g, K-1) increasing, +inf padded
    centre: np.ndarray  # (g, K, V) rad
    half_width: np.ndarray  # (g, K, V) rad
    # (g, K, 1 + 2V, M) coefficients, per piece, of: the length (m), its slope in each scaled
    # variable (m; the derivative of the length polynomial), each arm correction (m)
    coefficients: np.ndarray
    exponents: np.ndarray  # (M, V)

    @classmethod
    def of(cls, indices: list[int], paths: list[MusclePath]) -> PathGroup:
        v = len(paths[0].coordinates)
        degree = max(p.degree for p in paths)
        k = max(len(p.breaks) + 1 for p in paths)
        table = exponents(v, degree)
        row = {tuple(e): i for i, e in enumerate(table.tolist())}
        g, m = len(paths), len(table)
        derivative = np.zeros(
            (v, m, m)
        )  # in scaled variable w: x^e -> e_w x^(e - 1_w), on coefficient vectors
        for j, e in enumerate(table.tolist()):
            for w in range(v):
                if e[w]:
                    derivative[w, row[tuple(e[:w]) + (e[w] - 1,) + tuple(e[w + 1 :])], j] = e[w]
        out = dict(
            variable=np.zeros((g, v), np.int64),
            switch=np.zeros(g, np.int64),
            breaks=np.full((g, k - 1), np.inf),
            centre=np.zeros((g, k, v)),
            half_width=np.ones((g, k, v)),
            coefficients=np.zeros((g, k, 1 + 2 * v, m)),
        )
        for i, p in enumerate(paths):
            try:
                out["variable"][i] = [LEG_JOINTS.index(c) for c in p.coordinates]
                out["switch"][i] = LEG_JOINTS.index(p.switch) if p.switch is not None else 0
            except ValueError as e:
                raise ValueError(
                    f"path coordinates {p.coordinates} / switch {p.switch} must be among {LEG_JOINTS}"
                ) from e
            kp = len(p.breaks) + 1
            out["breaks"][i, : kp - 1] = p.breaks
            cols = [row[tuple(e)] for e in exponents(v, p.degree).tolist()]
            for j in range(k):
                src = min(j, kp - 1)  # pieces beyond the muscle's own are never selected
                out["centre"][i, j] = (p.lower[src] + p.upper[src]) / 2
                out["half_width"][i, j] = (p.upper[src] - p.lower[src]) / 2
                coef = out["coefficients"][i, j]
                coef[0, cols] = p.length[src]
                coef[1 : 1 + v] = coef[0] @ derivative.transpose(0, 2, 1)
                coef[1 + v :][:, cols] = p.arm_correction[src]
        return cls(np.asarray(indices), exponents=table, **out)


@dataclasses.dataclass(frozen=True, eq=False)
class PathPolynomials:
    """The paths of n muscles, grouped by their number of coordinates for batched evaluation;
    per muscle, V (the largest number of coordinates) variable slots."""

    groups: tuple[PathGroup, ...]
    variable: np.ndarray  # (n, V) index into the leg coordinates of each slot (0 where unused)
    used: np.ndarray  # (n, V) bool: the slot is one of the muscle's coordinates
    to_coordinates: np.ndarray  # (n, V, 6) one-hot: slot -> leg coordinate
    order: np.ndarray  # (n,) muscle i's position in the groups' concatenation

    @classmethod
    def from_paths(cls, paths: list[MusclePath]) -> PathPolynomials:
        n, v = len(paths), max(len(p.coordinates) for p in paths)
        by_size: dict[int, list[int]] = {}
        for i, p in enumerate(paths):
            by_size.setdefault(len(p.coordinates), []).append(i)
        groups = tuple(PathGroup.of(ids, [paths[i] for i in ids]) for _, ids in sorted(by_size.items()))
        variable, used = np.zeros((n, v), np.int64), np.zeros((n, v), bool)
        for group in groups:
            width = group.variable.shape[1]
            variable[group.muscles, :width], used[group.muscles, :width] = group.variable, True
        to_coordinates = np.zeros((n, v, len(LEG_JOINTS)))
        for i in range(n):
            to_coordinates[i, used[i].nonzero()[0], variable[i, used[i]]] = 1.0
        order = np.argsort(np.concatenate([g.muscles for g in groups]))
        return cls(groups, variable, used, to_coordinates, order)

    @property
    def size(self) -> int:
        return self.variable.shape[0]


def _group_lengths_and_arms(xp, group: PathGroup, q):
    """(lengths (..., g), arms (..., g, V)) of one group at leg coordinates q (..., 6)."""
    n_vars, degree = group.exponents.shape[1], int(group.exponents.max(initial=0))
    piece = xp.sum(q[..., group.switch][..., None] >= group.breaks, axis=-1)  # (..., g)

    muscle = np.arange(group.switch.shape[0])

    def pick(table):  # (g, K, ...) -> (..., g, ...): each muscle's selected piece
        return xp.asarray(table)[muscle, piece]

    centre, half = pick(group.centre), pick(group.half_width)
    x = (q[..., group.variable] - centre) / half  # (..., g, V)
    inside = xp.clip(x, -1.0, 1.0)
    powers = xp.concatenate(
        [xp.ones_like(inside)[..., None], xp.cumprod(xp.repeat(inside[..., None], degree, axis=-1), axis=-1)],
        axis=-1,
    )
    monomial = powers[..., 0, group.exponents[:, 0]]
    for v in range(1, n_vars):
        monomial = monomial * powers[..., v, group.exponents[:, v]]  # (..., g, M)
    values = xp.einsum("...jm,...m->...j", pick(group.coefficients), monomial)  # (..., g, 1 + 2V)
    slope = values[..., 1 : 1 + n_vars]
    length = values[..., 0] + xp.sum(slope * (x - inside), axis=-1)  # linear beyond the box
    return length, -slope / half + values[..., 1 + n_vars :]


def lengths_and_arms(xp, paths: PathPolynomials, q):
    """Path lengths (..., n) (m) and moment arms (..., n, V) (m, per variable slot; 0 in unused
    slots) at leg coordinates ``q`` (..., 6) (rad)."""
    q = xp.asarray(q)
    v = paths.variable.shape[1]
    lengths, arms = [], []
    for group in paths.groups:
        length, arm = _group_lengths_and_arms(xp, group, q)
        lengths.append(length)
        pad = v - arm.shape[-1]
        arms.append(
            xp.concatenate([arm, xp.zeros(arm.shape[:-1] + (pad,), arm.dtype)], axis=-1) if pad else arm
        )
    return (
        xp.concatenate(lengths, axis=-1)[..., paths.order],
        xp.concatenate(arms, axis=-2)[..., paths.order, :],
    )


def generalized_forces(xp, paths: PathPolynomials, tension, arms):
    """(..., 6) generalized forces (N m) on the leg coordinates of tensions (..., n) (N, pulling)
    along moment arms (..., n, V) (m)."""
    return xp.einsum("...nv,nvc->...c", tension[..., None] * arms, paths.to_coordinates)
