"""Physics: the linkage protocol, the four-bar, crank motion laws, closed-form dynamics, pymunk.

* :mod:`~vsensor_env.physics.linkage`: the :class:`Linkage` protocol every mechanism implements,
  and the registry of their type tags (importing this package registers the built-in ones);
* :mod:`~vsensor_env.physics.mechanism`: :class:`FourBarMechanism` (lengths, inertia, checks);
* :mod:`~vsensor_env.physics.motion`: crank-speed laws (constant, multi-sine, steps, chirp, ramps);
* :mod:`~vsensor_env.physics.dynamics`: kinematics and Newton-Euler inverse dynamics;
* :mod:`~vsensor_env.physics.simulation`: the pymunk model stepped one camera frame at a time;
* :mod:`~vsensor_env.physics.slider_crank`: :class:`SliderCrankMechanism`, the second mechanism
  (geometry, closed-form kinematics and inverse dynamics), and
  :mod:`~vsensor_env.physics.slider_crank_simulation` its pymunk model.
"""

from __future__ import annotations

from vsensor_env.physics.dynamics import InverseDynamics, Kinematics, inverse_dynamics, kinematics
from vsensor_env.physics.linkage import (
    Linkage,
    as_linkage,
    linkage_from_dict,
    linkage_types,
    register_linkage,
)
from vsensor_env.physics.mechanism import FourBarMechanism, uniform_bar
from vsensor_env.physics.motion import (
    REV_PER_S,
    CallableLaw,
    Chirp,
    ConstantSpeed,
    MotionLaw,
    MultiSine,
    PiecewiseLinear,
    Steps,
    as_law,
    law_from_dict,
)
from vsensor_env.physics.simulation import FourBarSimulation, FrameState, simulate_law
from vsensor_env.physics.slider_crank import SliderCrankMechanism
from vsensor_env.physics.slider_crank_simulation import SliderCrankSimulation

__all__ = [
    "REV_PER_S",
    "CallableLaw",
    "Chirp",
    "ConstantSpeed",
    "FourBarMechanism",
    "FourBarSimulation",
    "FrameState",
    "InverseDynamics",
    "Kinematics",
    "Linkage",
    "MotionLaw",
    "MultiSine",
    "PiecewiseLinear",
    "SliderCrankMechanism",
    "SliderCrankSimulation",
    "Steps",
    "as_law",
    "as_linkage",
    "inverse_dynamics",
    "kinematics",
    "law_from_dict",
    "linkage_from_dict",
    "linkage_types",
    "register_linkage",
    "simulate_law",
    "uniform_bar",
]
