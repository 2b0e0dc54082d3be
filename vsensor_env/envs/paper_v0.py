"""``FourBarVisionPaper-v0``: ``FourBarVision-v0`` with the paper's thirteen uncertainty sources.

``gym.make("FourBarVisionPaper-v0")`` wraps the env in
:class:`~vsensor_env.envs.wrappers.MeasurementUncertainty` with Table 3;
``uncertainty="paper_test"`` uses Table 5, and ``uncertainty={...}`` passes keyword arguments to
:class:`~vsensor_env.envs.wrappers.MeasurementUncertainty`. See :func:`make_uncertain_env`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym

from vsensor_env.envs.wrappers import MeasurementUncertainty

__all__ = ["PRESETS", "make_uncertain_env"]

#: Named configurations accepted by :func:`make_uncertain_env`.
PRESETS = ("paper", "paper_test", "none")


def make_uncertain_env(
    uncertainty: str | Mapping[str, Any] | None = "paper", **env_kwargs: Any
) -> gym.Env:
    """Entry point of ``FourBarVisionPaper-v0``: a ``FourBarVisionEnv`` with uncertainty.

    Arguments:
        uncertainty: ``"paper"`` (Table 3, default), ``"paper_test"`` (Table 5 fixed camera and
            dL, 2 px centroid noise), ``None``/``"none"`` (no wrapper), or a mapping of
            :class:`MeasurementUncertainty` keyword arguments (missing ones keep Table 3).
        env_kwargs: passed to :class:`~vsensor_env.env.FourBarVisionEnv`.

    ``gym.make`` adds its usual wrappers (checker, order enforcing, time limit) outside.
    """
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv

    env = FourBarVisionEnv(**env_kwargs)
    if uncertainty is None or uncertainty == "none":
        return env
    if uncertainty == "paper":
        return MeasurementUncertainty(env)
    if uncertainty == "paper_test":
        return MeasurementUncertainty.paper_test(env)
    if isinstance(uncertainty, Mapping):
        return MeasurementUncertainty(env, **dict(uncertainty))
    raise ValueError(
        f"uncertainty={uncertainty!r} must be one of {PRESETS}, None, or a dict of "
        "MeasurementUncertainty arguments"
    )
