"""Closed-form kinematics and Newton-Euler inverse dynamics of the four-bar, vectorised over time.

This is the independent reference against which the pymunk simulation is checked, and the core
of the paper's multibody virtual sensor (:mod:`vsensor_env.baselines`).

Unknowns of the planar Newton-Euler system (9 linear equations, 3 per body):

* ``F_A`` (2): force of the ground on the crank at A,
* ``F_12`` (2): force of the crank on the coupler at P1,
* ``F_23`` (2): force of the coupler on the rocker at P2,
* ``F_B`` (2): force of the ground on the rocker at B,
* ``tau`` (1): driving torque the motor applies to the crank [N m].

:func:`solve_newton_euler` eliminates them in closed form (moments about each body's joint);
:func:`newton_euler_matrix` assembles the full 9 x 9 system for checking. Both work on Python
floats and on numpy arrays of any shape, so the simulation reuses the same code per frame.

One crank state given as Python floats takes a fast path: :func:`kinematics` and
:func:`inverse_dynamics` run the same formula body with ``math`` functions instead of numpy's
(chosen from the input type), so one sample costs microseconds instead of numpy's per-call
overhead. :func:`ground_reactions` (the reactions alone) and :func:`joint_path` (P1, P2 and their
derivatives in the crank angle) return floats for floats, for per-frame state estimators
(:mod:`vsensor_env.sensors.kalman`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vsensor_env.mechanism import FourBarMechanism


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


@dataclass(frozen=True)
class Kinematics:
    """Positions [m], angles [rad], rates [rad/s] and accelerations [rad/s^2] of the linkage.

    Every field is an array with the shape of the crank angle given to :func:`kinematics`.
    ``coupler_angle`` is the direction of P1->P2, ``rocker_angle`` that of B->P2, both from +x.
    ``com_acc`` holds the (x, y) accelerations [m/s^2] of the crank, coupler and rocker centres
    of mass, shape (..., 3, 2); ``com_pos`` their positions [m], same shape.
    """

    crank_angle: np.ndarray
    crank_speed: np.ndarray
    crank_acceleration: np.ndarray
    p1: np.ndarray
    p2: np.ndarray
    coupler_angle: np.ndarray
    coupler_speed: np.ndarray
    coupler_acceleration: np.ndarray
    rocker_angle: np.ndarray
    rocker_speed: np.ndarray
    rocker_acceleration: np.ndarray
    com_pos: np.ndarray
    com_vel: np.ndarray
    com_acc: np.ndarray


@dataclass(frozen=True)
class InverseDynamics:
    """Forces [N] and torque [N m] from :func:`inverse_dynamics`.

    ``reactions`` is ``[F_xA, F_yA, F_xB, F_yB]``, the force the ground exerts on the mechanism
    at A and at B, shape (..., 4). ``joint_p1`` is the force of the crank on the coupler and
    ``joint_p2`` that of the coupler on the rocker, shape (..., 2). ``torque`` is the torque the
    driver applies to the crank.
    """

    reactions: np.ndarray
    joint_p1: np.ndarray
    joint_p2: np.ndarray
    torque: np.ndarray


#: Elementary functions for one crank state given as Python floats (fast, no numpy overhead)
#: and for arrays; :func:`_link_terms` runs the same formulas on either.
_SCALAR_FNS = (math.cos, math.sin, math.sqrt, math.hypot, math.atan2, max)
_ARRAY_FNS = (np.cos, np.sin, np.sqrt, np.hypot, np.arctan2, np.maximum)
_SCALAR_TYPES = (float, int, np.float64)


def _crank_inputs(crank_angle, crank_speed, crank_acceleration):
    """``(th, w, al, fns)``: floats and the scalar functions, or broadcast arrays and numpy's."""
    types = _SCALAR_TYPES
    if (
        type(crank_angle) in types
        and type(crank_speed) in types
        and type(crank_acceleration) in types
    ):
        th, w, al = float(crank_angle), float(crank_speed), float(crank_acceleration)
        if not (math.isfinite(th) and math.isfinite(w) and math.isfinite(al)):
            raise ValueError("crank_angle, crank_speed and crank_acceleration must be finite")
        return th, w, al, _SCALAR_FNS
    th, w, al = np.broadcast_arrays(
        np.asarray(crank_angle, dtype=float),
        np.asarray(crank_speed, dtype=float),
        np.asarray(crank_acceleration, dtype=float),
    )
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(w)) and np.all(np.isfinite(al))):
        raise ValueError("crank_angle, crank_speed and crank_acceleration must be finite")
    return th, w, al, _ARRAY_FNS


def _joint_positions(m: FourBarMechanism, th, fns):
    """P1, P2 [m] and the coupler and rocker angles [rad] (floats or arrays)."""
    cos, sin, sqrt, hypot, atan2, maximum = fns
    a, c, r = m.crank_length, m.coupler_length, m.rocker_length
    bx, by = m.pivot_b
    ct, st = cos(th), sin(th)
    p1x, p1y = a * ct, a * st
    dx, dy = bx - p1x, by - p1y
    dist = hypot(dx, dy)
    ex, ey = dx / dist, dy / dist
    s = (c * c - r * r + dist * dist) / (2.0 * dist)
    h = sqrt(maximum(c * c - s * s, 0.0))
    p2x = p1x + s * ex - m.branch * h * ey
    p2y = p1y + s * ey + m.branch * h * ex
    phi2 = atan2(p2y - p1y, p2x - p1x)
    phi3 = atan2(p2y - by, p2x - bx)
    return ct, st, p1x, p1y, p2x, p2y, phi2, phi3


def _link_rates(m: FourBarMechanism, th, w, phi2, phi3, fns):
    """Coupler and rocker angular speeds [rad/s] for crank speed ``w``, by loop closure."""
    sin = fns[1]
    a, c, r = m.crank_length, m.coupler_length, m.rocker_length
    # Loop closure a e^{i th} + c e^{i phi2} - r e^{i phi3} = B, differentiated once.
    s32 = sin(phi3 - phi2)
    w2 = a * w * sin(th - phi3) / (c * s32)
    w3 = a * w * sin(th - phi2) / (r * s32)
    return w2, w3


def _link_terms(m: FourBarMechanism, th, w, al, fns) -> tuple:
    """Every kinematic quantity as separate components (floats or arrays), in the order
    unpacked by :func:`kinematics` and :func:`inverse_dynamics`."""
    cos, sin = fns[0], fns[1]
    a, c, r = m.crank_length, m.coupler_length, m.rocker_length
    bx, by = m.pivot_b
    ct, st, p1x, p1y, p2x, p2y, phi2, phi3 = _joint_positions(m, th, fns)
    w2, w3 = _link_rates(m, th, w, phi2, phi3, fns)
    # The loop closure differentiated twice: c al2 e^{i phi2} - r al3 e^{i phi3} = q, with q
    # below (the terms that do not involve al2, al3 moved right).
    c2, s2, c3, s3 = cos(phi2), sin(phi2), cos(phi3), sin(phi3)
    rx = a * w * w * ct + c * w2 * w2 * c2 - r * w3 * w3 * c3 + a * al * st
    ry = a * w * w * st + c * w2 * w2 * s2 - r * w3 * w3 * s3 - a * al * ct
    qx, qy = ry, -rx
    # Im(q e^{-i phi3}) = qy c3 - qx s3 ; Im(q e^{-i phi2}) = qy c2 - qx s2
    s23 = sin(phi2 - phi3)
    al2 = (qy * c3 - qx * s3) / (c * s23)
    al3 = (qy * c2 - qx * s2) / (r * s23)

    f1, f2, f3 = m.com_fractions
    # Centres of mass and their velocities/accelerations (rigid-body formulas).
    com = (f1 * p1x, f1 * p1y, p1x + f2 * c * c2, p1y + f2 * c * s2, bx + f3 * r * c3,
           by + f3 * r * s3)  # fmt: skip
    v1x, v1y = -a * w * st, a * w * ct
    a1x, a1y = -a * al * st - a * w * w * ct, a * al * ct - a * w * w * st
    vel = (f1 * v1x, f1 * v1y, v1x + f2 * c * (-w2 * s2), v1y + f2 * c * (w2 * c2),
           f3 * r * (-w3 * s3), f3 * r * (w3 * c3))  # fmt: skip
    acc = (
        f1 * a1x,
        f1 * a1y,
        a1x + f2 * c * (-al2 * s2 - w2 * w2 * c2),
        a1y + f2 * c * (al2 * c2 - w2 * w2 * s2),
        f3 * r * (-al3 * s3 - w3 * w3 * c3),
        f3 * r * (al3 * c3 - w3 * w3 * s3),
    )
    return p1x, p1y, p2x, p2y, phi2, w2, al2, phi3, w3, al3, com, vel, acc


def _pairs(values: tuple, scalar: bool) -> np.ndarray:
    """Components ``(x0, y0, x1, y1, ...)`` -> array (..., n, 2)."""
    if scalar:
        return np.array(values).reshape(-1, 2)
    return np.stack([np.stack(values[i : i + 2], -1) for i in range(0, len(values), 2)], -2)


def kinematics(
    mechanism: FourBarMechanism, crank_angle, crank_speed=0.0, crank_acceleration=0.0
) -> Kinematics:
    """Positions, velocities and accelerations of every link from the crank state.

    Arguments broadcast against each other; angles in rad from +x (counter-clockwise positive),
    speed in rad/s, acceleration in rad/s^2. Python floats take a fast path (no numpy
    overhead) through the same formulas; its fields are 0-d numpy scalars and small arrays.
    """
    th, w, al, fns = _crank_inputs(crank_angle, crank_speed, crank_acceleration)
    p1x, p1y, p2x, p2y, phi2, w2, al2, phi3, w3, al3, com, vel, acc = _link_terms(
        mechanism, th, w, al, fns
    )
    scalar = fns is _SCALAR_FNS
    cast = np.float64 if scalar else np.asarray
    p = _pairs((p1x, p1y, p2x, p2y), scalar)
    return Kinematics(
        crank_angle=cast(th),
        crank_speed=cast(w),
        crank_acceleration=cast(al),
        p1=p[..., 0, :],
        p2=p[..., 1, :],
        coupler_angle=cast(phi2),
        coupler_speed=cast(w2),
        coupler_acceleration=cast(al2),
        rocker_angle=cast(phi3),
        rocker_speed=cast(w3),
        rocker_acceleration=cast(al3),
        com_pos=_pairs(com, scalar),
        com_vel=_pairs(vel, scalar),
        com_acc=_pairs(acc, scalar),
    )


def joint_path(mechanism: FourBarMechanism, crank_angle) -> tuple:
    """P1 and P2 [m] and their derivatives with respect to the crank angle [m/rad].

    Returns the components ``(p1x, p1y, p2x, p2y, dp1x, dp1y, dp2x, dp2y)``: floats for a float
    angle (the fast path, for per-frame state estimators), arrays of its shape otherwise.
    """
    th, _, _, fns = _crank_inputs(crank_angle, 0.0, 0.0)
    _, _, p1x, p1y, p2x, p2y, phi2, phi3 = _joint_positions(mechanism, th, fns)
    _, w3 = _link_rates(mechanism, th, 1.0, phi2, phi3, fns)
    r = mechanism.rocker_length
    # P1 turns about A with the crank, P2 about B with the rocker (w3 per unit crank speed).
    return p1x, p1y, p2x, p2y, -p1y, p1x, -r * w3 * fns[1](phi3), r * w3 * fns[0](phi3)


def solve_newton_euler(mechanism: FourBarMechanism, lever_arms, com_acc, angular_acc):
    """Solve the 9 Newton-Euler equations by elimination; floats or arrays.

    Arguments:
        mechanism: masses, inertias and gravity are taken from it.
        lever_arms: a mapping of vectors from each body's centre of mass [m], each a pair
            ``(x, y)`` of floats or arrays:
            ``"crank_a"``, ``"crank_p1"`` (crank), ``"coupler_p1"``, ``"coupler_p2"`` (coupler),
            ``"rocker_p2"``, ``"rocker_b"`` (rocker). Each body uses its own arms, so a simulator
            whose joints have drifted apart by a few micrometres stays self-consistent.
        com_acc: ``((ax1, ay1), (ax2, ay2), (ax3, ay3))`` centre-of-mass accelerations [m/s^2].
        angular_acc: ``(al1, al2, al3)`` angular accelerations [rad/s^2].

    Returns:
        ``(F_A, F_12, F_23, F_B, tau)`` with each force a pair ``(x, y)``.
    """
    m1, m2, m3 = mechanism.masses
    i1, i2, i3 = mechanism.inertias
    gx, gy = mechanism.gravity
    (ax1, ay1), (ax2, ay2), (ax3, ay3) = com_acc
    al1, al2, al3 = angular_acc
    # Net force each body needs beyond gravity: m (a - g).
    n1x, n1y = m1 * (ax1 - gx), m1 * (ay1 - gy)
    n2x, n2y = m2 * (ax2 - gx), m2 * (ay2 - gy)
    n3x, n3y = m3 * (ax3 - gx), m3 * (ay3 - gy)
    ax_, ay_ = lever_arms["crank_a"]
    cpx, cpy = lever_arms["crank_p1"]
    q1x, q1y = lever_arms["coupler_p1"]
    q2x, q2y = lever_arms["coupler_p2"]
    r2x, r2y = lever_arms["rocker_p2"]
    rbx, rby = lever_arms["rocker_b"]

    # Rocker, moments about its own B: (P2 - B) x F_23 = I3 al3 + (c3 - B) x n3.
    u3x, u3y = r2x - rbx, r2y - rby
    mom3 = i3 * al3 + _cross(-rbx, -rby, n3x, n3y)
    # Coupler, moments about its own P1: -(P2 - P1) x F_23 = I2 al2 + (c2 - P1) x n2.
    u2x, u2y = q2x - q1x, q2y - q1y
    mom2 = i2 * al2 + _cross(-q1x, -q1y, n2x, n2y)
    # u3 x F = mom3 and -(u2 x F) = mom2, a 2 x 2 system in F_23.
    det = _cross(u2x, u2y, u3x, u3y)
    f23x = -(mom3 * u2x + mom2 * u3x) / det
    f23y = -(mom3 * u2y + mom2 * u3y) / det
    fbx, fby = n3x - f23x, n3y - f23y
    f12x, f12y = n2x + f23x, n2y + f23y
    fax, fay = n1x + f12x, n1y + f12y
    # Crank moments about its centre: arm_A x F_A + arm_P1 x (-F_12) + tau = I1 al1.
    tau = i1 * al1 - _cross(ax_, ay_, fax, fay) + _cross(cpx, cpy, f12x, f12y)
    return (fax, fay), (f12x, f12y), (f23x, f23y), (fbx, fby), tau


def newton_euler_matrix(mechanism: FourBarMechanism, lever_arms, com_acc, angular_acc):
    """The assembled 9 x 9 system ``M z = b`` for one configuration (floats), for checks.

    ``z = [F_Ax, F_Ay, F_12x, F_12y, F_23x, F_23y, F_Bx, F_By, tau]``.
    """
    m1, m2, m3 = mechanism.masses
    i1, i2, i3 = mechanism.inertias
    gx, gy = mechanism.gravity
    la = {k: np.asarray(v, dtype=float) for k, v in lever_arms.items()}
    acc = np.asarray(com_acc, dtype=float)
    al = np.asarray(angular_acc, dtype=float)
    M = np.zeros((9, 9))
    b = np.zeros(9)

    def moment_row(arm):  # coefficients of r x F in (Fx, Fy)
        return np.array([-arm[1], arm[0]])

    # crank: F_A - F_12 + m1 g = m1 a1 ; arm_A x F_A - arm_P1 x F_12 + tau = I1 al1
    M[0, 0], M[0, 2] = 1, -1
    M[1, 1], M[1, 3] = 1, -1
    M[2, 0:2] = moment_row(la["crank_a"])
    M[2, 2:4] = -moment_row(la["crank_p1"])
    M[2, 8] = 1
    b[0:2] = m1 * (acc[0] - (gx, gy))
    b[2] = i1 * al[0]
    # coupler: F_12 - F_23 + m2 g = m2 a2 ; arm_P1 x F_12 - arm_P2 x F_23 = I2 al2
    M[3, 2], M[3, 4] = 1, -1
    M[4, 3], M[4, 5] = 1, -1
    M[5, 2:4] = moment_row(la["coupler_p1"])
    M[5, 4:6] = -moment_row(la["coupler_p2"])
    b[3:5] = m2 * (acc[1] - (gx, gy))
    b[5] = i2 * al[1]
    # rocker: F_23 + F_B + m3 g = m3 a3 ; arm_P2 x F_23 + arm_B x F_B = I3 al3
    M[6, 4], M[6, 6] = 1, 1
    M[7, 5], M[7, 7] = 1, 1
    M[8, 4:6] = moment_row(la["rocker_p2"])
    M[8, 6:8] = moment_row(la["rocker_b"])
    b[6:8] = m3 * (acc[2] - (gx, gy))
    b[8] = i3 * al[2]
    return M, b


def _lever_arms(mechanism: FourBarMechanism, p1x, p1y, p2x, p2y, com) -> dict:
    """Joint minus centre of mass for each body's joints (floats or arrays); ``com`` as
    ``(x1, y1, x2, y2, x3, y3)``."""
    ax_, ay_ = mechanism.pivot_a
    bx, by = mechanism.pivot_b
    c1x, c1y, c2x, c2y, c3x, c3y = com
    return {
        "crank_a": (ax_ - c1x, ay_ - c1y),
        "crank_p1": (p1x - c1x, p1y - c1y),
        "coupler_p1": (p1x - c2x, p1y - c2y),
        "coupler_p2": (p2x - c2x, p2y - c2y),
        "rocker_p2": (p2x - c3x, p2y - c3y),
        "rocker_b": (bx - c3x, by - c3y),
    }


def lever_arms_from_kinematics(kin: Kinematics, mechanism: FourBarMechanism) -> dict:
    """Lever arms (joint minus centre of mass) of the ideal, closed linkage."""
    c, p1, p2 = kin.com_pos, kin.p1, kin.p2
    com = (c[..., 0, 0], c[..., 0, 1], c[..., 1, 0], c[..., 1, 1], c[..., 2, 0], c[..., 2, 1])
    return _lever_arms(mechanism, p1[..., 0], p1[..., 1], p2[..., 0], p2[..., 1], com)


def _newton_euler_terms(mechanism: FourBarMechanism, crank_angle, crank_speed, crank_acceleration):
    """``(F_A, F_12, F_23, F_B, tau, scalar)`` for a crank state: floats or arrays."""
    th, w, al, fns = _crank_inputs(crank_angle, crank_speed, crank_acceleration)
    p1x, p1y, p2x, p2y, _, _, al2, _, _, al3, com, _, acc = _link_terms(mechanism, th, w, al, fns)
    arms = _lever_arms(mechanism, p1x, p1y, p2x, p2y, com)
    out = solve_newton_euler(
        mechanism, arms, ((acc[0], acc[1]), (acc[2], acc[3]), (acc[4], acc[5])), (al, al2, al3)
    )
    return (*out, fns is _SCALAR_FNS)


def inverse_dynamics(
    mechanism: FourBarMechanism, crank_angle, crank_speed=0.0, crank_acceleration=0.0
) -> InverseDynamics:
    """Ground reactions, inner joint forces and driving torque for a crank state.

    Vectorised: the arguments broadcast, and every output gains a trailing axis of size 4
    (reactions) or 2 (joint forces). Python floats take a fast path (no numpy overhead until
    the outputs are packed), through the same formulas.
    """
    fa, f12, f23, fb, tau, scalar = _newton_euler_terms(
        mechanism, crank_angle, crank_speed, crank_acceleration
    )
    if scalar:
        return InverseDynamics(
            reactions=np.array((fa[0], fa[1], fb[0], fb[1])),
            joint_p1=np.array(f12),
            joint_p2=np.array(f23),
            torque=np.float64(tau),
        )
    return InverseDynamics(
        reactions=np.stack([fa[0], fa[1], fb[0], fb[1]], -1),
        joint_p1=np.stack(f12, -1),
        joint_p2=np.stack(f23, -1),
        torque=np.asarray(tau),
    )


def ground_reactions(
    mechanism: FourBarMechanism, crank_angle, crank_speed=0.0, crank_acceleration=0.0
) -> tuple:
    """``(F_xA, F_yA, F_xB, F_yB)`` [N] as separate components: floats for a float state (the
    lean per-frame path of state estimators, without packing arrays), arrays otherwise.
    Equal to ``inverse_dynamics(...).reactions`` column by column."""
    fa, _, _, fb, _, _ = _newton_euler_terms(
        mechanism, crank_angle, crank_speed, crank_acceleration
    )
    return fa[0], fa[1], fb[0], fb[1]


def mechanical_energy(mechanism: FourBarMechanism, kin: Kinematics) -> np.ndarray:
    """Kinetic plus gravitational potential energy [J] (zero potential at y = 0)."""
    gx, gy = mechanism.gravity
    masses = np.asarray(mechanism.masses)
    inertias = np.asarray(mechanism.inertias)
    v2 = np.sum(kin.com_vel**2, axis=-1)  # (..., 3)
    w = np.stack([kin.crank_speed, kin.coupler_speed, kin.rocker_speed], -1)
    kinetic = 0.5 * np.sum(masses * v2 + inertias * w**2, axis=-1)
    potential = -np.sum(masses * (kin.com_pos[..., 0] * gx + kin.com_pos[..., 1] * gy), axis=-1)
    return kinetic + potential
