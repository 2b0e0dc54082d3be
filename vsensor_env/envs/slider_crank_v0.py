"""``SliderCrankVision-v0``: a slider-crank (a press, a compressor) watched by a camera, with its
true ground reactions.

The env is ``FourBarVision-v0``'s (:class:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv`: the
same arguments, observation, camera models, uncertainty wrappers and data flow) on the
linkage protocol, with a :class:`~vsensor_env.physics.slider_crank.SliderCrankMechanism` as
its default mechanism.
"""

from __future__ import annotations

from typing import Any

from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
from vsensor_env.envs.vector import FourBarVisionVectorEnv
from vsensor_env.physics.slider_crank import SliderCrankMechanism

__all__ = ["SliderCrankVisionEnv", "make_slider_crank_vector_env"]


class SliderCrankVisionEnv(FourBarVisionEnv):
    r"""A crank-driven slider-crank seen by a camera; the task is to know its ground forces.

    ## Description
    A pymunk model of a planar slider-crank (:class:`~vsensor_env.physics.slider_crank.
    SliderCrankMechanism`: crank A-P1, connecting rod P1-P2, slider on a straight guide with an
    offset) whose crank is driven by a speed command or a motor torque, watched by the camera
    of ``FourBarVision-v0``. Markers at the crank pivot P0, the crank pin P1 and the piston pin
    P2 are tracked, calibrated to millimetres with the crank length and expressed relative to
    P0. ``info["reactions"]`` holds the true ground reactions.

    ## Action Space
    ``Box(-1, 1, (1,), float32)``: a crank-speed command or a motor torque, as
    ``FourBarVision-v0``.

    ## Observation Space
    As ``FourBarVision-v0``: ``obs_mode="points"`` gives ``[x1, y1, x2, y2]`` mm, the measured
    crank pin and piston pin relative to the crank pivot.

    ## Rewards
    Speed tracking, as ``FourBarVision-v0`` (the reaction penalty sums the squares of this
    mechanism's three reactions).

    ## Starting State
    The crank angle is uniform in [0, 2 pi) (seeded), the crank speed ``initial_crank_speed``.

    ## Episode End
    Never terminates; ``gym.make`` truncates after 1800 frames (30 s at 60 fps).

    ## Arguments
    Those of :class:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv`; ``mechanism`` is a
    ``SliderCrankMechanism`` (or any registered linkage, or its ``to_dict()``) and defaults to
    ``SliderCrankMechanism()``. ``physics="analytic"`` is the closed form (within 0.0012 % RMS
    of pymunk's reactions on the step law), the backend of the native vector env
    (``gym.make_vec("SliderCrankVision-v0", num_envs=N)``) and of the SB3 adapter.

    ## Info
    As ``FourBarVision-v0``, with ``reactions`` (3,) ``[F_xA, F_yA, F_N]`` N: the crank
    pivot's force on the crank and the guide's normal force on the slider, along the guide
    normal ``n`` (+y for a horizontal guide); ``reaction_names`` names them.

    ## Version History
    * v0: initial version.
    """

    @staticmethod
    def _default_mechanism() -> SliderCrankMechanism:
        return SliderCrankMechanism()


def make_slider_crank_vector_env(num_envs: int = 1, **kwargs: Any) -> FourBarVisionVectorEnv:
    """Vector entry point of ``SliderCrankVision-v0``: the native vector env
    (:class:`~vsensor_env.envs.vector.FourBarVisionVectorEnv`, the analytic backend) on a
    slider-crank (``SliderCrankMechanism()`` unless a ``mechanism`` or ``machine`` is given)."""
    if "mechanism" not in kwargs and kwargs.get("machine") is None:
        kwargs["mechanism"] = SliderCrankMechanism()
    return FourBarVisionVectorEnv(num_envs, **kwargs)
