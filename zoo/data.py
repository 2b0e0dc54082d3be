"""Data loading for the zoo: windows from datasets written by ``vsensor_env.datasets``.

``vsensor_env.datasets`` is imported lazily (it pulls in pymunk); its windows ``X``
(m, window, 4) float32 never cross episode boundaries and ``y`` (m, 4) is the reaction at each
window's last frame, in frame order (so the last windows are the latest in time).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def make_windows(
    points: np.ndarray,
    reactions: np.ndarray,
    episode: np.ndarray | None = None,
    window: int = 5,
) -> tuple[np.ndarray, np.ndarray]:
    """Windows per the dataset contract: :func:`vsensor_env.datasets.make_windows`."""
    from vsensor_env.datasets import make_windows as _make_windows

    return _make_windows(points, reactions, episode=episode, window=window)


def drop_nonfinite(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Remove windows with NaN/inf (e.g. frames where a marker was lost); returns the count."""
    ok = np.isfinite(X).all(axis=(1, 2)) & np.isfinite(y).all(axis=1)
    n_bad = int((~ok).sum())
    return (X[ok], y[ok], n_bad) if n_bad else (X, y, 0)


def load_windows(path: str | Path, window: int = 5) -> tuple[np.ndarray, np.ndarray, dict]:
    """``(X, y, metadata)`` from a file, without windows that contain NaN/inf.

    Accepted: a ``.npz`` holding ready windows ``X`` (m, window, features) and ``y`` (m, 4), or a
    dataset (per-frame ``points``/``reactions``/``episode``) read by
    ``vsensor_env.datasets.load`` and cut into windows of ``window`` frames. Windows with lost
    markers (NaN) are dropped; ``metadata["dropped_windows"]`` says how many.
    """
    X, y, meta = _load_windows_raw(Path(path), window)
    X, y, n_bad = drop_nonfinite(X, y)
    meta["dropped_windows"] = n_bad
    if len(X) == 0:
        raise ValueError(f"{str(path)!r}: every window contains NaN/inf values")
    return X, y, meta


def _load_windows_raw(path: Path, window: int) -> tuple[np.ndarray, np.ndarray, dict]:
    if not path.is_file():
        raise FileNotFoundError(f"data file {str(path)!r} does not exist")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                if "X" in z.files and "y" in z.files:
                    return np.asarray(z["X"]), np.asarray(z["y"]), {"source": str(path)}
        except (OSError, ValueError, EOFError):
            pass  # not a windows file: the dataset loader below says what is wrong with it
    from vsensor_env.datasets import load

    d = load(path)
    missing = [k for k in ("points", "reactions") if k not in d]
    if missing:
        raise ValueError(
            f"{str(path)!r} has no {', '.join(missing)}; expected a dataset (points, reactions, "
            "episode) or windows (X, y)"
        )
    X, y = make_windows(d["points"], d["reactions"], d.get("episode"), window=window)
    meta = d.get("metadata", {})
    return X, y, dict(meta) if isinstance(meta, dict) else {"metadata": str(meta)}
