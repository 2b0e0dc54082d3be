"""Linkages shared by the tests."""

from __future__ import annotations

from vsensor_env.physics.mechanism import FourBarMechanism

#: Another branch, off-centre masses and a tilted gravity: a linkage that exercises every term
#: of the kinematics and the dynamics that the default one leaves at a special value.
OTHER_MECHANISM = FourBarMechanism(
    crank_length=0.07,
    coupler_length=0.32,
    rocker_length=0.22,
    masses=(0.3, 0.9, 0.6),
    inertias=(2e-4, 8e-3, 4e-3),
    com_fractions=(0.3, 0.6, 0.45),
    gravity=(1.5, -9.7),
    branch=-1,
)
