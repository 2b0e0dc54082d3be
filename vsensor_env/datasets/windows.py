"""Episode runs and sliding windows of per-frame data (the input of window models).

Episodes are runs of equal ``episode`` ids; windows never cross an episode boundary.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env.datasets.format import FRAME_ARRAYS, load, missing_data_file

__all__ = [
    "check_ready_windows",
    "drop_nonfinite",
    "episode_runs",
    "load_windows",
    "make_windows",
    "read_ready_windows",
]


def episode_runs(episode: Any, n: int) -> list[tuple[int, int]]:
    """``[(start, end), ...]`` of the runs of equal ids in ``episode`` (None: one run of n).

    The one place that splits per-frame data into episodes: windows, sensors and the
    self-calibration all use it.
    """
    if episode is None:
        return [(0, n)] if n else []
    ep = np.asarray(episode)
    if ep.shape != (n,):
        raise ValueError(f"episode must have shape ({n},), got {ep.shape}")
    if n == 0:
        return []
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    ends = np.r_[starts[1:], n]
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


def make_windows(
    points: np.ndarray,
    reactions: np.ndarray,
    episode: np.ndarray | None = None,
    *,
    window: int = 5,
) -> tuple[np.ndarray, np.ndarray]:
    """Sliding windows of ``window`` frames that never cross an episode boundary.

    Returns ``X`` (m, window, 4) float32, the points of frames ``i - window + 1 .. i``, and
    ``y`` (m, 4) float32, the reactions of frame ``i``, in frame order. One episode of n frames
    gives ``n - window + 1`` windows (179,996 for 180,000 frames and window 5); the paper's
    flat (m, 20) input is ``X.reshape(m, -1)``. Episodes are runs of equal ``episode`` ids;
    episodes shorter than ``window`` give none. Windows with lost markers keep their NaNs.

    Raises:
        ValueError: bad shapes or window, or no episode with ``window`` frames.
    """
    if isinstance(window, bool) or not isinstance(window, int | np.integer) or window < 1:
        raise ValueError(f"window={window!r} must be an integer >= 1")
    window = int(window)
    pts = np.asarray(points)
    reac = np.asarray(reactions)
    if pts.ndim != 2 or reac.ndim != 2 or reac.shape[0] != pts.shape[0]:
        raise ValueError(
            f"points (n, 4) and reactions (n, 4) expected, got {pts.shape} and {reac.shape}"
        )
    n = pts.shape[0]
    runs = episode_runs(episode, n)
    ends = np.concatenate([np.arange(s + window - 1, e) for s, e in runs] or [np.zeros(0, int)])
    ends = ends.astype(np.int64)
    if ends.size == 0:
        raise ValueError(f"no episode has {window} or more frames (n={n})")
    idx = ends[:, None] + np.arange(1 - window, 1)
    return pts[idx].astype(np.float32), reac[ends].astype(np.float32)


# ------------------------------------------------------------------ windows from files
def drop_nonfinite(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Remove windows with NaN/inf (e.g. frames where a marker was lost); returns the count."""
    ok = np.isfinite(X).all(axis=(1, 2)) & np.isfinite(y).all(axis=1)
    n_bad = int((~ok).sum())
    return (X[ok], y[ok], n_bad) if n_bad else (X, y, 0)


def load_windows(path: str | Path, *, window: int = 5) -> tuple[np.ndarray, np.ndarray, dict]:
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


def read_ready_windows(path: str | Path) -> tuple[np.ndarray, np.ndarray] | None:
    """``(X, y)`` of a ready-windows ``.npz`` (arrays ``X`` and ``y``), or None when ``path``
    is anything else (a dataset, or a file no loader can read: :func:`load` then says what is
    wrong with it, truncation included)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):  # truncated zip: BadZipFile
        return None
    if not isinstance(z, np.lib.npyio.NpzFile):  # a bare .npy array
        return None
    try:
        with z:
            if "X" in z.files and "y" in z.files:
                X, y = np.asarray(z["X"]), np.asarray(z["y"])
            else:
                return None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):
        return None
    return check_ready_windows(X, y, source=repr(str(path)))


def check_ready_windows(X: np.ndarray, y: np.ndarray, *, source: str) -> tuple[np.ndarray, ...]:
    """Ready windows checked like a dataset's arrays: ``X`` (m, window, 4) of
    ``[x1, y1, x2, y2]`` mm per frame and ``y`` (m, 4) reactions ``[F_xA, F_yA, F_xB, F_yB]``
    N, numeric, one row of ``y`` per window (a one-line error names what is wrong)."""
    n_points = FRAME_ARRAYS["points"][0][0]
    n_forces = FRAME_ARRAYS["reactions"][0][0]
    for name, a in (("X", X), ("y", y)):
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
            raise ValueError(f"{source}: windows {name} has dtype {a.dtype}; expected numbers")
    if X.ndim != 3 or X.shape[2] != n_points or X.shape[0] == 0 or X.shape[1] == 0:
        raise ValueError(
            f"{source}: windows X has shape {X.shape}; expected (windows, frames, {n_points}): "
            "[x1, y1, x2, y2] mm of P1, P2 relative to P0 per frame"
        )
    if y.shape != (X.shape[0], n_forces):
        raise ValueError(
            f"{source}: windows y has shape {y.shape}; expected ({X.shape[0]}, {n_forces}): "
            "one [F_xA, F_yA, F_xB, F_yB] N row per window of X"
        )
    return X, y


def _load_windows_raw(path: Path, window: int) -> tuple[np.ndarray, np.ndarray, dict]:
    if path.is_dir():
        raise ValueError(f"data file {str(path)!r} is a directory; give a .npz file")
    if not path.is_file():
        raise missing_data_file(path, "data file")
    ready = read_ready_windows(path)
    if ready is not None:
        return ready[0], ready[1], {"source": str(path)}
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
