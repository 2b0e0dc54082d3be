"""The paper's Datasets 1-3: definitions, generation, the file format and windows.

>>> from vsensor_env import datasets
>>> d3 = datasets.generate(3, seed=0)          # the paper's test: Steps law, Table 5 camera
>>> datasets.save("d3.npz", d3); same = datasets.load("d3.npz")
>>> X, y = datasets.make_windows(d3["points"], d3["reactions"], episode=d3["episode"], window=5)
"""

from __future__ import annotations

from vsensor_env.datasets.definitions import dataset_definition
from vsensor_env.datasets.format import (
    EPISODE_ARRAYS,
    FORMAT,
    FORMAT_VERSION,
    FRAME_ARRAYS,
    REQUIRED_KEYS,
    check_machine_matches,
    dataset_frame_rate,
    dataset_mechanism,
    load,
    save,
)
from vsensor_env.datasets.generation import MODES, generate, regenerate, simulate_dataset
from vsensor_env.datasets.windows import drop_nonfinite, episode_runs, load_windows, make_windows

__all__ = [
    "EPISODE_ARRAYS",
    "FORMAT",
    "FORMAT_VERSION",
    "FRAME_ARRAYS",
    "MODES",
    "REQUIRED_KEYS",
    "check_machine_matches",
    "dataset_definition",
    "dataset_frame_rate",
    "dataset_mechanism",
    "drop_nonfinite",
    "episode_runs",
    "generate",
    "load",
    "load_windows",
    "make_windows",
    "regenerate",
    "save",
    "simulate_dataset",
]
