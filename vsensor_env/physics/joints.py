"""The closed form of any linkage: marker positions, ground reactions, the joint path and the
crank's equation of motion behind one signature. Sensors, the measurement chain, the env and
the analytic backend call these, so they hold no mechanism of their own.

A mechanism may provide each of them as a method of its own (the four-bar and the slider-crank
do: float fast paths for per-frame estimators); where it does not, the answer is derived from
the :class:`~vsensor_env.physics.linkage.Linkage` protocol alone (:meth:`joint_positions`,
:meth:`joint_jacobian`, :meth:`reactions`, :meth:`crank_torque`), so a new mechanism needs no
entry here.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from vsensor_env.physics.dynamics import InverseDynamics
from vsensor_env.physics.linkage import linkage_types

__all__ = [
    "crank_equation",
    "float_functions",
    "forward_dynamics",
    "ground_reactions",
    "inverse_dynamics",
    "joint_path",
    "moving_joints",
]

_SCALARS = (float, int, np.float64)


def _own(mechanism: Any, name: str) -> Any:
    """The mechanism's own method ``name``, or None where the protocol answers."""
    method = getattr(mechanism, name, None)
    if method is None and not callable(getattr(mechanism, "reactions", None)):
        raise ValueError(
            f"mechanism={mechanism!r} must be a linkage ({', '.join(linkage_types())})"
        )
    return method


def moving_joints(mechanism: Any, crank_angle: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(p1, p2)`` [m], each of shape ``S + (2,)``, of the two moving markers P1 and P2 of
    ``mechanism`` at crank angles of shape S (P0 is the origin)."""
    own = _own(mechanism, "moving_joints")
    if own is not None:
        return own(crank_angle)
    points = mechanism.joint_positions(crank_angle)
    return points[..., 1, :], points[..., 2, :]


def inverse_dynamics(mechanism: Any, crank_angle, crank_speed=0.0, crank_acceleration=0.0):
    """Reactions of the mechanism's own length, torque and the pins P1, P2 for a crank state
    (:class:`~vsensor_env.physics.dynamics.InverseDynamics`; the inner joint forces are NaN
    where the mechanism does not give them)."""
    own = _own(mechanism, "inverse_dynamics")
    if own is not None:
        return own(crank_angle, crank_speed, crank_acceleration)
    reactions = np.asarray(mechanism.reactions(crank_angle, crank_speed, crank_acceleration))
    torque = np.asarray(mechanism.crank_torque(crank_angle, crank_speed, crank_acceleration))
    p1, p2 = moving_joints(mechanism, crank_angle)
    p1, p2 = (np.broadcast_to(p, reactions.shape[:-1] + (2,)) for p in (p1, p2))
    inner = np.full(reactions.shape[:-1] + (2,), np.nan)
    return InverseDynamics(reactions, inner, inner.copy(), torque, p1, p2)


def ground_reactions(mechanism: Any, crank_angle, crank_speed=0.0, crank_acceleration=0.0):
    """The mechanism's reactions as separate components (floats for a float state)."""
    own = _own(mechanism, "ground_reactions")
    if own is not None:
        return own(crank_angle, crank_speed, crank_acceleration)
    state = (crank_angle, crank_speed, crank_acceleration)
    r = np.asarray(mechanism.reactions(*state))
    if all(type(v) in _SCALARS for v in state):
        return tuple(float(v) for v in r)
    return tuple(r[..., i] for i in range(r.shape[-1]))


def joint_path(mechanism: Any, crank_angle) -> tuple:
    """``(p1x, p1y, p2x, p2y, dp1x, dp1y, dp2x, dp2y)``: P1 and P2 [m] and their derivatives
    in the crank angle [m/rad] (floats for a float angle)."""
    own = _own(mechanism, "joint_path")
    if own is not None:
        return own(crank_angle)
    p, d = mechanism.joint_positions(crank_angle), mechanism.joint_jacobian(crank_angle)
    parts = tuple(a[..., j, k] for a in (p, d) for j in (1, 2) for k in (0, 1))
    if type(crank_angle) in _SCALARS:
        return tuple(float(v) for v in parts)
    return parts


def float_functions(mechanism: Any) -> tuple:
    """``(path, reactions)``: :func:`joint_path` of a float angle and :func:`ground_reactions`
    of a float state as plain functions of floats, for per-frame estimators (the mechanism's
    closed form's written-out ones where it has them, the same numbers)."""
    own = getattr(getattr(mechanism, "closed_form", None), "float_functions", None)
    if own is not None:
        return own(mechanism)
    return functools.partial(joint_path, mechanism), functools.partial(ground_reactions, mechanism)


def crank_equation(mechanism: Any, crank_angle, crank_speed=0.0):
    """The mechanism's ``(inertia, bias)``: ``tau = inertia * alpha + bias`` (the torque is
    linear in the crank acceleration at a fixed angle and speed)."""
    own = _own(mechanism, "crank_equation")
    if own is not None:
        return own(crank_angle, crank_speed)
    tau0 = np.asarray(mechanism.crank_torque(crank_angle, crank_speed, 0.0))
    tau1 = np.asarray(mechanism.crank_torque(crank_angle, crank_speed, 1.0))
    return tau1 - tau0, tau0


def forward_dynamics(mechanism: Any, crank_angle, crank_speed, torque):
    """The mechanism's ``(alpha, forces)`` for a drive torque [N m]: the crank acceleration
    [rad/s^2] it produces and the :func:`inverse_dynamics` then."""
    own = _own(mechanism, "forward_dynamics")
    if own is not None:
        return own(crank_angle, crank_speed, torque)
    inertia, bias = crank_equation(mechanism, crank_angle, crank_speed)
    tau = np.asarray(torque, dtype=float)
    alpha = (tau - bias) / inertia
    forces = inverse_dynamics(mechanism, crank_angle, crank_speed, alpha)
    return alpha, InverseDynamics(
        forces.reactions, forces.joint_p1, forces.joint_p2, tau, forces.p1, forces.p2
    )
