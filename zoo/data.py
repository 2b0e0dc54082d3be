"""Data loading for the zoo: windows from datasets written by ``vsensor_env.datasets``.

``vsensor_env.datasets`` is imported lazily; the zoo uses its ``load`` and ``make_windows``
when it is installed. Until then a local implementation of the same contract is used: windows
``X`` (m, window, 4) float32 never cross episode boundaries and ``y`` (m, 4) is the reaction at
each window's last frame, in frame order (so the last windows are the latest in time).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _datasets_module() -> Any | None:
    try:
        import vsensor_env.datasets as ds
    except ModuleNotFoundError as exc:
        if exc.name in ("vsensor_env.datasets", "vsensor_env"):
            return None
        raise
    return ds


def _make_windows_local(
    points: np.ndarray, reactions: np.ndarray, episode: np.ndarray | None, window: int
) -> tuple[np.ndarray, np.ndarray]:
    points = np.asarray(points, dtype=np.float32)
    reactions = np.asarray(reactions, dtype=np.float32)
    n = points.shape[0]
    if points.ndim != 2 or reactions.shape != (n, reactions.shape[-1]) or reactions.ndim != 2:
        raise ValueError(
            f"points (n, 4) and reactions (n, 4) expected, got {points.shape} and {reactions.shape}"
        )
    episode = np.zeros(n, np.int64) if episode is None else np.asarray(episode)
    if episode.shape != (n,):
        raise ValueError(f"episode must have shape ({n},), got {episode.shape}")
    xs, ys = [], []
    # contiguous runs of equal episode id: a window must lie inside one run
    bounds = np.flatnonzero(np.diff(episode) != 0) + 1
    for start, stop in zip(np.r_[0, bounds], np.r_[bounds, n], strict=True):
        if stop - start < window:
            continue
        seg = points[start:stop]
        idx = np.arange(window)[None, :] + np.arange(stop - start - window + 1)[:, None]
        xs.append(seg[idx])
        ys.append(reactions[start + window - 1 : stop])
    if not xs:
        raise ValueError(f"no episode has {window} or more frames")
    return np.concatenate(xs), np.concatenate(ys)


def make_windows(
    points: np.ndarray,
    reactions: np.ndarray,
    episode: np.ndarray | None = None,
    window: int = 5,
) -> tuple[np.ndarray, np.ndarray]:
    """Windows per the dataset contract (delegates to ``vsensor_env.datasets`` if present)."""
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValueError(f"window={window!r} must be an integer >= 1")
    ds = _datasets_module()
    if ds is not None and hasattr(ds, "make_windows"):
        return ds.make_windows(points, reactions, episode=episode, window=int(window))
    return _make_windows_local(points, reactions, episode, int(window))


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
        except (OSError, ValueError, EOFError) as exc:
            raise ValueError(f"{str(path)!r} is not a readable .npz file: {exc}") from exc
    ds = _datasets_module()
    if ds is not None and hasattr(ds, "load"):
        d = ds.load(path)
    else:
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except Exception as exc:
            raise ValueError(f"{str(path)!r} is not a readable .npz dataset: {exc}") from exc
    missing = [k for k in ("points", "reactions") if k not in d]
    if missing:
        raise ValueError(
            f"{str(path)!r} has no {', '.join(missing)}; expected a dataset (points, reactions, "
            "episode) or windows (X, y)"
        )
    X, y = make_windows(d["points"], d["reactions"], d.get("episode"), window=window)
    meta = d.get("metadata", {})
    return X, y, dict(meta) if isinstance(meta, dict) else {"metadata": str(meta)}
