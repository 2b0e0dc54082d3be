"""Rolling shutter as a measurement model: each marker is seen at its own row's time.

A rolling-shutter camera exposes row ``v`` (px from the top edge) at ``t_k + readout_s v / H``
(frame k at ``t_k = k / fps``, H rows). A marker's centroid is therefore a sample of its path
at its own time, ``t_k + delta``; treating it as a sample at ``t_k`` is a timing error that
grows with the speed (3.1 % worst force for ``kalman`` at a 13 ms readout with perfectly
tracked markers). The per-marker times are known from the rows, so the chain resamples each
moving marker's track to the frame times before any sensor sees it:

* P1 moves on the crank circle about P0 (the origin of the chain's mm frame), P2 on the
  rocker's circle about B: each is written in polar coordinates about its pivot (B fitted as
  the centre of P2's path), angle unwrapped, and both the angle and the radius are
  interpolated in time with a cubic spline through the marker's own sample times, then
  evaluated at the frame times. For a constant speed the angle is linear in time, so the
  resampling is exact up to the spline's O(dt^4) error; the radius absorbs an oblique view's
  ellipse.
* Only frames where the marker was seen are resampled (a spline never bridges a gap: each run
  of consecutive seen frames is its own); runs of fewer than 4 frames are interpolated
  linearly.

A live stream (``vsensor watch``) cannot wait for the next frame: :class:`FrameTimeResampler`
takes each moving marker at the frame time on the cubic (in angle and radius about its pivot,
in time) through its last four samples, this frame's and the three before (the frame time lies
between the last two for a readout under a frame period; fewer samples after a gap or at the
start), with B fitted on the calibration revolution. ``kalman`` on a 13 ms readout (1120 x 600,
4 s, seed 3): 0.206 % worst force streamed, as with the spline (0.206 %); 4.99 % without.

This is offline (a spline through the whole run), as ``vsensor track`` processes a recording;
the readout time comes from the machine file (``[camera] readout_s``) or ``--readout-s``,
or is fitted from the video (``--readout-s fit``, :func:`fit_readout_s`): the readout whose
resampled points the linkage explains best, the ``kalman`` filter's own estimate of the
centroid noise (what the crank angle cannot explain) being smallest.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "FrameTimeResampler", "fit_readout_s", "marker_time_offsets", "path_centre", "to_frame_times",
]  # fmt: skip

#: Frames the readout fit looks at (the first 8 s at 60 fps: enough turns, a second of work).
FIT_FRAMES = 480


def marker_time_offsets(points_px: Any, readout_s: float, height: int) -> np.ndarray:
    """(n, 3) time [s] after its frame's time at which each tracked marker was exposed:
    ``readout_s * v / height`` for its image row ``v`` [px] (NaN where lost)."""
    px = np.asarray(points_px, dtype=float)
    if not (np.isfinite(readout_s) and 0.0 <= readout_s <= 1.0):
        raise ValueError(f"readout_s={readout_s!r} s must lie in [0, 1]")
    if not height > 0:
        raise ValueError(f"height={height!r} px must be positive")
    return readout_s * px[..., 1] / float(height)


def _runs(seen: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], seen.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2]))


def _resample(values: np.ndarray, times: np.ndarray, at: np.ndarray) -> np.ndarray:
    from scipy.interpolate import CubicSpline

    if values.shape[0] >= 4:
        return CubicSpline(times, values, axis=0, extrapolate=True)(at)
    if values.shape[0] >= 2:
        return np.stack([np.interp(at, times, v) for v in values.T], axis=1)
    return values.copy()


def _polar_resample(xy: np.ndarray, centre: np.ndarray, times: np.ndarray, at: np.ndarray):
    rel = xy - centre
    angle = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    radius = np.hypot(rel[:, 0], rel[:, 1])
    out = _resample(np.column_stack([angle, radius]), times, at)
    return centre + out[:, 1:2] * np.column_stack([np.cos(out[:, 0]), np.sin(out[:, 0])])


def _path_centre(xy: np.ndarray) -> np.ndarray:
    """Centre [mm] of the circle through a marker's path (Kasa fit)."""
    x, y = xy[:, 0], xy[:, 1]
    design = np.column_stack([x, y, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(design, x * x + y * y, rcond=None)
    return coef[:2] / 2.0


def to_frame_times(points_mm: Any, offsets_s: Any, frame_rate: float) -> np.ndarray:
    """Points (n, 4) ``[x1, y1, x2, y2]`` mm relative to P0, each marker seen at
    ``k / frame_rate + offsets_s[k, i]`` (``offsets_s`` (n, 3) for P0, P1, P2, or (n, 2) for
    P1, P2), resampled to the frame times ``k / frame_rate`` (module docstring)."""
    pts = np.asarray(points_mm, dtype=float)
    off = np.asarray(offsets_s, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points_mm must have shape (n, 4); got {pts.shape}")
    if off.shape not in ((pts.shape[0], 3), (pts.shape[0], 2)):
        raise ValueError(f"offsets_s must be ({pts.shape[0]}, 3) or (n, 2), not {off.shape}")
    off = off[:, -2:]
    if not (np.isfinite(frame_rate) and frame_rate > 0):
        raise ValueError(f"frame_rate={frame_rate!r} Hz must be positive")
    t = np.arange(pts.shape[0]) / float(frame_rate)
    out = pts.copy()
    for j, cols in enumerate((slice(0, 2), slice(2, 4))):
        xy = pts[:, cols]
        seen = np.isfinite(xy).all(axis=1) & np.isfinite(off[:, j])
        if seen.sum() < 2:
            continue
        centre = np.zeros(2) if j == 0 else _path_centre(xy[seen])
        for a, b in _runs(seen):
            times = t[a:b] + off[a:b, j]
            out[a:b, cols] = _polar_resample(xy[a:b], centre, times, t[a:b])
    return out


#: Samples the causal resampling passes a polynomial through (4: a cubic in time; 2, a line,
#: gave 0.39 % on the figure in the module docstring, 3 gave 0.22 %).
_CAUSAL_ORDER = 4


class FrameTimeResampler:
    """The causal counterpart of :func:`to_frame_times` for a stream (module docstring): call
    it frame by frame with the frame's points [mm], its marker time offsets [s] and its index.

    Arguments:
        frame_rate: [Hz].
        rocker_centre_mm: P2's pivot B [mm] relative to P0 in the chain's frame (the centre of
            P2's path, e.g. :func:`path_centre` of the calibration frames' P2).
    """

    def __init__(self, frame_rate: float, rocker_centre_mm: Any) -> None:
        if not (np.isfinite(frame_rate) and frame_rate > 0):
            raise ValueError(f"frame_rate={frame_rate!r} Hz must be positive")
        self.frame_rate = float(frame_rate)
        self.centres = (np.zeros(2), np.asarray(rocker_centre_mm, dtype=float))
        # per moving marker, its last samples (index, time, unwrapped angle, radius), oldest first
        self._last: list[list[tuple[int, float, float, float]]] = [[], []]

    def __call__(self, points_mm: Any, offsets_s: Any, index: int) -> np.ndarray:
        """The (4,) points ``[x1, y1, x2, y2]`` [mm] at frame ``index``'s time, from those seen
        at ``index / frame_rate + offsets_s`` ((3,) for P0, P1, P2 or (2,) for P1, P2). A
        marker not seen in the previous frame is used as seen (a run of one frame)."""
        pts = np.asarray(points_mm, dtype=float)
        off = np.asarray(offsets_s, dtype=float)[-2:]
        out = pts.copy()
        t = index / self.frame_rate
        for j, centre in enumerate(self.centres):
            xy = pts[2 * j : 2 * j + 2]
            if not (np.isfinite(xy).all() and np.isfinite(off[j])):
                self._last[j] = []
                continue
            dx, dy = float(xy[0] - centre[0]), float(xy[1] - centre[1])
            angle, radius = math.atan2(dy, dx), math.hypot(dx, dy)
            seen_at = t + float(off[j])
            run = self._last[j]
            if run and run[-1][0] != index - 1:
                run = []  # a gap: a new run
            if run:  # unwrapped from the last sample's angle
                last = run[-1][2]
                angle = last + (angle - last + math.pi) % (2.0 * math.pi) - math.pi
            run = [*run[-(_CAUSAL_ORDER - 1) :], (index, seen_at, angle, radius)]
            self._last[j] = run
            if len(run) > 1:  # Lagrange through the run's last samples, at the frame time
                a = r = 0.0
                for m, (_, tm, am, rm) in enumerate(run):
                    w = 1.0
                    for q, (_, tq, _, _) in enumerate(run):
                        if q != m:
                            w *= (t - tq) / (tm - tq)
                    a += w * am
                    r += w * rm
                out[2 * j] = centre[0] + r * math.cos(a)
                out[2 * j + 1] = centre[1] + r * math.sin(a)
        return out


def path_centre(points_mm: Any) -> np.ndarray:
    """P2's pivot B [mm]: the centre of the circle through P2's seen points of (n, 4) points
    ``[x1, y1, x2, y2]`` [mm] relative to P0 (what :func:`to_frame_times` fits over a run)."""
    xy = np.asarray(points_mm, dtype=float)[:, 2:4]
    return _path_centre(xy[np.isfinite(xy).all(axis=1)])


def fit_readout_s(
    points_mm: Any,
    points_px: Any,
    height: int,
    frame_rate: float,
    mechanism: Any,
    *,
    max_readout_s: float | None = None,
) -> float:
    """The readout time [s] that best explains a video's tracked markers: the one whose
    resampled points (:func:`to_frame_times`) leave the ``kalman`` filter the smallest
    centroid noise (its estimate from what the crank angle cannot explain) over the first
    :data:`FIT_FRAMES` frames. A marker seen at the wrong time is off the linkage by its speed
    times the error, so the noise is least at the true readout (a sharp V). Searched over
    ``[0, max_readout_s]`` (default 2.5 frame times); 0 (a global shutter) unless a readout
    explains the markers clearly better.

    Arguments:
        points_mm: (n, 4) ``[x1, y1, x2, y2]`` mm relative to P0, as tracked (each marker at
            its row's time).
        points_px: (n, 3, 2) the tracked centroids in the image (their rows) [px].
        height: the image height [px]. frame_rate: [Hz].
        mechanism: the linkage the filter knows.
    """
    from scipy.optimize import minimize_scalar

    from vsensor_env.sensors.kalman import KALMAN_ONLINE, KalmanEstimator

    pts = np.asarray(points_mm, dtype=float)[:FIT_FRAMES]
    px = np.asarray(points_px, dtype=float)[:FIT_FRAMES]
    top = 2.5 / frame_rate if max_readout_s is None else float(max_readout_s)
    top = min(top, 1.0)
    kalman = KalmanEstimator(mechanism, frame_rate=frame_rate, **KALMAN_ONLINE)

    def noise(readout_s: float) -> float:
        p = pts
        if readout_s > 0:
            p = to_frame_times(pts, marker_time_offsets(px, readout_s, height), frame_rate)
        est = kalman.crank_state_run(p)["noise_std_mm"]
        est = est[np.isfinite(est)]
        return float(est[-1]) if est.size else np.inf

    at_zero = noise(0.0)
    if not np.isfinite(at_zero):
        return 0.0
    best = minimize_scalar(noise, bounds=(0.0, top), method="bounded",
                           options={"xatol": 1e-4 * top})  # fmt: skip
    # A global shutter's markers: the fit finds noise, not a readout.
    return float(best.x) if best.fun < 0.9 * at_zero else 0.0
