"""The four-bar linkage: geometry, inertia and the checks that it can run as a crank-rocker.

Conventions (shared by the whole package):

* The mechanism plane has x to the right and y up; gravity acts along -y by default.
* A (``P0``) is the crank's ground pivot, at the origin. B is the rocker's ground pivot, at
  ``(ground_length, 0)``.
* P1 is the crank-coupler joint, P2 the coupler-rocker joint.
* All quantities are SI: metres, kilograms, kg m^2, m/s^2.

:class:`FourBarMechanism` is the first implementation of the linkage protocol
(:class:`~vsensor_env.physics.linkage.Linkage`): its markers are P0, P1, P2 (P0 fixed), its ground
reactions ``[F_xA, F_yA, F_xB, F_yB]``, computed by the closed form of
:mod:`~vsensor_env.physics.dynamics`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, ClassVar

import numpy as np

from vsensor_env.physics import dynamics
from vsensor_env.physics._fields import check_bodies, check_finite, check_lengths, normalise_fields
from vsensor_env.physics.linkage import ClosedFormMethods, LinkageDrawing, register_linkage

__all__ = [
    "DEFAULT_SECTION",
    "LINK_NAMES",
    "STEEL_DENSITY",
    "FourBarMechanism",
    "uniform_bar",
]

#: Density of steel [kg/m^3] used for the default links.
STEEL_DENSITY = 7850.0
#: Default bar section, in-plane width x thickness [m] (30 x 12 mm).
DEFAULT_SECTION = (0.030, 0.012)

LINK_NAMES = ("crank", "coupler", "rocker")
_LENGTHS = ("ground_length", "crank_length", "coupler_length", "rocker_length")


def uniform_bar(
    length: float, section: tuple[float, float] = DEFAULT_SECTION, density: float = STEEL_DENSITY
) -> tuple[float, float]:
    """Mass [kg] and centroidal inertia [kg m^2] of a uniform rectangular bar.

    The bar lies in the mechanism plane with in-plane width ``section[0]``; the inertia is about
    the axis normal to the plane, ``m (L^2 + w^2) / 12``.
    """
    width, thickness = section
    mass = density * width * thickness * length
    inertia = mass * (length**2 + width**2) / 12.0
    return mass, inertia


def _default_masses_inertias() -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    props = [uniform_bar(length) for length in (0.08, 0.30, 0.25)]
    return (tuple(p[0] for p in props), tuple(p[1] for p in props))  # type: ignore[return-value]


_DEFAULT_MASSES, _DEFAULT_INERTIAS = _default_masses_inertias()


@register_linkage
@dataclass(frozen=True)
class FourBarMechanism(ClosedFormMethods):
    """A planar four-bar linkage driven at the crank.

    Arguments:
        ground_length: distance AB between the ground pivots [m].
        crank_length: A-P1 [m].
        coupler_length: P1-P2 [m].
        rocker_length: B-P2 [m].
        masses: (crank, coupler, rocker) masses [kg].
        inertias: (crank, coupler, rocker) inertias about each centre of mass [kg m^2].
        com_fractions: (crank, coupler, rocker) position of each centre of mass as the fraction
            of the way along the link from its first joint (A for the crank, P1 for the coupler,
            B for the rocker). 0.5 is the middle of a uniform bar.
        gravity: gravity vector in the mechanism plane [m/s^2].
        branch: assembly branch, +1 or -1. +1 puts P2 on the left of the directed line P1 -> B
            (for the default linkage, the "open" configuration with P2 above the ground line).

    The defaults are a Grashof crank-rocker of uniform steel bars with a 30 x 12 mm section:
    AB = 0.30 m, crank 0.08 m, coupler 0.30 m, rocker 0.25 m.

    Raises:
        ValueError: when a length, mass or inertia is not positive, when the linkage cannot be
            assembled, or when the crank cannot turn a full revolution.
    """

    type: ClassVar[str] = "four-bar"
    marker_names: ClassVar[tuple[str, ...]] = ("P0", "P1", "P2")
    fixed_markers: ClassVar[tuple[str, ...]] = ("P0",)
    reaction_names: ClassVar[tuple[str, ...]] = ("F_xA", "F_yA", "F_xB", "F_yB")
    closed_form: ClassVar[ModuleType] = dynamics

    ground_length: float = 0.30
    crank_length: float = 0.08
    coupler_length: float = 0.30
    rocker_length: float = 0.25
    masses: tuple[float, float, float] = field(default=_DEFAULT_MASSES)
    inertias: tuple[float, float, float] = field(default=_DEFAULT_INERTIAS)
    com_fractions: tuple[float, float, float] = (0.5, 0.5, 0.5)
    gravity: tuple[float, float] = (0.0, -9.81)
    branch: int = 1

    def __post_init__(self) -> None:
        # Float tuples and floats, so that the dataclass stays hashable and comparable.
        sizes = {"masses": 3, "inertias": 3, "com_fractions": 3, "gravity": 2}
        normalise_fields(self, sizes, _LENGTHS)
        self._validate()

    # ------------------------------------------------------------------ validation
    def _validate(self) -> None:
        check_lengths(self, _LENGTHS)
        check_bodies(self, LINK_NAMES, {"masses": "kg", "inertias": "kg m^2"})
        check_finite(self, LINK_NAMES)
        if (
            isinstance(self.branch, bool)
            or not isinstance(self.branch, int)
            or self.branch not in (1, -1)
        ):
            raise ValueError(f"branch={self.branch!r} must be +1 or -1")

        g, a, c, r = self.ground_length, self.crank_length, self.coupler_length, self.rocker_length
        # |P1 - B| sweeps [|g - a|, g + a] over a crank revolution; the dyad closes only when
        # that distance lies in [|c - r|, c + r].
        d_min, d_max = abs(g - a), g + a
        lo, hi = abs(c - r), c + r
        if d_max < lo or d_min > hi:
            raise ValueError(
                f"the linkage cannot be assembled at any crank angle: with ground_length={g}, "
                f"crank_length={a}, coupler_length={c}, rocker_length={r} the distance P1-B "
                f"ranges over [{d_min:.4g}, {d_max:.4g}] m but the coupler and rocker only "
                f"reach [{lo:.4g}, {hi:.4g}] m"
            )
        # Strict inequalities with a small margin keep the crank away from toggle positions,
        # where the coupler and rocker align and the joint forces become unbounded.
        margin = 1e-6 * max(g, a, c, r)
        if d_max > hi - margin or d_min < lo + margin:
            lengths = sorted([g, a, c, r])
            grashof = lengths[0] + lengths[3] <= lengths[1] + lengths[2]
            kind = "Grashof" if grashof else "non-Grashof"
            raise ValueError(
                f"the crank cannot turn fully: this {kind} linkage (ground_length={g}, "
                f"crank_length={a}, coupler_length={c}, rocker_length={r}) needs "
                f"ground_length + crank_length < coupler_length + rocker_length "
                f"({d_max:.4g} < {hi:.4g}) and |ground_length - crank_length| > "
                f"|coupler_length - rocker_length| ({d_min:.4g} > {lo:.4g})"
            )

    # ------------------------------------------------------------------ derived values
    @property
    def pivot_a(self) -> tuple[float, float]:
        """Crank ground pivot A (P0) [m], the origin."""
        return (0.0, 0.0)

    @property
    def pivot_b(self) -> tuple[float, float]:
        """Rocker ground pivot B [m]."""
        return (self.ground_length, 0.0)

    @property
    def total_mass(self) -> float:
        return float(sum(self.masses))

    # ------------------------------------------------------------------ linkage protocol
    def joint_positions(self, crank_angle: Any) -> np.ndarray:
        """P0, P1, P2 [m] for crank angles of shape S: shape ``S + (3, 2)``."""
        p1x, p1y, p2x, p2y = dynamics.joint_path(self, np.asarray(crank_angle, float))[:4]
        return _stack_points(np.zeros_like(p1x), (p1x, p1y), (p2x, p2y))

    def joint_jacobian(self, crank_angle: Any) -> np.ndarray:
        """d(P0, P1, P2)/d(crank angle) [m/rad]: shape ``S + (3, 2)`` (P0 does not move)."""
        d1x, d1y, d2x, d2y = dynamics.joint_path(self, np.asarray(crank_angle, float))[4:]
        return _stack_points(np.zeros_like(d1x), (d1x, d1y), (d2x, d2y))

    def reactions(self, crank_angle: Any, crank_speed: Any, crank_acceleration: Any) -> np.ndarray:
        """``[F_xA, F_yA, F_xB, F_yB]`` [N], shape ``S + (4,)``
        (:func:`~vsensor_env.physics.dynamics.inverse_dynamics`)."""
        solved = dynamics.inverse_dynamics(self, crank_angle, crank_speed, crank_acceleration)
        return solved.reactions

    def crank_torque(
        self, crank_angle: Any, crank_speed: Any, crank_acceleration: Any
    ) -> np.ndarray:
        """Drive torque on the crank [N m], shape S."""
        return dynamics.inverse_dynamics(self, crank_angle, crank_speed, crank_acceleration).torque

    def moving_joints(self, crank_angle: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(p1, p2)`` [m], shape ``S + (2,)`` each (:func:`vsensor_env.physics.joints.
        moving_joints`)."""
        kin = dynamics.kinematics(self, crank_angle)
        return np.asarray(kin.p1), np.asarray(kin.p2)

    def drawing(self) -> LinkageDrawing:
        """Crank A-P1, coupler P1-P2 and rocker P2-B; pivots A and B; the P1 fiducial turns
        with the crank, the P2 one with the rocker."""
        bars = (("crank", 0, 1), ("coupler", 1, 2), ("rocker", 2, 3))
        return LinkageDrawing(bars, pivots=(0, 3), mounts=(None, 0, 3))

    def reach(self) -> float:
        """A bound [m] on the distance between any two points of the linkage: the sum of its
        four lengths (what the env's observation bound is built from)."""
        return self.ground_length + self.coupler_length + self.rocker_length + self.crank_length

    def swept_bounds(self, *, samples: int = 4096) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` [m] of the pivots, the P1 circle and the P2 arc."""
        return _swept_bounds(self, samples)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable SI description of the mechanism, tagged ``"type": "four-bar"``."""
        return {
            "type": self.type,
            "ground_length": self.ground_length,
            "crank_length": self.crank_length,
            "coupler_length": self.coupler_length,
            "rocker_length": self.rocker_length,
            "masses": list(self.masses),
            "inertias": list(self.inertias),
            "com_fractions": list(self.com_fractions),
            "pivot_a": list(self.pivot_a),
            "pivot_b": list(self.pivot_b),
            "gravity": list(self.gravity),
            "branch": self.branch,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> FourBarMechanism:
        """Inverse of :meth:`to_dict`; ``pivot_a``/``pivot_b`` are checked, not stored, and
        ``type`` may be absent (files of format version 1) or ``"four-bar"``.

        Raises:
            ValueError: an unknown key (a misspelt one would otherwise leave that value at its
                default silently), or a value the constructor refuses.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"mechanism {data!r} must be a dict (FourBarMechanism.to_dict())")
        known = (
            "ground_length",
            "crank_length",
            "coupler_length",
            "rocker_length",
            "masses",
            "inertias",
            "com_fractions",
            "gravity",
            "branch",
        )
        if data.get("type", cls.type) != cls.type:
            raise ValueError(
                f"mechanism type {data['type']!r} is not a {cls.type!r}; load it with "
                "vsensor_env.physics.linkage_from_dict"
            )
        unknown = sorted(set(data) - {*known, "type", "pivot_a", "pivot_b"}, key=str)
        if unknown:
            raise ValueError(
                f"mechanism has unknown key(s) {unknown}; allowed: {', '.join(known)} "
                "(and pivot_a, pivot_b, which are checked)"
            )
        mech = cls(
            **{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items() if k in known}
        )
        if "pivot_a" in data and tuple(data["pivot_a"]) != mech.pivot_a:
            raise ValueError(f"pivot_a={data['pivot_a']!r} must be the origin (0, 0)")
        if "pivot_b" in data and tuple(data["pivot_b"]) != mech.pivot_b:
            raise ValueError(f"pivot_b={data['pivot_b']!r} disagrees with ground_length")
        return mech


def _stack_points(p0: np.ndarray, *points: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """``S + (1 + len(points), 2)`` from a zero P0 and (x, y) component pairs of shape S."""
    return np.stack([np.stack((p0, p0), -1), *(np.stack(p, -1) for p in points)], -2)


def _swept_bounds(mech: FourBarMechanism, samples: int) -> tuple[float, float, float, float]:
    a = mech.crank_length
    theta = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    p2 = dynamics.kinematics(mech, theta).p2
    bx, by = mech.pivot_b
    xs = np.concatenate([p2[:, 0], [0.0, bx, -a, a]])
    ys = np.concatenate([p2[:, 1], [0.0, by, -a, a]])
    return (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
