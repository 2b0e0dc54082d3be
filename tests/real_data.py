"""Small, real training data for the zoo's tests: windows cut from Dataset 1 (ideal points).

Dataset 1 is the pymunk four-bar watched by the Table 1 camera without noise, so the forces
depend on the crank's angle, speed and acceleration exactly as in the paper: a model has to
infer the acceleration from second differences of the tracked positions.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from vsensor_env import datasets


@lru_cache(maxsize=16)
def _dataset(n_frames: int, n_episodes: int, seed: int) -> dict:
    fps = 60.0
    seconds = n_frames / fps
    return datasets.generate(
        1, seed=seed, seconds=seconds, episode_seconds=seconds / n_episodes, progress=False
    )


def real_frames(n_frames: int, *, n_episodes: int = 1, seed: int = 0) -> dict:
    """Per-frame ``points``, ``reactions`` and ``episode`` of a short Dataset 1."""
    return _dataset(int(n_frames), int(n_episodes), int(seed))


def real_windows(
    n_frames: int, *, window: int = 5, n_episodes: int = 1, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """``(X, y)``: windows ``(m, window, 4)`` mm and reactions ``(m, 4)`` N."""
    d = real_frames(n_frames, n_episodes=n_episodes, seed=seed)
    return datasets.make_windows(d["points"], d["reactions"], d["episode"], window=window)
