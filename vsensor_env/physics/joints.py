"""The closed form of any linkage by its type: marker positions, ground reactions and the joint
path, where the four-bar's functions (:mod:`vsensor_env.physics.dynamics`) and the slider-crank's
(:mod:`vsensor_env.physics.slider_crank`) meet behind one signature. Sensors, the measurement
chain and the env call these, so they hold no mechanism of their own. The linkage protocol's
methods answer the same questions on arrays; these add what per-frame estimators and the
analytic backend need beyond it (float fast paths, the joint path with its derivatives, the
crank's equation of motion and forward dynamics)."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import numpy as np

from vsensor_env.physics import dynamics, slider_crank
from vsensor_env.physics.mechanism import FourBarMechanism

__all__ = [
    "crank_equation",
    "forward_dynamics",
    "ground_reactions",
    "inverse_dynamics",
    "joint_path",
    "moving_joints",
]


def _closed_form(mechanism: Any) -> ModuleType:
    if isinstance(mechanism, FourBarMechanism):
        return dynamics
    if isinstance(mechanism, slider_crank.SliderCrankMechanism):
        return slider_crank
    raise ValueError(f"mechanism={mechanism!r} must be a four-bar or a slider-crank")


def moving_joints(mechanism: Any, crank_angle: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(p1, p2)`` [m], each of shape ``S + (2,)``, of the two moving markers P1 and P2 of
    ``mechanism`` at crank angles of shape S (P0 is the origin)."""
    if isinstance(mechanism, FourBarMechanism):
        kin = dynamics.kinematics(mechanism, crank_angle)
        return np.asarray(kin.p1), np.asarray(kin.p2)
    points = mechanism.joint_positions(crank_angle)
    return points[..., 1, :], points[..., 2, :]


def inverse_dynamics(mechanism: Any, crank_angle, crank_speed=0.0, crank_acceleration=0.0):
    """The mechanism's closed-form ``inverse_dynamics`` (reactions of its own length)."""
    return _closed_form(mechanism).inverse_dynamics(
        mechanism, crank_angle, crank_speed, crank_acceleration
    )


def ground_reactions(mechanism: Any, crank_angle, crank_speed=0.0, crank_acceleration=0.0):
    """The mechanism's reactions as separate components (floats for a float state where the
    mechanism has that fast path)."""
    return _closed_form(mechanism).ground_reactions(
        mechanism, crank_angle, crank_speed, crank_acceleration
    )


def joint_path(mechanism: Any, crank_angle) -> tuple:
    """``(p1x, p1y, p2x, p2y, dp1x, dp1y, dp2x, dp2y)`` of the mechanism."""
    return _closed_form(mechanism).joint_path(mechanism, crank_angle)


def crank_equation(mechanism: Any, crank_angle, crank_speed=0.0):
    """The mechanism's ``(inertia, bias)``: ``tau = inertia * alpha + bias``."""
    return _closed_form(mechanism).crank_equation(mechanism, crank_angle, crank_speed)


def forward_dynamics(mechanism: Any, crank_angle, crank_speed, torque):
    """The mechanism's ``(alpha, forces)`` for a drive torque."""
    return _closed_form(mechanism).forward_dynamics(mechanism, crank_angle, crank_speed, torque)
