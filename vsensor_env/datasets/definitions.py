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

**Training law** (Datasets 1 and 2): ``training_law="paper"`` is the Fig. 6 multi-sine
(0.005-0.5 Hz, peak crank acceleration about 5 rad/s^2); ``"randomised"`` is
:func:`~vsensor_env.physics.motion.random_mix` with :data:`RANDOMISED_LAW`: 4-12 s segments of
random multi-sines over a wider band (0.02-2 Hz), random steps (random levels, holds and
transition times), chirps and ramps, joined in speed, within 0.4-3.2 rev/s and up to 90 rad/s^2
(the benchmark's scenarios reach 63 rad/s^2). The metadata's ``training_law`` records the name,
the family and its parameters (the full law is in ``law``).
"""

from __future__ import annotations

from typing import Any

from vsensor_env.physics.motion import (
    MIX_FAMILIES,
    REV_PER_S,
    MotionLaw,
    MultiSine,
    Steps,
    random_mix,
)
from vsensor_env.uncertainty.tables import TABLE3, paper_test_kwargs

__all__ = ["RANDOMISED_LAW", "TRAINING_LAWS", "dataset_definition", "training_law_record"]

#: Training laws of Datasets 1 and 2.
TRAINING_LAWS = ("paper", "randomised")
#: Parameters of the randomised training law (:func:`~vsensor_env.physics.motion.random_mix`).
RANDOMISED_LAW: dict[str, Any] = {
    "families": list(MIX_FAMILIES),
    "weights": [0.15, 0.35, 0.15, 0.2, 0.15],
    "segment_s": [4.0, 16.0],
    "min_speed": 0.4 * REV_PER_S,
    "max_speed": 3.2 * REV_PER_S,
    "max_acceleration": 90.0,
    "frequencies_hz": [0.02, 2.0],
    "hold_s": [0.2, 6.0],
    "transition_s": [0.15, 1.5],
    "ramp_segment_s": [0.2, 2.5],
    "ramp_hold_probability": 0.5,
}


def _training_law(seed: int, training_law: str, seconds: float) -> MotionLaw:
    """The Fig. 6 training law (a seeded multi-sine within [0.5, 3] rev/s, 0.005-0.5 Hz), or
    the randomised mix over ``seconds``."""
    if training_law == "paper":
        return MultiSine.random(seed)
    if training_law == "randomised":
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in RANDOMISED_LAW.items()}
        return random_mix(seed, duration=seconds, **kw)
    raise ValueError(f"training_law={training_law!r} must be one of {TRAINING_LAWS}")


def training_law_record(training_law: str, seed: int, law: MotionLaw) -> dict[str, Any]:
    """What a dataset's metadata says about its training law: name, family, parameters and,
    for the randomised mix, the families of its segments in order."""
    if training_law == "paper":
        return {"name": "paper", "family": "multisine",
                "params": {"seed": seed, "frequencies_hz": [0.005, 0.5],
                           "speed_rev_s": [0.5, 3.0], "n_components": 8}}  # fmt: skip
    laws = law.to_dict()["laws"]
    return {
        "name": "randomised",
        "family": "segments (random_mix)",
        "params": {"seed": seed, **RANDOMISED_LAW},
        "segments": [d["type"] for d in laws],
    }


def dataset_definition(
    dataset: int, seed: int, *, training_law: str = "paper", seconds: float | None = None
) -> dict[str, Any]:
    """Law, duration, episode length and uncertainty specs of Dataset 1, 2 or 3.

    ``training_law`` (Datasets 1 and 2, module docstring) picks the motion; ``seconds`` the
    duration the randomised law must cover (default the dataset's).
    """
    if training_law not in TRAINING_LAWS:
        raise ValueError(f"training_law={training_law!r} must be one of {TRAINING_LAWS}")
    span = 3000.0 if seconds is None else float(seconds)
    if dataset == 1:
        return {
            "law": _training_law(seed, training_law, span),
            "seconds": 3000.0,
            "episode_seconds": None,
            "uncertainty": None,
            "description": "Dataset 1: ideal training data (multi-sine law, Table 1 camera)",
        }
    if dataset == 2:
        return {
            "law": _training_law(seed, training_law, span),
            "seconds": 3000.0,
            "episode_seconds": 30.0,
            "uncertainty": dict(TABLE3),
            "description": "Dataset 2: training data with Table 3 uncertainties "
            "(pose and dL per episode, centroid noise per frame)",
        }
    if dataset == 3:
        if training_law != "paper":
            raise ValueError("training_law is for the training Datasets 1 and 2, not Dataset 3")
        return {
            "law": Steps(),
            "seconds": 15.0,
            "episode_seconds": None,
            "uncertainty": paper_test_kwargs(),
            "description": "Dataset 3: test data (steps law, Table 5 camera and dL, "
            "2 px centroid noise per frame)",
        }
    raise ValueError(f"dataset={dataset!r} must be 1, 2 or 3")
