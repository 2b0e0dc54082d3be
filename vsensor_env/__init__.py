"""FourBarVision: a Gymnasium environment and tools for vision-based virtual force sensors.

Importing the package registers with Gymnasium:

* ``FourBarVision-v0``: the standard camera of the paper's Table 1, no measurement uncertainty;
* ``FourBarVisionPaper-v0``: the same with the paper's thirteen uncertainty sources (Table 3);
* ``FourBarVisionSpeedTracking-v0``: a torque-control RL task
  (:mod:`vsensor_env.envs.speed_tracking_v0`);
* ``SliderCrankVision-v0``: the same camera on a slider-crank
  (:mod:`vsensor_env.envs.slider_crank_v0`).
"""

from __future__ import annotations

__version__ = "0.1.0"

from vsensor_env.physics.mechanism import FourBarMechanism  # noqa: E402

__all__ = ["FourBarMechanism", "__version__"]


def _register() -> None:
    from gymnasium.envs.registration import register, registry

    if "FourBarVision-v0" not in registry:
        register(
            id="FourBarVision-v0",
            entry_point="vsensor_env.envs.fourbar_v0:FourBarVisionEnv",
            vector_entry_point="vsensor_env.envs.vector_entry:vector_env",
            max_episode_steps=1800,
        )
    # The paper's randomised measurement (Table 3) in one id; see vsensor_env.envs.paper_v0.
    if "FourBarVisionPaper-v0" not in registry:
        register(
            id="FourBarVisionPaper-v0",
            entry_point="vsensor_env.envs.paper_v0:make_uncertain_env",
            vector_entry_point="vsensor_env.envs.vector_entry:paper_vector_env",
            max_episode_steps=1800,
        )
    if "SliderCrankVision-v0" not in registry:
        register(
            id="SliderCrankVision-v0",
            entry_point="vsensor_env.envs.slider_crank_v0:SliderCrankVisionEnv",
            vector_entry_point="vsensor_env.envs.slider_crank_v0:make_slider_crank_vector_env",
            max_episode_steps=1800,
        )
    # Reinforcement-learning task (torque control, speed tracking): 5 s episodes at 60 fps,
    # gym.make's max_episode_steps is the one time limit. See vsensor_env.envs.speed_tracking_v0.
    if "FourBarVisionSpeedTracking-v0" not in registry:
        register(
            id="FourBarVisionSpeedTracking-v0",
            entry_point="vsensor_env.envs.speed_tracking_v0:make_registered_env",
            max_episode_steps=300,
        )


_register()

# Old module paths (vsensor_env.motion, vsensor_env.wrappers, ...) keep working, with a warning.
from vsensor_env import _compat  # noqa: E402

_compat.install()
