"""FourBarVision: a Gymnasium environment and tools for vision-based virtual force sensors.

Importing the package registers ``FourBarVision-v0`` with Gymnasium.
"""

from __future__ import annotations

__version__ = "0.1.0"

from vsensor_env.mechanism import FourBarMechanism  # noqa: E402

__all__ = ["FourBarMechanism", "__version__"]


def _register() -> None:
    from gymnasium.envs.registration import register, registry

    if "FourBarVision-v0" not in registry:
        register(
            id="FourBarVision-v0",
            entry_point="vsensor_env.env:FourBarVisionEnv",
            max_episode_steps=1800,
        )
    # The paper's randomised measurement (Table 3) in one id; see vsensor_env.wrappers.
    if "FourBarVisionPaper-v0" not in registry:
        register(
            id="FourBarVisionPaper-v0",
            entry_point="vsensor_env.wrappers:make_uncertain_env",
            max_episode_steps=1800,
        )


_register()
