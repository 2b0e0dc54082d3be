"""The slider-crank: geometry, inertia, closed-form kinematics and Newton-Euler inverse dynamics.

The second mechanism of the package (presses, compressors, pumps, engines), implementing the
linkage protocol (:mod:`vsensor_env.physics.linkage`).

Geometry (SI units, the package's mechanism plane: x right, y up, gravity along -y):

* A (``P0``) is the crank's ground pivot at the origin; P1 the crank pin (crank A-P1);
* the connecting rod joins P1 to the piston pin P2;
* the slider (piston) carries P2 along a straight frictionless guide of direction
  ``u = (cos guide_angle, sin guide_angle)``; the guide line passes at the signed distance
  ``offset`` from A along its normal ``n = (-sin guide_angle, cos guide_angle)`` (``n`` is
  ``u`` turned a quarter turn counter-clockwise: +y for the default horizontal guide).
  The slider runs on the +u side of the crank.

With ``phi = crank_angle - guide_angle`` the piston's position along the guide is the textbook
``s = r cos(phi) + sqrt(l^2 - (r sin(phi) - e)^2)`` (r crank, l rod, e offset).

Ground reactions (the force the ground exerts on the mechanism, in the order of
:attr:`SliderCrankMechanism.reaction_names`):

* ``F_xA``, ``F_yA`` [N]: the crank pivot's force on the crank;
* ``F_N`` [N]: the guide's normal force on the slider along ``n`` (positive pushes the slider
  towards +n: up for the default guide). The slider's centre of mass is at the piston pin, so
  the guide's moment on the slider is zero and not a reaction of its own. The guide is
  frictionless: it exerts no force along ``u``.

Unknowns of the Newton-Euler system (8 equations: 3 for the crank, 3 for the rod, 2 for the
slider, which only translates): ``F_A`` (2), ``F_12`` the crank's force on the rod at P1 (2),
``F_23`` the rod's force on the slider at P2 (2), ``F_N`` (1) and the drive torque ``tau``.
:func:`solve_newton_euler` eliminates them in closed form; the pymunk model
(:mod:`vsensor_env.physics.slider_crank_simulation`) reuses it with its own accelerations.
"""

from __future__ import annotations

import functools
import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from vsensor_env.physics._fields import check_bodies, check_finite, check_lengths, normalise_fields
from vsensor_env.physics.dynamics import InverseDynamics
from vsensor_env.physics.linkage import ClosedFormMethods, LinkageDrawing, register_linkage
from vsensor_env.physics.mechanism import STEEL_DENSITY, uniform_bar

__all__ = [
    "DEFAULT_SLIDER_SIZE",
    "SliderCrankKinematics",
    "SliderCrankMechanism",
    "crank_equation",
    "forward_dynamics",
    "ground_reactions",
    "inverse_dynamics",
    "joint_path",
    "kinematics",
    "mechanical_energy",
    "solve_newton_euler",
    "speed_scales",
]

#: Default slider block: length along the guide x height across it x depth [m] (40 x 30 x 30 mm).
DEFAULT_SLIDER_SIZE = (0.040, 0.030, 0.030)
_BODY_NAMES = ("crank", "rod", "slider")


def _default_masses_inertias() -> tuple[tuple[float, float, float], tuple[float, float]]:
    crank, rod = uniform_bar(0.08), uniform_bar(0.30)
    length, height, depth = DEFAULT_SLIDER_SIZE
    slider = STEEL_DENSITY * length * height * depth
    return (crank[0], rod[0], slider), (crank[1], rod[1])


_DEFAULT_MASSES, _DEFAULT_INERTIAS = _default_masses_inertias()


@register_linkage
@dataclass(frozen=True)
class SliderCrankMechanism(ClosedFormMethods):
    """A planar slider-crank (crank, connecting rod, slider on a straight guide) driven at the
    crank.

    Arguments:
        crank_length: A-P1 [m].
        rod_length: P1-P2, the connecting rod [m].
        offset: signed distance [m] of the guide line from A along the guide normal ``n``
            (0 for an in-line slider-crank).
        guide_angle: direction of the guide [rad] from +x (0: horizontal, slider to the right
            of the crank; pi/2: vertical, slider above it).
        masses: (crank, rod, slider) masses [kg].
        inertias: (crank, rod) inertias about each centre of mass [kg m^2]. The slider only
            translates, so its inertia never enters the dynamics.
        com_fractions: (crank, rod) position of each centre of mass as the fraction of the way
            from its first joint (A for the crank, P1 for the rod); 0.5 is a uniform bar. The
            slider's centre of mass is the piston pin P2.
        gravity: gravity vector in the mechanism plane [m/s^2].
        slider_size: (length along the guide, height across it) of the drawn slider block [m]:
            what the camera must see and the renderer draws; it does not enter the dynamics.

    The defaults are uniform steel bars of 30 x 12 mm section (crank 0.08 m, rod 0.30 m, as the
    four-bar's crank and coupler), a 40 x 30 x 30 mm steel slider block and a 0.02 m offset.

    Raises:
        ValueError: a length, mass or inertia that is not positive, or a crank that cannot turn
            fully (``rod_length`` must exceed ``crank_length + |offset|``).
    """

    type: ClassVar[str] = "slider-crank"
    marker_names: ClassVar[tuple[str, ...]] = ("P0", "P1", "P2")
    fixed_markers: ClassVar[tuple[str, ...]] = ("P0",)
    reaction_names: ClassVar[tuple[str, ...]] = ("F_xA", "F_yA", "F_N")

    crank_length: float = 0.08
    rod_length: float = 0.30
    offset: float = 0.02
    guide_angle: float = 0.0
    masses: tuple[float, float, float] = field(default=_DEFAULT_MASSES)
    inertias: tuple[float, float] = field(default=_DEFAULT_INERTIAS)
    com_fractions: tuple[float, float] = (0.5, 0.5)
    gravity: tuple[float, float] = (0.0, -9.81)
    slider_size: tuple[float, float] = DEFAULT_SLIDER_SIZE[:2]

    def __post_init__(self) -> None:
        sizes = {"masses": 3, "inertias": 2, "com_fractions": 2, "gravity": 2, "slider_size": 2}
        normalise_fields(self, sizes, ("crank_length", "rod_length", "offset", "guide_angle"))
        self._validate()

    def _validate(self) -> None:
        check_lengths(self, ("crank_length", "rod_length"))
        for name in ("offset", "guide_angle"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name}={getattr(self, name)!r} must be finite")
        units = {"masses": "kg", "inertias": "kg m^2", "slider_size": "m"}
        check_bodies(self, _BODY_NAMES, units)
        check_finite(self, _BODY_NAMES)
        r, l, e = self.crank_length, self.rod_length, self.offset
        # The rod reaches the guide at every crank angle only if l > r + |e|; at equality the
        # rod stands normal to the guide once a turn and the piston force becomes unbounded.
        if l <= (r + abs(e)) * (1.0 + 1e-6):
            raise ValueError(
                f"the crank cannot turn fully: rod_length={l} m must exceed crank_length + "
                f"|offset| = {r} + {abs(e)} = {r + abs(e):.6g} m"
            )

    # ------------------------------------------------------------------ derived values
    @property
    def pivot_a(self) -> tuple[float, float]:
        """Crank ground pivot A (P0) [m], the origin."""
        return (0.0, 0.0)

    @property
    def guide_direction(self) -> tuple[float, float]:
        """Unit vector u along the guide (the slider's +s direction)."""
        return (math.cos(self.guide_angle), math.sin(self.guide_angle))

    @property
    def guide_normal(self) -> tuple[float, float]:
        """Unit vector n normal to the guide (``u`` turned +90 deg): the sense of ``F_N`` and
        of ``offset``."""
        return (-math.sin(self.guide_angle), math.cos(self.guide_angle))

    @property
    def stroke(self) -> float:
        """Distance [m] between the piston's dead centres (``2 r`` when the offset is 0)."""
        r, l, e = self.crank_length, self.rod_length, self.offset
        return math.sqrt((l + r) ** 2 - e * e) - math.sqrt((l - r) ** 2 - e * e)

    @property
    def total_mass(self) -> float:
        return float(sum(self.masses))

    def piston_position(self, crank_angle: Any) -> np.ndarray:
        """Position s [m] of the piston pin P2 along the guide, from the foot of the normal
        through A: ``r cos(phi) + sqrt(l^2 - (r sin(phi) - e)^2)``, ``phi = theta - gamma``."""
        phi = np.asarray(crank_angle, dtype=float) - self.guide_angle
        r, l, e = self.crank_length, self.rod_length, self.offset
        return r * np.cos(phi) + np.sqrt(l * l - (r * np.sin(phi) - e) ** 2)

    # ------------------------------------------------------------------ linkage protocol
    def joint_positions(self, crank_angle: Any) -> np.ndarray:
        """P0, P1, P2 [m], shape ``S + (3, 2)`` for crank angles of shape S."""
        th = np.asarray(crank_angle, dtype=float)
        kin = kinematics(self, th)
        return np.stack([np.zeros(th.shape + (2,)), kin.p1, kin.p2], -2)

    def joint_jacobian(self, crank_angle: Any) -> np.ndarray:
        """d(P0, P1, P2)/d(crank angle) [m/rad], shape ``S + (3, 2)``."""
        th = np.asarray(crank_angle, dtype=float)
        kin = kinematics(self, th, np.ones_like(th))  # unit crank speed: velocities = dP/dtheta
        ux, uy = self.guide_direction
        ds, p1 = kin.slider_speed, kin.p1
        dp1 = np.stack([-p1[..., 1], p1[..., 0]], -1)  # P1 turns about A
        return np.stack([np.zeros_like(p1), dp1, np.stack([ds * ux, ds * uy], -1)], -2)

    def reactions(self, crank_angle: Any, crank_speed: Any, crank_acceleration: Any) -> np.ndarray:
        """``[F_xA, F_yA, F_N]`` [N], shape ``S + (3,)``."""
        return inverse_dynamics(self, crank_angle, crank_speed, crank_acceleration).reactions

    def crank_torque(
        self, crank_angle: Any, crank_speed: Any, crank_acceleration: Any
    ) -> np.ndarray:
        """Drive torque on the crank [N m], shape S."""
        return inverse_dynamics(self, crank_angle, crank_speed, crank_acceleration).torque

    def swept_bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` [m] of the crank circle and the slider block over
        its stroke (the rod lies between them)."""
        r, l, e = self.crank_length, self.rod_length, self.offset
        # Dead centres: P1 on the line A-P2, the rod extending (l + r) or overlapping (l - r).
        s_min, s_max = math.sqrt((l - r) ** 2 - e * e), math.sqrt((l + r) ** 2 - e * e)
        half_len, half_h = 0.5 * self.slider_size[0], 0.5 * self.slider_size[1]
        ux, uy = self.guide_direction
        nx, ny = self.guide_normal
        corners = np.array(
            [
                (sv * ux + (e + dn) * nx, sv * uy + (e + dn) * ny)
                for sv in (s_min - half_len, s_max + half_len)
                for dn in (-half_h, half_h)
            ]
        )
        x = np.concatenate([corners[:, 0], [-r, r]])
        y = np.concatenate([corners[:, 1], [-r, r]])
        return (float(x.min()), float(y.min()), float(x.max()), float(y.max()))

    def drawing(self) -> LinkageDrawing:
        """Crank A-P1 and rod P1-P2, pivot A, the guide (under the block, past both dead
        centres) and the slider block around the piston pin P2 (sized at mid-stroke)."""
        r, l, e = self.crank_length, self.rod_length, self.offset
        u, n = np.array(self.guide_direction), np.array(self.guide_normal)
        half_len, half_h = 0.5 * self.slider_size[0], 0.5 * self.slider_size[1]
        s0, s1 = math.sqrt((l - r) ** 2 - e * e), math.sqrt((l + r) ** 2 - e * e)
        mid = 0.5 * (s0 + s1) * u + e * n
        guide = ((s0 - 2.0 * half_len) * u + (e - half_h) * n,
                 (s1 + 2.0 * half_len) * u + (e - half_h) * n)  # fmt: skip
        return LinkageDrawing(
            (("crank", 0, 1), ("rod", 1, 2)),
            mounts=(None, 0, None),
            guides=(guide,),
            blocks=((2, mid, half_len * u, half_h * n),),
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable SI description, tagged ``"type": "slider-crank"``."""
        return {
            "type": self.type,
            "crank_length": self.crank_length,
            "rod_length": self.rod_length,
            "offset": self.offset,
            "guide_angle": self.guide_angle,
            "masses": list(self.masses),
            "inertias": list(self.inertias),
            "com_fractions": list(self.com_fractions),
            "gravity": list(self.gravity),
            "slider_size": list(self.slider_size),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SliderCrankMechanism:
        """Inverse of :meth:`to_dict`.

        Raises:
            ValueError: not a dict, another type tag, an unknown key, or a value the
                constructor refuses.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"mechanism {data!r} must be a dict (SliderCrankMechanism.to_dict())")
        if data.get("type", cls.type) != cls.type:
            raise ValueError(f"mechanism type {data['type']!r} is not {cls.type!r}")
        known = (
            "crank_length",
            "rod_length",
            "offset",
            "guide_angle",
            "masses",
            "inertias",
            "com_fractions",
            "gravity",
            "slider_size",
        )
        unknown = sorted(set(data) - {*known, "type"}, key=str)
        if unknown:
            raise ValueError(
                f"slider-crank has unknown key(s) {unknown}; allowed: {', '.join(known)}"
            )
        return cls(
            **{k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items() if k in known}
        )


# ---------------------------------------------------------------------- kinematics
@dataclass(frozen=True)
class SliderCrankKinematics:
    """Positions [m], angles [rad], rates and accelerations of the slider-crank.

    Every field has the shape of the crank state given to :func:`kinematics` (vectors gain a
    trailing axis of 2). ``rod_angle`` is the direction of P1->P2 from +x. ``slider_position``
    is s along the guide (see :meth:`SliderCrankMechanism.piston_position`), with its speed
    [m/s] and acceleration [m/s^2]. ``com_pos``, ``com_vel`` and ``com_acc`` hold the crank,
    rod and slider centres of mass, shape (..., 3, 2).
    """

    crank_angle: np.ndarray
    crank_speed: np.ndarray
    crank_acceleration: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    rod_angle: np.ndarray
    rod_speed: np.ndarray
    rod_acceleration: np.ndarray
    slider_position: np.ndarray
    slider_speed: np.ndarray
    slider_acceleration: np.ndarray
    com_pos: np.ndarray
    com_vel: np.ndarray
    com_acc: np.ndarray


def _state(crank_angle, crank_speed, crank_acceleration):
    th, w, al = (np.asarray(v, dtype=float) for v in (crank_angle, crank_speed, crank_acceleration))
    th, w, al = np.broadcast_arrays(th, w, al)
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(w)) and np.all(np.isfinite(al))):
        raise ValueError("crank_angle, crank_speed and crank_acceleration must be finite")
    return th, w, al


def kinematics(
    mechanism: SliderCrankMechanism, crank_angle, crank_speed=0.0, crank_acceleration=0.0
) -> SliderCrankKinematics:
    """Positions, velocities and accelerations of every body from the crank state (arrays
    broadcast; angles from +x, counter-clockwise positive)."""
    th, w, al = _state(crank_angle, crank_speed, crank_acceleration)
    m = mechanism
    r, l, e = m.crank_length, m.rod_length, m.offset
    gam = m.guide_angle
    ux, uy = m.guide_direction
    nx, ny = m.guide_normal
    f1, f2 = m.com_fractions
    # In the guide's frame (u, n): P1 = r (cos phi, sin phi), P2 = (s, e), rod at angle beta.
    phi = th - gam
    cp, sp = np.cos(phi), np.sin(phi)
    sb = (e - r * sp) / l
    cb = np.sqrt(1.0 - sb * sb)  # > 0: l > r + |e|
    s = r * cp + l * cb
    w2 = -r * w * cp / (l * cb)
    al2 = (r * (sp * w * w - cp * al) + l * sb * w2 * w2) / (l * cb)
    ds = -r * w * sp - l * sb * w2
    dds = -r * (sp * al + cp * w * w) - l * (sb * al2 + cb * w2 * w2)
    # World frame.
    ct, st = np.cos(th), np.sin(th)
    psi = gam + np.arctan2(sb, cb)
    cr, sr = np.cos(psi), np.sin(psi)
    p1 = np.stack([r * ct, r * st], -1)
    p2 = np.stack([s * ux + e * nx, s * uy + e * ny], -1)
    v1 = np.stack([-r * w * st, r * w * ct], -1)
    a1 = np.stack([-r * (al * st + w * w * ct), r * (al * ct - w * w * st)], -1)
    k2 = f2 * l
    rod_pos = p1 + k2 * np.stack([cr, sr], -1)
    rod_vel = v1 + k2 * np.stack([-w2 * sr, w2 * cr], -1)
    rod_acc = a1 + k2 * np.stack([-al2 * sr - w2 * w2 * cr, al2 * cr - w2 * w2 * sr], -1)
    slider_vel = np.stack([ds * ux, ds * uy], -1)
    slider_acc = np.stack([dds * ux, dds * uy], -1)
    return SliderCrankKinematics(
        crank_angle=th,
        crank_speed=w,
        crank_acceleration=al,
        p1=p1,
        p2=p2,
        rod_angle=psi,
        rod_speed=w2,
        rod_acceleration=al2,
        slider_position=s,
        slider_speed=ds,
        slider_acceleration=dds,
        com_pos=np.stack([f1 * p1, rod_pos, p2], -2),
        com_vel=np.stack([f1 * v1, rod_vel, slider_vel], -2),
        com_acc=np.stack([f1 * a1, rod_acc, slider_acc], -2),
    )


# ---------------------------------------------------------------------- dynamics
def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def solve_newton_euler(mechanism: SliderCrankMechanism, lever_arms, com_acc, angular_acc):
    """Solve the 8 Newton-Euler equations by elimination; floats or arrays.

    Arguments:
        mechanism: masses, inertias, gravity and the guide direction are taken from it.
        lever_arms: vectors from each body's centre of mass [m], pairs ``(x, y)``:
            ``"crank_a"``, ``"crank_p1"`` (crank), ``"rod_p1"``, ``"rod_p2"`` (rod). The slider's
            joint is its centre of mass. Each body uses its own arms, so a simulator whose
            joints have drifted apart by micrometres stays self-consistent.
        com_acc: ``((ax1, ay1), (ax2, ay2), (ax3, ay3))`` crank, rod and slider centre-of-mass
            accelerations [m/s^2].
        angular_acc: ``(al1, al2)`` crank and rod angular accelerations [rad/s^2].

    Returns:
        ``(F_A, F_12, F_23, F_N, tau)``: forces as pairs ``(x, y)``, ``F_N`` the guide's normal
        force along ``n`` [N], ``tau`` the drive torque [N m].
    """
    m1, m2, m3 = mechanism.masses
    i1, i2 = mechanism.inertias
    gx, gy = mechanism.gravity
    ux, uy = mechanism.guide_direction
    nx, ny = mechanism.guide_normal
    (ax1, ay1), (ax2, ay2), (ax3, ay3) = com_acc
    al1, al2 = angular_acc
    n1x, n1y = m1 * (ax1 - gx), m1 * (ay1 - gy)  # net force each body needs beyond gravity
    n2x, n2y = m2 * (ax2 - gx), m2 * (ay2 - gy)
    n3x, n3y = m3 * (ax3 - gx), m3 * (ay3 - gy)
    cax, cay = lever_arms["crank_a"]
    cpx, cpy = lever_arms["crank_p1"]
    q1x, q1y = lever_arms["rod_p1"]
    q2x, q2y = lever_arms["rod_p2"]
    # Rod, moments about its own P1: -(P2 - P1) x F_23 = I2 al2 + (c2 - P1) x n2.
    dx, dy = q2x - q1x, q2y - q1y
    mom2 = i2 * al2 + _cross(-q1x, -q1y, n2x, n2y)
    # Slider along the frictionless guide: u . F_23 = u . n3. With the rod equation a 2 x 2
    # system in F_23 whose determinant -(P2 - P1) . u never vanishes (l > r + |e|).
    t3 = ux * n3x + uy * n3y
    det = -(dx * ux + dy * uy)
    f23x = (-mom2 * uy - dx * t3) / det
    f23y = (-dy * t3 + ux * mom2) / det
    fn = nx * (n3x - f23x) + ny * (n3y - f23y)
    f12x, f12y = n2x + f23x, n2y + f23y
    fax, fay = n1x + f12x, n1y + f12y
    # Crank moments about its centre: arm_A x F_A - arm_P1 x F_12 + tau = I1 al1.
    tau = i1 * al1 - _cross(cax, cay, fax, fay) + _cross(cpx, cpy, f12x, f12y)
    return (fax, fay), (f12x, f12y), (f23x, f23y), fn, tau


def _ideal_arms(kin: SliderCrankKinematics) -> dict:
    c, p1, p2 = kin.com_pos, kin.p1, kin.p2
    return {
        "crank_a": (-c[..., 0, 0], -c[..., 0, 1]),
        "crank_p1": (p1[..., 0] - c[..., 0, 0], p1[..., 1] - c[..., 0, 1]),
        "rod_p1": (p1[..., 0] - c[..., 1, 0], p1[..., 1] - c[..., 1, 1]),
        "rod_p2": (p2[..., 0] - c[..., 1, 0], p2[..., 1] - c[..., 1, 1]),
    }


def inverse_dynamics(
    mechanism: SliderCrankMechanism, crank_angle, crank_speed=0.0, crank_acceleration=0.0
) -> InverseDynamics:
    """Ground reactions ``[F_xA, F_yA, F_N]`` (..., 3), joint forces (``joint_p1``: crank on
    rod, ``joint_p2``: rod on slider, (..., 2)) and the drive torque for a crank state."""
    kin = kinematics(mechanism, crank_angle, crank_speed, crank_acceleration)
    acc = kin.com_acc
    fa, f12, f23, fn, tau = solve_newton_euler(
        mechanism,
        _ideal_arms(kin),
        tuple((acc[..., i, 0], acc[..., i, 1]) for i in range(3)),
        (kin.crank_acceleration, kin.rod_acceleration),
    )
    return InverseDynamics(
        reactions=np.stack([fa[0], fa[1], fn], -1),
        joint_p1=np.stack(f12, -1),
        joint_p2=np.stack(f23, -1),
        torque=np.asarray(tau),
        p1=kin.p1,
        p2=kin.p2,
    )


def crank_equation(mechanism: SliderCrankMechanism, crank_angle, crank_speed=0.0):
    """``(inertia, bias)`` of the crank's equation of motion ``tau = inertia * alpha + bias``:
    the torque is linear in the crank acceleration at a fixed angle and speed."""
    th, w, _ = _state(crank_angle, crank_speed, 0.0)
    tau0 = inverse_dynamics(mechanism, th, w, 0.0).torque
    tau1 = inverse_dynamics(mechanism, th, w, 1.0).torque
    return tau1 - tau0, tau0


def forward_dynamics(
    mechanism: SliderCrankMechanism, crank_angle, crank_speed, torque
) -> tuple[np.ndarray, InverseDynamics]:
    """Crank acceleration [rad/s^2] a drive torque [N m] produces, and the forces then (as the
    four-bar's :func:`vsensor_env.physics.dynamics.forward_dynamics`): ``tau = M alpha + b``."""
    th, w, tau = _state(crank_angle, crank_speed, torque)
    inertia, bias = crank_equation(mechanism, th, w)
    alpha = (tau - bias) / inertia
    forces = inverse_dynamics(mechanism, th, w, alpha)
    return alpha, InverseDynamics(forces.reactions, forces.joint_p1, forces.joint_p2,
                                  np.asarray(tau), forces.p1, forces.p2)  # fmt: skip


@functools.lru_cache(maxsize=64)
def speed_scales(mechanism: SliderCrankMechanism) -> tuple[float, float, float]:
    """``(link ratio, least reduced inertia [kg m^2], largest static torque [N m])`` over a
    revolution, what a simulation's substep checks (the four-bar's
    ``simulation._speed_scales``): the rod turns at most ``r / sqrt(l^2 - (r + |e|)^2)`` times
    as fast as the crank."""
    th = np.linspace(0.0, 2.0 * np.pi, 721)
    kin = kinematics(mechanism, th, np.ones_like(th))
    ratio = max(1.0, float(np.abs(kin.rod_speed).max()))
    inertia, bias = crank_equation(mechanism, th, 0.0)
    return ratio, float(np.min(inertia)), float(np.max(np.abs(bias)))


def mechanical_energy(mechanism: SliderCrankMechanism, kin: SliderCrankKinematics) -> np.ndarray:
    """Kinetic plus gravitational potential energy [J] (zero potential at the origin)."""
    gx, gy = mechanism.gravity
    masses = np.asarray(mechanism.masses)
    i1, i2 = mechanism.inertias
    v2 = np.sum(kin.com_vel**2, axis=-1)  # (..., 3)
    kinetic = 0.5 * (np.sum(masses * v2, -1) + i1 * kin.crank_speed**2 + i2 * kin.rod_speed**2)
    potential = -np.sum(masses * (kin.com_pos[..., 0] * gx + kin.com_pos[..., 1] * gy), -1)
    return kinetic + potential


_SCALARS = (float, int, np.float64)


def _scalar_state(m: SliderCrankMechanism, th: float, w: float, al: float) -> tuple:
    """:func:`kinematics`' formulas on Python floats (per-frame state estimators call them
    thousands of times a second): pins, rod angle rates and centre-of-mass accelerations."""
    r, l, e = m.crank_length, m.rod_length, m.offset
    ux, uy = m.guide_direction
    nx, ny = m.guide_normal
    ct, st = math.cos(th), math.sin(th)
    cg, sg = ux, uy  # phi = th - gamma
    cp, sp = ct * cg + st * sg, st * cg - ct * sg
    sb = (e - r * sp) / l
    cb = math.sqrt(1.0 - sb * sb)
    s = r * cp + l * cb
    w2 = -r * w * cp / (l * cb)
    al2 = (r * (sp * w * w - cp * al) + l * sb * w2 * w2) / (l * cb)
    ds = -r * w * sp - l * sb * w2
    dds = -r * (sp * al + cp * w * w) - l * (sb * al2 + cb * w2 * w2)
    cr, sr = cb * ux - sb * uy, sb * ux + cb * uy  # rod direction: guide turned by beta
    p1 = (r * ct, r * st)
    p2 = (s * ux + e * nx, s * uy + e * ny)
    return p1, p2, (cr, sr), w2, al2, ds, dds


def ground_reactions(
    mechanism: SliderCrankMechanism, crank_angle, crank_speed=0.0, crank_acceleration=0.0
) -> tuple:
    """``(F_xA, F_yA, F_N)`` [N] as separate components (floats for a float state): the
    four-bar's :func:`vsensor_env.physics.dynamics.ground_reactions` for this mechanism."""
    state = (crank_angle, crank_speed, crank_acceleration)
    if not all(type(v) in _SCALARS for v in state):
        r = inverse_dynamics(mechanism, *state).reactions
        return tuple(r[..., i] for i in range(r.shape[-1]))
    th, w, al = (float(v) for v in state)
    if not (math.isfinite(th) and math.isfinite(w) and math.isfinite(al)):
        raise ValueError("crank_angle, crank_speed and crank_acceleration must be finite")
    m = mechanism
    (p1x, p1y), (p2x, p2y), (cr, sr), w2, al2, _, dds = _scalar_state(m, th, w, al)
    f1, f2 = m.com_fractions
    k2 = f2 * m.rod_length
    a1x = -m.crank_length * (al * math.sin(th) + w * w * math.cos(th))  # acceleration of P1
    a1y = m.crank_length * (al * math.cos(th) - w * w * math.sin(th))
    ux, uy = m.guide_direction
    acc = (
        (f1 * a1x, f1 * a1y),
        (a1x + k2 * (-al2 * sr - w2 * w2 * cr), a1y + k2 * (al2 * cr - w2 * w2 * sr)),
        (dds * ux, dds * uy),
    )
    c2x, c2y = p1x + k2 * cr, p1y + k2 * sr
    arms = {
        "crank_a": (-f1 * p1x, -f1 * p1y),
        "crank_p1": ((1.0 - f1) * p1x, (1.0 - f1) * p1y),
        "rod_p1": (p1x - c2x, p1y - c2y),
        "rod_p2": (p2x - c2x, p2y - c2y),
    }
    fa, _, _, fn, _ = solve_newton_euler(m, arms, acc, (al, al2))
    return fa[0], fa[1], fn


def joint_path(mechanism: SliderCrankMechanism, crank_angle) -> tuple:
    """``(p1x, p1y, p2x, p2y, dp1x, dp1y, dp2x, dp2y)``: P1 and P2 [m] and their derivatives
    in the crank angle [m/rad] (floats for a float angle), as the four-bar's
    :func:`vsensor_env.physics.dynamics.joint_path`."""
    if type(crank_angle) in _SCALARS:
        th = float(crank_angle)
        if not math.isfinite(th):
            raise ValueError("crank_angle must be finite")
        (p1x, p1y), (p2x, p2y), _, _, _, ds, _ = _scalar_state(mechanism, th, 1.0, 0.0)
        ux, uy = mechanism.guide_direction
        return p1x, p1y, p2x, p2y, -p1y, p1x, ds * ux, ds * uy
    p, d = mechanism.joint_positions(crank_angle), mechanism.joint_jacobian(crank_angle)
    return tuple(a[..., j, k] for a in (p, d) for j in (1, 2) for k in (0, 1))


# The closed form of this module behind the protocol's optional methods (ClosedFormMethods).
SliderCrankMechanism.closed_form = sys.modules[__name__]
