"""Marker positions of any linkage for crank angles: the one place the four-bar's kinematics and
the linkage protocol's :meth:`~vsensor_env.physics.linkage.Linkage.joint_positions` meet, until
the four-bar implements the protocol itself (issue 23, part 1)."""

from __future__ import annotations

from typing import Any

import numpy as np

from vsensor_env.physics.dynamics import kinematics
from vsensor_env.physics.mechanism import FourBarMechanism

__all__ = ["moving_joints"]


def moving_joints(mechanism: Any, crank_angle: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(p1, p2)`` [m], each of shape ``S + (2,)``, of the two moving markers P1 and P2 of
    ``mechanism`` at crank angles of shape S (P0 is the origin)."""
    if isinstance(mechanism, FourBarMechanism):
        kin = kinematics(mechanism, crank_angle)
        return np.asarray(kin.p1), np.asarray(kin.p2)
    points = mechanism.joint_positions(crank_angle)
    return points[..., 1, :], points[..., 2, :]
