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

from vsensor_env.envs.fourbar_v0 import renders_like_the_env
from vsensor_env.envs.wrappers import MeasurementUncertainty
from vsensor_env.uncertainty.tables import paper_test_kwargs

__all__ = ["PRESETS", "make_uncertain_env", "uncertainty_kwargs"]

#: Named configurations accepted by :func:`make_uncertain_env`.
PRESETS = ("paper", "paper_test", "none")


@renders_like_the_env
def make_uncertain_env(
    *, uncertainty: str | Mapping[str, Any] | None = "paper", **env_kwargs: Any
) -> gym.Env:
    """Entry point of ``FourBarVisionPaper-v0``: a ``FourBarVisionEnv`` with uncertainty.

    Arguments:
        uncertainty: ``"paper"`` (Table 3, default), ``"paper_test"`` (Table 5 fixed camera and
            dL, 2 px centroid noise), ``None``/``"none"`` (no wrapper), or a mapping of
            :class:`MeasurementUncertainty` keyword arguments (missing ones keep Table 3).
        env_kwargs: passed to :class:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv`.

    ``gym.make`` adds its usual wrappers (checker, order enforcing, time limit) outside.
    """
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv

    kwargs = uncertainty_kwargs(uncertainty)
    env = FourBarVisionEnv(**env_kwargs)
    return env if kwargs is None else MeasurementUncertainty(env, **kwargs)


def uncertainty_kwargs(uncertainty: str | Mapping[str, Any] | None) -> dict[str, Any] | None:
    """The :class:`MeasurementUncertainty` keyword arguments of a preset or mapping (None: no
    uncertainty); what :func:`make_uncertain_env` and the vector env apply."""
    if uncertainty is None or uncertainty == "none":
        return None
    if uncertainty == "paper":
        return {}
    if uncertainty == "paper_test":
        return paper_test_kwargs()
    if isinstance(uncertainty, Mapping):
        return dict(uncertainty)
    raise ValueError(
        f"uncertainty={uncertainty!r} must be one of {PRESETS}, None, or a dict of "
        "MeasurementUncertainty arguments"
    )
