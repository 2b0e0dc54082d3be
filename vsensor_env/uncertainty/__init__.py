"""The paper's thirteen measurement-uncertainty sources: specs, tables and seeded sources.

The Gymnasium wrappers that apply them to an env are in :mod:`vsensor_env.envs.wrappers`.
"""

from __future__ import annotations

from vsensor_env.uncertainty.sources import (
    STREAM_KEYS,
    CameraPoseSource,
    CentroidSource,
    CrankLengthSource,
    MarkerDropoutSource,
    dropout_spec,
    pose_in_frame,
    source_rng,
)
from vsensor_env.uncertainty.specs import Fixed, Gaussian, Spec, SpecLike, as_spec, spec_to_dict
from vsensor_env.uncertainty.tables import (
    CENTROID_OFFSETS,
    POSE_OFFSETS,
    TABLE3,
    TABLE5,
    paper_test_kwargs,
)

__all__ = [
    "CENTROID_OFFSETS",
    "POSE_OFFSETS",
    "STREAM_KEYS",
    "TABLE3",
    "TABLE5",
    "CameraPoseSource",
    "CentroidSource",
    "CrankLengthSource",
    "Fixed",
    "MarkerDropoutSource",
    "Gaussian",
    "Spec",
    "SpecLike",
    "as_spec",
    "dropout_spec",
    "paper_test_kwargs",
    "pose_in_frame",
    "source_rng",
    "spec_to_dict",
]
