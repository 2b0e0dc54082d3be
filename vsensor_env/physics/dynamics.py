"""Closed-form kinematics and Newton-Euler inverse dynamics of the four-bar, vectorised over time.

This is the independent reference against which the pymunk simulation is checked, and the core
of the paper's multibody virtual sensor (:mod:`vsensor_env.sensors.multibody`).

Unknowns of the planar Newton-Euler system (9 linear equations, 3 per body):

* ``F_A`` (2): force of the ground on the crank at A,
* ``F_12`` (2): force of the crank on the coupler at P1,
* ``F_23`` (2): force of the coupler on the rocker at P2,
* ``F_B`` (2): force of the ground on the rocker at B,
* ``tau`` (1): driving torque the motor applies to the crank [N m].

:func:`solve_newton_euler` eliminates them in closed form (moments about each body's joint);
:func:`newton_euler_matrix` assembles the full 9 x 9 system for checking. Both work on Python
floats and on numpy arrays of any shape, so the simulation reuses the same code per frame.

The inverse dynamics is linear in the crank acceleration at a fixed angle and speed, so the same
pass also gives the crank's equation of motion (:func:`crank_equation`) and its forward dynamics
(:func:`forward_dynamics`, the acceleration a torque produces), which the analytic backend
(:mod:`vsensor_env.physics.analytic`) integrates. One private function, ``_loop``, solves the
loop closure and its derivatives for all of them; it avoids stacking and angles so that batches
of a thousand linkages cost about 0.2 ms.

One crank state given as Python floats takes a fast path through the same formulas: ``_loop``
uses ``math``'s elementary functions instead of numpy's (chosen from the input type), so one
sample costs microseconds instead of numpy's per-call overhead. :func:`ground_reactions` (the
reactions alone) and :func:`joint_path` (P1, P2 and their derivatives in the crank angle)
return floats for floats; :func:`float_functions` gives both for one mechanism as plain
functions of floats, written out with its constants bound (bit-identical, about half the cost),
for per-frame state estimators (:mod:`vsensor_env.sensors.kalman`).
:func:`ground_reactions_torch` runs the same formulas on torch tensors (differentiable), for
learned sensors whose network estimates the crank state (:mod:`vsensor_env.sensors.structured`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:  # the mechanism imports this module for its closed form
    from vsensor_env.physics.mechanism import FourBarMechanism

__all__ = [
    "InverseDynamics",
    "Kinematics",
    "crank_equation",
    "float_functions",
    "forward_dynamics",
    "ground_reactions",
    "inverse_dynamics",
    "joint_path",
    "kinematics",
    "lever_arms_from_kinematics",
    "mechanical_energy",
    "newton_euler_matrix",
    "solve_newton_euler",
    "speed_scales",
]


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
    driver applies to the crank. ``p1`` and ``p2`` are the joint positions [m] the forces were
    solved at, shape (..., 2) (the same as :func:`kinematics` gives).
    """

    reactions: np.ndarray
    joint_p1: np.ndarray
    joint_p2: np.ndarray
    torque: np.ndarray
    p1: np.ndarray
    p2: np.ndarray


class _Loop(NamedTuple):
    """Flat closed-form solution of the loop at a crank state (arrays, or floats).

    ``(c2, s2)`` and ``(c3, s3)`` are the unit vectors P1->P2 and B->P2; ``acc`` holds the
    centre-of-mass accelerations ``(ax1, ay1, ax2, ay2, ax3, ay3)`` [m/s^2]. Positions and
    velocities have the shape of the crank angle and speed, the accelerations that of their
    broadcast with the crank acceleration.
    """

    ct: np.ndarray
    st: np.ndarray
    p1x: np.ndarray
    p1y: np.ndarray
    p2x: np.ndarray
    p2y: np.ndarray
    c2: np.ndarray
    s2: np.ndarray
    c3: np.ndarray
    s3: np.ndarray
    w2: np.ndarray
    w3: np.ndarray
    al2: np.ndarray
    al3: np.ndarray
    acc: tuple


#: Elementary functions for one crank state given as Python floats (no numpy overhead) and for
#: arrays; ``_loop`` runs the same formulas on either.
_SCALAR_FNS = (math.cos, math.sin, math.sqrt, max)
_ARRAY_FNS = (np.cos, np.sin, np.sqrt, np.maximum)
_SCALAR_TYPES = (float, int, np.float64)


def _loop(m: FourBarMechanism, th, w, al, fns=_ARRAY_FNS) -> _Loop:
    """The one implementation of the closed-form kinematics, without stacking or angles.

    Only the terms with ``al`` take its shape, so an acceleration with a leading axis (e.g.
    ``[0, 1]``, see :func:`crank_equation`) reuses the geometry and velocities of ``th, w``.
    ``fns`` are the elementary functions (:data:`_SCALAR_FNS` for floats).
    """
    cos, sin, sqrt, maximum = fns
    a, c, r = m.crank_length, m.coupler_length, m.rocker_length
    bx, by = m.pivot_b
    ct, st = cos(th), sin(th)
    p1x, p1y = a * ct, a * st
    dx, dy = bx - p1x, by - p1y
    d2 = dx * dx + dy * dy
    dist = sqrt(d2)
    # P2 where the circles of radius c about P1 and r about B meet, on the chosen branch.
    s = (c * c - r * r + d2) / (2.0 * dist)
    h = m.branch * sqrt(maximum(c * c - s * s, 0.0)) / dist
    s = s / dist  # not in place: torch's autograd needs the s of s * s above
    p2x = p1x + s * dx - h * dy
    p2y = p1y + s * dy + h * dx
    c2, s2 = (p2x - p1x) / c, (p2y - p1y) / c  # cos, sin of the coupler angle phi2
    c3, s3 = (p2x - bx) / r, (p2y - by) / r  # cos, sin of the rocker angle phi3

    # Loop closure a e^{i th} + c e^{i phi2} - r e^{i phi3} = B, differentiated once and twice.
    s32 = s3 * c2 - c3 * s2  # sin(phi3 - phi2)
    aw = a * w
    w2 = aw * (st * c3 - ct * s3) / (c * s32)  # a w sin(th - phi3) / (c sin(phi3 - phi2))
    w3 = aw * (st * c2 - ct * s2) / (r * s32)  # a w sin(th - phi2) / (r sin(phi3 - phi2))
    ww, ww2, ww3 = w * w, w2 * w2, w3 * w3
    # i (c al2 e^{i phi2} - r al3 e^{i phi3}) = R = c w2^2 e^{i phi2} - r w3^2 e^{i phi3} - A1,
    # A1 the acceleration of P1; the imaginary parts after e^{-i phi3}, e^{-i phi2} give al2, al3.
    a1x = -a * (al * st + ww * ct)  # acceleration of P1
    a1y = a * (al * ct - ww * st)
    rx = c * ww2 * c2 - r * ww3 * c3 - a1x
    ry = c * ww2 * s2 - r * ww3 * s3 - a1y
    al2 = (rx * c3 + ry * s3) / (c * s32)
    al3 = (rx * c2 + ry * s2) / (r * s32)

    f1, f2, f3 = m.com_fractions
    k2, k3 = f2 * c, f3 * r
    acc = (
        f1 * a1x,
        f1 * a1y,
        a1x - k2 * (al2 * s2 + ww2 * c2),
        a1y + k2 * (al2 * c2 - ww2 * s2),
        -k3 * (al3 * s3 + ww3 * c3),
        k3 * (al3 * c3 - ww3 * s3),
    )
    return _Loop(ct, st, p1x, p1y, p2x, p2y, c2, s2, c3, s3, w2, w3, al2, al3, acc)


def _scalar_state(crank_angle, crank_speed, third, third_name="crank_acceleration"):
    """Three Python floats, checked finite, or None when any argument is not a plain number."""
    types = _SCALAR_TYPES
    if not (type(crank_angle) in types and type(crank_speed) in types and type(third) in types):
        return None
    th, w, x = float(crank_angle), float(crank_speed), float(third)
    if not (math.isfinite(th) and math.isfinite(w) and math.isfinite(x)):
        raise ValueError(f"crank_angle, crank_speed and {third_name} must be finite")
    return th, w, x


def _finite_state(crank_angle, crank_speed, third, third_name="crank_acceleration"):
    th = np.asarray(crank_angle, dtype=float)
    w = np.asarray(crank_speed, dtype=float)
    x = np.asarray(third, dtype=float)
    if not (th.shape == w.shape == x.shape):
        th, w, x = np.broadcast_arrays(th, w, x)
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(w)) and np.all(np.isfinite(x))):
        raise ValueError(f"crank_angle, crank_speed and {third_name} must be finite")
    return th, w, x


def kinematics(
    mechanism: FourBarMechanism, crank_angle, crank_speed=0.0, crank_acceleration=0.0
) -> Kinematics:
    """Positions, velocities and accelerations of every link from the crank state.

    Arguments broadcast against each other; angles in rad from +x (counter-clockwise positive),
    speed in rad/s, acceleration in rad/s^2.
    """
    th, w, al = _finite_state(crank_angle, crank_speed, crank_acceleration)
    m = mechanism
    a, r = m.crank_length, m.rocker_length
    bx, by = m.pivot_b
    lp = _loop(m, th, w, al)
    ct, st, c2, s2, c3, s3 = lp.ct, lp.st, lp.c2, lp.s2, lp.c3, lp.s3
    f1, f2, f3 = m.com_fractions
    k2 = f2 * m.coupler_length
    # Centres of mass and their velocities (rigid-body formulas).
    com_pos = np.stack(
        [
            np.stack([f1 * lp.p1x, f1 * lp.p1y], -1),
            np.stack([lp.p1x + k2 * c2, lp.p1y + k2 * s2], -1),
            np.stack([bx + f3 * r * c3, by + f3 * r * s3], -1),
        ],
        -2,
    )
    v1x, v1y = -a * w * st, a * w * ct
    com_vel = np.stack(
        [
            np.stack([f1 * v1x, f1 * v1y], -1),
            np.stack([v1x - k2 * lp.w2 * s2, v1y + k2 * lp.w2 * c2], -1),
            np.stack([-f3 * r * lp.w3 * s3, f3 * r * lp.w3 * c3], -1),
        ],
        -2,
    )
    acc = lp.acc
    com_acc = np.stack([np.stack(acc[0:2], -1), np.stack(acc[2:4], -1), np.stack(acc[4:6], -1)], -2)
    return Kinematics(
        crank_angle=th,
        crank_speed=w,
        crank_acceleration=al,
        p1=np.stack([lp.p1x, lp.p1y], -1),
        p2=np.stack([lp.p2x, lp.p2y], -1),
        coupler_angle=np.arctan2(s2, c2),
        coupler_speed=lp.w2,
        coupler_acceleration=lp.al2,
        rocker_angle=np.arctan2(s3, c3),
        rocker_speed=lp.w3,
        rocker_acceleration=lp.al3,
        com_pos=com_pos,
        com_vel=com_vel,
        com_acc=com_acc,
    )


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


def lever_arms_from_kinematics(kin: Kinematics, mechanism: FourBarMechanism) -> dict:
    """Lever arms (joint minus centre of mass) of the ideal, closed linkage."""
    ax_, ay_ = mechanism.pivot_a
    bx, by = mechanism.pivot_b
    c = kin.com_pos
    p1, p2 = kin.p1, kin.p2
    return {
        "crank_a": (ax_ - c[..., 0, 0], ay_ - c[..., 0, 1]),
        "crank_p1": (p1[..., 0] - c[..., 0, 0], p1[..., 1] - c[..., 0, 1]),
        "coupler_p1": (p1[..., 0] - c[..., 1, 0], p1[..., 1] - c[..., 1, 1]),
        "coupler_p2": (p2[..., 0] - c[..., 1, 0], p2[..., 1] - c[..., 1, 1]),
        "rocker_p2": (p2[..., 0] - c[..., 2, 0], p2[..., 1] - c[..., 2, 1]),
        "rocker_b": (bx - c[..., 2, 0], by - c[..., 2, 1]),
    }


def _ideal_arms(m: FourBarMechanism, lp: _Loop) -> dict:
    """Lever arms (joint minus centre of mass) of the closed linkage, from the unit vectors."""
    a, c, r = m.crank_length, m.coupler_length, m.rocker_length
    f1, f2, f3 = m.com_fractions
    ka, k1 = f1 * a, (1.0 - f1) * a
    q1, q2 = f2 * c, (1.0 - f2) * c
    r2, rb = (1.0 - f3) * r, f3 * r
    ct, st, c2, s2, c3, s3 = lp.ct, lp.st, lp.c2, lp.s2, lp.c3, lp.s3
    return {
        "crank_a": (-ka * ct, -ka * st),
        "crank_p1": (k1 * ct, k1 * st),
        "coupler_p1": (-q1 * c2, -q1 * s2),
        "coupler_p2": (q2 * c2, q2 * s2),
        "rocker_p2": (r2 * c3, r2 * s3),
        "rocker_b": (-rb * c3, -rb * s3),
    }


def _forces(m: FourBarMechanism, lp: _Loop, al):
    acc = lp.acc
    return solve_newton_euler(
        m, _ideal_arms(m, lp), (acc[0:2], acc[2:4], acc[4:6]), (al, lp.al2, lp.al3)
    )


def inverse_dynamics(
    mechanism: FourBarMechanism, crank_angle, crank_speed=0.0, crank_acceleration=0.0
) -> InverseDynamics:
    """Ground reactions, inner joint forces and driving torque for a crank state.

    Vectorised: the arguments broadcast, and every output gains a trailing axis of size 4
    (reactions) or 2 (joint forces, joint positions).
    """
    scalar = _scalar_state(crank_angle, crank_speed, crank_acceleration)
    if scalar is not None:  # one sample: floats all the way, arrays only for the outputs
        th, w, al = scalar
        lp = _loop(mechanism, th, w, al, _SCALAR_FNS)
        fa, f12, f23, fb, tau = _forces(mechanism, lp, al)
        return InverseDynamics(
            reactions=np.array((fa[0], fa[1], fb[0], fb[1])),
            joint_p1=np.array(f12),
            joint_p2=np.array(f23),
            torque=np.float64(tau),
            p1=np.array((lp.p1x, lp.p1y)),
            p2=np.array((lp.p2x, lp.p2y)),
        )
    th, w, al = _finite_state(crank_angle, crank_speed, crank_acceleration)
    lp = _loop(mechanism, th, w, al)
    fa, f12, f23, fb, tau = _forces(mechanism, lp, al)
    return InverseDynamics(
        reactions=np.stack([fa[0], fa[1], fb[0], fb[1]], -1),
        joint_p1=np.stack(f12, -1),
        joint_p2=np.stack(f23, -1),
        torque=np.asarray(tau),
        p1=np.stack([lp.p1x, lp.p1y], -1),
        p2=np.stack([lp.p2x, lp.p2y], -1),
    )


def ground_reactions(
    mechanism: FourBarMechanism, crank_angle, crank_speed=0.0, crank_acceleration=0.0
) -> tuple:
    """``(F_xA, F_yA, F_xB, F_yB)`` [N] as separate components: floats for a float state (the
    lean per-frame path of state estimators, without packing arrays), arrays otherwise.
    Equal to ``inverse_dynamics(...).reactions`` column by column."""
    scalar = _scalar_state(crank_angle, crank_speed, crank_acceleration)
    if scalar is not None:
        th, w, al = scalar
        lp = _loop(mechanism, th, w, al, _SCALAR_FNS)
    else:
        th, w, al = _finite_state(crank_angle, crank_speed, crank_acceleration)
        lp = _loop(mechanism, th, w, al)
    fa, _, _, fb, _ = _forces(mechanism, lp, al)
    return fa[0], fa[1], fb[0], fb[1]


def _torch_fns() -> tuple:
    import torch

    return (torch.cos, torch.sin, torch.sqrt, lambda a, b: torch.clamp(a, min=b))


def ground_reactions_torch(mechanism: FourBarMechanism, crank_angle, crank_speed,
                           crank_acceleration):  # fmt: skip
    """``[F_xA, F_yA, F_xB, F_yB]`` [N], shape (..., 4), for torch tensors of the crank state.

    The same closed form as :func:`inverse_dynamics` (``_loop`` and the Newton-Euler
    elimination run on torch tensors instead of numpy arrays), so it is differentiable in the
    state: learned sensors train through it. Use float64 tensors to match numpy to rounding.
    """
    import torch

    lp = _loop(mechanism, crank_angle, crank_speed, crank_acceleration, _torch_fns())
    fa, _, _, fb, _ = _forces(mechanism, lp, crank_acceleration)
    return torch.stack((fa[0], fa[1], fb[0], fb[1]), -1)


def joint_path(mechanism: FourBarMechanism, crank_angle) -> tuple:
    """P1 and P2 [m] and their derivatives with respect to the crank angle [m/rad].

    Returns the components ``(p1x, p1y, p2x, p2y, dp1x, dp1y, dp2x, dp2y)``: floats for a float
    angle (the fast path, for per-frame state estimators), arrays of its shape otherwise.
    """
    scalar = _scalar_state(crank_angle, 1.0, 0.0)
    if scalar is not None:
        lp = _loop(mechanism, scalar[0], 1.0, 0.0, _SCALAR_FNS)
    else:
        th, w, al = _finite_state(crank_angle, 1.0, 0.0)
        lp = _loop(mechanism, th, w, al)
    r = mechanism.rocker_length
    # P1 turns about A with the crank, P2 about B with the rocker (w3 per unit crank speed).
    return (lp.p1x, lp.p1y, lp.p2x, lp.p2y, -lp.p1y, lp.p1x, -r * lp.w3 * lp.s3,
            r * lp.w3 * lp.c3)  # fmt: skip


def float_functions(mechanism: FourBarMechanism) -> tuple:
    """``(path, reactions)``: :func:`joint_path` and :func:`ground_reactions` of one float crank
    state as two plain functions of floats, for the per-frame path of state estimators.

    ``path(theta)`` and ``reactions(theta, omega, alpha)`` run ``_loop``'s and
    :func:`solve_newton_euler`'s formulas written out for floats with the mechanism's constants
    bound once, and only the terms their outputs need (the path skips the accelerations, the
    reactions the torque). Each operation is the one ``_loop`` and the elimination do, in their
    order, so the results are the same to the bit (tests/test_dynamics.py checks); a non-finite
    state raises the same error.
    """
    cos, sin, sqrt, isfinite = math.cos, math.sin, math.sqrt, math.isfinite
    a, c, r = mechanism.crank_length, mechanism.coupler_length, mechanism.rocker_length
    bx, by = mechanism.pivot_b
    branch = mechanism.branch
    cc_rr, cc = c * c - r * r, c * c
    f1, f2, f3 = mechanism.com_fractions
    k2, k3 = f2 * c, f3 * r
    m1, m2, m3 = mechanism.masses
    _, i2, i3 = mechanism.inertias
    gx, gy = mechanism.gravity
    q1, q2 = f2 * c, (1.0 - f2) * c  # the coupler's arms (_ideal_arms)
    r2, rb = (1.0 - f3) * r, f3 * r  # the rocker's

    def path(theta: float) -> tuple:
        if not isfinite(theta):
            raise ValueError("crank_angle, crank_speed and crank_acceleration must be finite")
        ct, st = cos(theta), sin(theta)
        p1x, p1y = a * ct, a * st
        dx, dy = bx - p1x, by - p1y
        d2 = dx * dx + dy * dy
        dist = sqrt(d2)
        s = (cc_rr + d2) / (2.0 * dist)
        v = cc - s * s
        h = branch * sqrt(0.0 if 0.0 > v else v) / dist
        s = s / dist
        p2x = p1x + s * dx - h * dy
        p2y = p1y + s * dy + h * dx
        c2, s2 = (p2x - p1x) / c, (p2y - p1y) / c
        c3, s3 = (p2x - bx) / r, (p2y - by) / r
        w3 = a * (st * c2 - ct * s2) / (r * (s3 * c2 - c3 * s2))  # per unit crank speed
        return p1x, p1y, p2x, p2y, -p1y, p1x, -r * w3 * s3, r * w3 * c3

    def reactions(theta: float, omega: float, alpha: float) -> tuple:
        if not (isfinite(theta) and isfinite(omega) and isfinite(alpha)):
            raise ValueError("crank_angle, crank_speed and crank_acceleration must be finite")
        # path's position solution, repeated on purpose: a shared helper (a call and a 10-tuple)
        # costs 70-150 ns a call, about 0.2 us of each kalman frame.
        ct, st = cos(theta), sin(theta)
        p1x, p1y = a * ct, a * st
        dx, dy = bx - p1x, by - p1y
        d2 = dx * dx + dy * dy
        dist = sqrt(d2)
        s = (cc_rr + d2) / (2.0 * dist)
        v = cc - s * s
        h = branch * sqrt(0.0 if 0.0 > v else v) / dist
        s = s / dist
        p2x = p1x + s * dx - h * dy
        p2y = p1y + s * dy + h * dx
        c2, s2 = (p2x - p1x) / c, (p2y - p1y) / c
        c3, s3 = (p2x - bx) / r, (p2y - by) / r
        s32 = s3 * c2 - c3 * s2
        aw = a * omega
        w2 = aw * (st * c3 - ct * s3) / (c * s32)
        w3 = aw * (st * c2 - ct * s2) / (r * s32)
        ww, ww2, ww3 = omega * omega, w2 * w2, w3 * w3
        a1x = -a * (alpha * st + ww * ct)
        a1y = a * (alpha * ct - ww * st)
        rx = c * ww2 * c2 - r * ww3 * c3 - a1x
        ry = c * ww2 * s2 - r * ww3 * s3 - a1y
        al2 = (rx * c3 + ry * s3) / (c * s32)
        al3 = (rx * c2 + ry * s2) / (r * s32)
        # solve_newton_euler on these accelerations and _ideal_arms' arms (negating a product
        # is exact, so -(-x * y) is written x * y).
        n1x, n1y = m1 * (f1 * a1x - gx), m1 * (f1 * a1y - gy)
        n2x = m2 * (a1x - k2 * (al2 * s2 + ww2 * c2) - gx)
        n2y = m2 * (a1y + k2 * (al2 * c2 - ww2 * s2) - gy)
        n3x = m3 * (-k3 * (al3 * s3 + ww3 * c3) - gx)
        n3y = m3 * (k3 * (al3 * c3 - ww3 * s3) - gy)
        q1x, q1y, rbx, rby = q1 * c2, q1 * s2, rb * c3, rb * s3  # minus the arms
        u3x, u3y = r2 * c3 + rbx, r2 * s3 + rby
        mom3 = i3 * al3 + (rbx * n3y - rby * n3x)
        u2x, u2y = q2 * c2 + q1x, q2 * s2 + q1y
        mom2 = i2 * al2 + (q1x * n2y - q1y * n2x)
        det = u2x * u3y - u2y * u3x
        f23x = -(mom3 * u2x + mom2 * u3x) / det
        f23y = -(mom3 * u2y + mom2 * u3y) / det
        return n1x + (n2x + f23x), n1y + (n2y + f23y), n3x - f23x, n3y - f23y

    return path, reactions


def _unit_pass(m: FourBarMechanism, th: np.ndarray, w: np.ndarray):
    """Forces at crank accelerations 0 and 1 (leading axis of 2), geometry solved once."""
    unit = np.array([0.0, 1.0]).reshape((2,) + (1,) * th.ndim)
    lp = _loop(m, th, w, unit)
    return lp, _forces(m, lp, unit)


def crank_equation(mechanism: FourBarMechanism, crank_angle, crank_speed=0.0):
    """The crank's equation of motion ``tau = inertia * alpha + bias`` at a crank state.

    The inverse dynamics is linear in the crank acceleration ``alpha`` at a fixed angle and
    speed, so ``bias`` [N m] is its torque at ``alpha = 0`` (``C(theta) w^2 + G(theta)``, the
    speed and gravity terms) and ``inertia`` [kg m^2] the torque per unit acceleration (the
    reduced inertia ``M(theta)``). Both take the broadcast shape of the arguments.
    """
    th, w, _ = _finite_state(crank_angle, crank_speed, 0.0)
    tau = _unit_pass(mechanism, th, w)[1][4]
    return tau[1] - tau[0], tau[0]


def forward_dynamics(
    mechanism: FourBarMechanism, crank_angle, crank_speed, torque
) -> tuple[np.ndarray, InverseDynamics]:
    """Crank acceleration [rad/s^2] that a driving torque [N m] produces, and the forces then.

    Solves ``tau = M(theta) alpha + C(theta) w^2 + G(theta)`` (see :func:`crank_equation`) and
    returns ``(alpha, forces)`` where ``forces`` equals ``inverse_dynamics(mechanism,
    crank_angle, crank_speed, alpha)`` up to rounding (one geometry pass: every force is linear
    in ``alpha``) and ``forces.torque`` is ``torque``. Arguments broadcast.
    """
    th, w, tau = _finite_state(crank_angle, crank_speed, torque, "torque")
    lp, (fa, f12, f23, fb, t) = _unit_pass(mechanism, th, w)
    alpha = (tau - t[0]) / (t[1] - t[0])

    def at(pair):
        return pair[0] + alpha * (pair[1] - pair[0])

    return alpha, InverseDynamics(
        reactions=np.stack([at(fa[0]), at(fa[1]), at(fb[0]), at(fb[1])], -1),
        joint_p1=np.stack([at(f12[0]), at(f12[1])], -1),
        joint_p2=np.stack([at(f23[0]), at(f23[1])], -1),
        torque=tau,
        p1=np.stack([lp.p1x, lp.p1y], -1),
        p2=np.stack([lp.p2x, lp.p2y], -1),
    )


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


@lru_cache(maxsize=64)
def speed_scales(mechanism: FourBarMechanism) -> tuple[float, float, float]:
    """``(link ratio, least reduced inertia [kg m^2], largest static torque [N m])`` over a
    crank revolution: the faster of coupler and rocker turns ``ratio`` times as fast as the
    crank (at least 1), and the crank equation ``tau = M alpha + G`` at rest bounds the
    torque's effect (what :meth:`vsensor_env.physics.simulation.FrameSimulation.check_speed`
    and ``check_torque`` use)."""
    th = np.linspace(0.0, 2.0 * np.pi, 721)
    kin = kinematics(mechanism, th, np.ones_like(th), np.zeros_like(th))
    ratio = max(1.0, float(np.abs(kin.coupler_speed).max()), float(np.abs(kin.rocker_speed).max()))
    inertia, bias = crank_equation(mechanism, th, 0.0)
    return ratio, float(np.min(inertia)), float(np.max(np.abs(bias)))
