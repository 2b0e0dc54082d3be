"""The paper's Datasets 1-3: motion law, duration, episodes and uncertainty of each.

Datasets (paper sections 3.1 and 3.2):

=====  ===================================  =======  ===========  ===============================
id     motion law                           seconds  episodes     measurement
=====  ===================================  =======  ===========  ===============================
1      multi-sine (Fig. 6), seeded          3000     1 of 3000 s  ideal: Table 1 camera, no noise
2      the same multi-sine                  3000     100 of 30 s  Table 3: pose and dL per episode,
                                                                  centroid noise per frame
3      ``Steps`` (Fig. 7)                   15       1            Table 5 pose and dL (fixed),
                                                                  2 px centroid noise per frame
=====  ===================================  =======  ===========  ===============================

At 60 fps, 3000 s are 180,000 frames (Dataset 1 gives 179,996 windows of 5 frames).
"""

from __future__ import annotations

from typing import Any

from vsensor_env.physics.motion import MultiSine, Steps
from vsensor_env.uncertainty.tables import TABLE3, paper_test_kwargs

__all__ = ["dataset_definition"]


def _training_law(seed: int) -> MultiSine:
    """The Fig. 6 training law: a seeded multi-sine within [0.5, 3] rev/s (0.005-0.5 Hz)."""
    return MultiSine.random(seed)


def dataset_definition(dataset: int, seed: int) -> dict[str, Any]:
    """Law, duration, episode length and uncertainty specs of Dataset 1, 2 or 3."""
    if dataset == 1:
        return {
            "law": _training_law(seed),
            "seconds": 3000.0,
            "episode_seconds": None,
            "uncertainty": None,
            "description": "Dataset 1: ideal training data (multi-sine law, Table 1 camera)",
        }
    if dataset == 2:
        return {
            "law": _training_law(seed),
            "seconds": 3000.0,
            "episode_seconds": 30.0,
            "uncertainty": dict(TABLE3),
            "description": "Dataset 2: training data with Table 3 uncertainties "
            "(pose and dL per episode, centroid noise per frame)",
        }
    if dataset == 3:
        return {
            "law": Steps(),
            "seconds": 15.0,
            "episode_seconds": None,
            "uncertainty": paper_test_kwargs(),
            "description": "Dataset 3: test data (steps law, Table 5 camera and dL, "
            "2 px centroid noise per frame)",
        }
    raise ValueError(f"dataset={dataset!r} must be 1, 2 or 3")
