"""The registered Gymnasium environments (one module per id and version) and their wrappers.

* ``FourBarVision-v0``: :class:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv`;
* ``FourBarVisionPaper-v0``: :func:`~vsensor_env.envs.paper_v0.make_uncertain_env`;
* ``FourBarVisionSpeedTracking-v0``:
  :func:`~vsensor_env.envs.speed_tracking_v0.make_speed_tracking_env` (import it from that
  module: it puts a virtual force sensor in the loop, so it sits above the sensors, which sit
  above the datasets these envs generate; this package does not import it);
* :mod:`~vsensor_env.envs.wrappers`: the uncertainty wrappers and the motion-law follower;
* :mod:`~vsensor_env.envs.vector`: the native vector env of both ids (``gym.make_vec``), and
  :mod:`~vsensor_env.envs.sb3` its stable-baselines3 ``VecEnv`` adapter.
"""

from __future__ import annotations

from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
from vsensor_env.envs.paper_v0 import make_uncertain_env
from vsensor_env.envs.vector import FourBarVisionVectorEnv
from vsensor_env.envs.wrappers import (
    CameraPoseUncertainty,
    CentroidNoise,
    CrankLengthError,
    MeasurementUncertainty,
    MotionLawFollower,
)

__all__ = [
    "CameraPoseUncertainty",
    "CentroidNoise",
    "CrankLengthError",
    "FourBarVisionEnv",
    "FourBarVisionVectorEnv",
    "MeasurementUncertainty",
    "MotionLawFollower",
    "make_uncertain_env",
]
