"""How the default error models of the ``multibody`` sensors were fitted
(:data:`~vsensor_env.sensors.multibody.DEFAULT_ERROR_MODELS`): the generated runs they are
fitted on and the fit, through each sensor's own pipeline. A tool above the estimators (it
generates datasets and builds sensors by name), so that the estimator module needs neither::

    python -c "from vsensor_env.sensors.error_models import fit_default_error_models; \
        print(fit_default_error_models())"
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from vsensor_env.datasets.generation import simulate_dataset
from vsensor_env.physics.motion import (
    REV_PER_S,
    Chirp,
    ConstantSpeed,
    MultiSine,
    PiecewiseLinear,
    Steps,
)
from vsensor_env.sensors.registry import make_sensor
from vsensor_env.uncertainty.tables import paper_test_kwargs

__all__ = ["error_model_training_data", "fit_default_error_models"]


def error_model_training_data(*, seconds: float = 12.0, seed: int = 101) -> list[dict[str, Any]]:
    """Generated runs the default error models are fitted on: the Table 5 camera and its
    crank-length error, 2 px centroid noise, 60 fps, and motion laws other than the benchmark's
    (seeded Steps with other levels, holds and transitions, chirps, random ramps, a multi-sine,
    constant speeds), seeds ``seed, seed + 1, ...``. Each item is a dataset dict."""
    rng = np.random.default_rng(seed)

    def levels() -> tuple[float, ...]:
        return tuple(float(v) for v in rng.uniform(0.6, 3.0, 6) * REV_PER_S)

    laws = [
        Steps(levels=levels(), hold=1.0, transition=0.6),
        Steps(levels=levels(), hold=0.8, transition=0.4),
        Steps(levels=levels(), hold=1.5, transition=1.2),
        Chirp(1.8 * REV_PER_S, 0.6 * REV_PER_S, 0.1, 0.8, duration=seconds),
        PiecewiseLinear.random(seed, duration=seconds, min_segment=0.3, max_segment=1.5),
        MultiSine.random(seed),
        ConstantSpeed(0.8 * REV_PER_S),
        ConstantSpeed(2.4 * REV_PER_S),
    ]
    return [
        simulate_dataset(
            law,
            seconds=seconds,
            uncertainty=paper_test_kwargs(),
            seed=seed + i,
            crank_angle=float(rng.uniform(0.0, 2.0 * math.pi)),
        )  # fmt: skip
        for i, law in enumerate(laws)
    ]


def fit_default_error_models(data: Sequence[Mapping[str, Any]] | None = None) -> dict:
    """Fit the error models of the built-in ``multibody`` and ``multibody-cal`` sensors on
    ``data`` (default: :func:`error_model_training_data`), each through its own pipeline:
    ``{"multibody": model, "multibody-cal": model}`` (what :data:`DEFAULT_ERROR_MODELS`
    holds)."""
    runs = list(error_model_training_data() if data is None else data)
    points = np.concatenate([d["points"] for d in runs])
    reactions = np.concatenate([d["reactions"] for d in runs])
    episode = np.concatenate([np.full(len(d["points"]), i) for i, d in enumerate(runs)])
    out = {}
    for name in ("multibody", "multibody-cal"):
        sensor = make_sensor(name)
        sensor.fit(points, reactions, episode=episode)
        out[name] = {k: round(v, 4) for k, v in sensor.estimator.error_model.items()}
    return out
