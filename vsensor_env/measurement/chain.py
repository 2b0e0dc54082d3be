"""The vision measurement chain: true pixels -> centroid noise -> visibility -> px -> mm.

This is the paper's section 2.3 (Figure 4 c-d), and the one implementation of it. The env
(one frame per step), dataset generation and vector envs (whole runs or batches of envs) and
the video tracker all call these functions:

1. the true pixel centroids of P0, P1, P2 come from the camera
   (:class:`~vsensor_env.vision.camera.PlaneProjection`), or from the HSV tracker on a frame;
2. :func:`measure` adds the detected-centroid offsets (uncertainty sources Delta u, Delta v),
   hides markers that are out of frame or were not found (NaN),
3. undistorts the measured centroids when the lens distorts (``undistort``: the camera's
   :meth:`~vsensor_env.vision.camera.PlaneProjection.undistort`, OpenCV's inverse), and
4. converts px -> mm with the crank-length scale and references P1, P2 to the measured P0,
   x right and y up (:func:`points_mm`). P0 is a fixed pivot: while it is hidden, the chain
   references the points to the mean of its measured positions (``pivot_px``,
   :func:`hold_pivot`), so a lost P0 does not hide P1 and P2.

The scale is ``mm_per_px = L / mean |P1 - P0|_px`` over a crank revolution
(:func:`scale_from_revolution`): fitted on tracked frames of a video, or on the camera's
projection of a calibration revolution (:func:`calibrate_mm_per_px`). An error dL in the assumed
length L scales every measured point by ``(L + dL) / L``.

The per-frame functions use plain arithmetic on the six pixel components
``(u0, v0, u1, v1, u2, v2)``, so they take Python floats or numpy arrays of any shape and give
the same numbers for both; that is what lets the env stay fast without a second copy.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

from vsensor_env.physics.joints import moving_joints
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.vision.camera import PlaneProjection, in_frame

__all__ = [
    "CALIBRATION_SAMPLES",
    "Measurement",
    "calibrate_mm_per_px",
    "NO_PIVOT",
    "held_points_mm",
    "hold_pivot",
    "measure",
    "points_mm",
    "px_to_points_mm",
    "revolution_window",
    "scale_from_revolution",
    "stack_components",
    "stack_px",
    "unstack_px",
]

#: Crank angles sampled for the analytic px -> mm calibration revolution.
CALIBRATION_SAMPLES = 72


class Measurement(NamedTuple):
    """What the chain measured for one frame (floats) or many (arrays of one shape).

    ``measured_px``: ``(u0, v0, u1, v1, u2, v2)`` [px] after noise, NaN where hidden;
    ``visible``: ``(P0, P1, P2)`` bools; ``points``: ``(x1, y1, x2, y2)`` [mm] of P1, P2
    relative to the measured P0 (its last measured position while it is hidden, when the pivot
    is held), x right, y up (NaN where a marker is hidden); ``pivot_px``: the held pivot's state
    after this frame (or run of frames; :func:`hold_pivot`), None when no pivot is held.
    """

    measured_px: tuple[Any, Any, Any, Any, Any, Any]
    visible: tuple[Any, Any, Any]
    points: tuple[Any, Any, Any, Any]
    pivot_px: tuple[Any, Any, Any] | None = None


def _hide(value: Any, visible: Any) -> Any:
    if visible is True or visible is np.True_:
        return value
    if visible is False or visible is np.False_:
        return math.nan
    if _is_tensor(visible):  # the torch vector env: stay on its device
        return value.where(visible, value.new_tensor(math.nan))
    return np.where(visible, value, np.nan)


def _is_tensor(value: Any) -> bool:
    # Duck-typed so that this module never imports torch.
    return type(value).__module__ == "torch" and hasattr(value, "device")


def stack_components(parts: Sequence[Any], axis: int = -1) -> Any:
    """``np.stack`` of arrays, or ``torch.stack`` of tensors (the torch vector env's arrays
    go through the same chain)."""
    if _is_tensor(parts[0]):
        import torch

        return torch.stack(tuple(parts), axis)
    return np.stack(parts, axis)


def points_mm(px: tuple[Any, ...], mm_per_px: float) -> tuple[Any, Any, Any, Any]:
    """``(x1, y1, x2, y2)`` [mm] relative to P0 from ``(u0, v0, u1, v1, u2, v2)`` [px].

    Image v runs down and the mechanism's y up, so v is flipped. NaN pixels stay NaN.
    """
    u0, v0, u1, v1, u2, v2 = px
    s = mm_per_px
    return ((u1 - u0) * s, (v0 - v1) * s, (u2 - u0) * s, (v0 - v2) * s)


#: The state of a held pivot before P0 was ever seen: sums of u0, v0 and their count.
NO_PIVOT = (0.0, 0.0, 0)


def hold_pivot(
    px: tuple[Any, ...], held: tuple[Any, Any, Any], *, along_time: bool = False
) -> tuple[tuple[Any, ...], tuple[Any, Any, Any]]:
    """The fixed pivot P0 held where it is hidden: ``(u0, v0, ...)`` with a NaN P0 replaced by
    the mean of its measured positions so far (P0 does not move: the mean is its best
    position, without one frame's centroid noise frozen into a whole dropout), and the new
    state.

    ``held`` is ``(sum u0, sum v0, count)`` of the frames it was seen in (:data:`NO_PIVOT`
    before any; a P0 never seen stays NaN). ``px`` holds floats (one frame), arrays over envs
    (one frame each; ``held`` per env), or with ``along_time`` arrays over consecutive frames
    of one run.
    """
    u0, v0 = px[0], px[1]
    su, sv, count = held
    if along_time:
        u0, v0 = np.asarray(u0, dtype=float), np.asarray(v0, dtype=float)
        seen = np.isfinite(u0) & np.isfinite(v0)
        cu = su + np.cumsum(np.where(seen, u0, 0.0))
        cv = sv + np.cumsum(np.where(seen, v0, 0.0))
        cn = count + np.cumsum(seen)
        if u0.size == 0:
            return px, held
        state = (float(cu[-1]), float(cv[-1]), int(cn[-1]))
        if seen.all():
            return px, state
        with np.errstate(invalid="ignore", divide="ignore"):
            hu = np.where(seen, u0, np.where(cn > 0, cu / cn, np.nan))
            hv = np.where(seen, v0, np.where(cn > 0, cv / cn, np.nan))
        return (hu, hv, *px[2:]), state
    if isinstance(u0, float):
        if math.isfinite(u0) and math.isfinite(v0):
            return px, (su + u0, sv + v0, count + 1)
        if count == 0:
            return px, held
        return (su / count, sv / count, *px[2:]), held
    if _is_tensor(u0):  # the torch vector env: the same sums on its device
        seen = u0.isfinite() & v0.isfinite()
        su = su + u0.where(seen, u0.new_tensor(0.0))
        sv = sv + v0.where(seen, v0.new_tensor(0.0))
        count = count + seen
        nan = u0.new_tensor(math.nan)
        hu = u0.where(seen, (su / count).where(count > 0, nan))
        hv = v0.where(seen, (sv / count).where(count > 0, nan))
        return (hu, hv, *px[2:]), (su, sv, count)
    seen = np.isfinite(u0) & np.isfinite(v0)
    su = su + np.where(seen, u0, 0.0)
    sv = sv + np.where(seen, v0, 0.0)
    count = count + seen
    with np.errstate(invalid="ignore", divide="ignore"):
        hu = np.where(seen, u0, np.where(count > 0, su / count, np.nan))
        hv = np.where(seen, v0, np.where(count > 0, sv / count, np.nan))
    return (hu, hv, *px[2:]), (su, sv, count)


def measure(
    true_px: tuple[Any, ...],
    *,
    width: int,
    height: int,
    mm_per_px: float,
    offsets_px: tuple[Any, ...] | None = None,
    found: tuple[Any, Any, Any] | None = None,
    undistort: Callable[[tuple[Any, ...]], tuple[Any, ...]] | None = None,
    pivot_px: tuple[Any, Any, Any] | None = None,
    along_time: bool = False,
) -> Measurement:
    """One pass of the chain (module docstring) over floats or arrays.

    Arguments:
        true_px: ``(u0, v0, u1, v1, u2, v2)`` [px]: the projected centroids, or the tracked
            ones (pixels mode).
        width, height: the frame [px]; a centroid outside ``[0, W) x [0, H)`` is not visible.
        mm_per_px: the crank-length scale.
        offsets_px: detected-centroid offsets ``(du1, dv1, du2, dv2, du3, dv3)`` [px] (the
            paper's names: P0, P1, P2 in order), added before px -> mm; None for none.
        found: per marker, whether the tracker found it (None: all found).
        undistort: maps the six measured image components to those of the ideal lens before
            px -> mm (None: an ideal lens). ``measured_px`` stays in image pixels.
        pivot_px: hold the fixed pivot: the state of :func:`hold_pivot` (sums of P0's measured
            ``u0, v0`` [px, ideal lens] and their count; :data:`NO_PIVOT` at the start of a run):
            a hidden P0 is replaced by the mean of its measured positions (``along_time``: the
            arrays are consecutive frames of one run). None: a hidden P0 hides the points.
    """
    u = list(true_px)
    vis = [in_frame(u[2 * i], u[2 * i + 1], width, height) for i in range(3)]
    if found is not None:
        vis = [v & f for v, f in zip(vis, found, strict=True)]
    if offsets_px is not None:
        u = [a + b for a, b in zip(u, offsets_px, strict=True)]
    # A marker seen in every frame (or env) hides nothing: skip its np.where.
    hide = [v if not isinstance(v, np.ndarray) or not v.all() else True for v in vis]
    measured = tuple(_hide(u[k], hide[k // 2]) for k in range(6))
    ideal = measured if undistort is None else undistort(measured)
    held = None
    if pivot_px is not None:
        ideal, held = hold_pivot(ideal, pivot_px, along_time=along_time)
    return Measurement(measured, tuple(vis), points_mm(ideal, mm_per_px), held)  # type: ignore[arg-type]


def stack_px(px: tuple[Any, ...]) -> np.ndarray:
    """Six pixel components of shape S -> one array of shape ``S + (3, 2)`` (P0, P1, P2)."""
    out = stack_components(px, -1)  # (u0, v0, u1, v1, u2, v2): rows P0..P2, columns u, v
    return out.reshape(out.shape[:-1] + (3, 2))


def unstack_px(px: Any) -> tuple[np.ndarray, ...]:
    """Inverse of :func:`stack_px`: ``(..., 3, 2)`` -> ``(u0, v0, u1, v1, u2, v2)``."""
    arr = np.asarray(px, dtype=float)
    if arr.ndim < 2 or arr.shape[-2:] != (3, 2):
        raise ValueError(
            f"pixel positions must have shape (..., 3, 2) for P0, P1, P2; got {arr.shape}"
        )
    return tuple(arr[..., i, j] for i in range(3) for j in range(2))


def px_to_points_mm(
    measured_px: Any, mm_per_px: float, *, hold_pivot_px: bool = False
) -> np.ndarray:
    """(..., 3, 2) measured P0, P1, P2 [px] -> (..., 4) ``[x1, y1, x2, y2]`` mm relative to P0.

    ``hold_pivot_px``: the rows are consecutive frames (n, 3, 2) of one run, and a hidden P0
    is held at the mean of its measured positions (:func:`held_points_mm`)."""
    if hold_pivot_px:
        return held_points_mm(measured_px, mm_per_px)[0]
    _check_scale(mm_per_px)
    return np.stack(points_mm(unstack_px(measured_px), mm_per_px), -1)


def held_points_mm(
    measured_px: Any, mm_per_px: float, pivot_px: tuple[Any, Any, Any] = NO_PIVOT
) -> tuple[np.ndarray, tuple[Any, Any, Any]]:
    """Consecutive frames (n, 3, 2) [px] of one run -> their (n, 4) points [mm] with a hidden
    P0 held at the mean of its measured positions (:func:`hold_pivot`), and the held pivot's
    state after them.

    ``pivot_px``: the state after the run's earlier frames (:data:`NO_PIVOT` at its start). A
    stream passes each call's state to the next, frame by frame, and gets the numbers that one
    call on the whole run gives (``vsensor watch`` and ``vsensor track``)."""
    _check_scale(mm_per_px)
    px, held = hold_pivot(unstack_px(measured_px), pivot_px, along_time=True)
    return np.stack(points_mm(px, mm_per_px), -1), held


def _check_scale(mm_per_px: float) -> None:
    if not (math.isfinite(mm_per_px) and mm_per_px > 0):
        raise ValueError(f"mm_per_px={mm_per_px!r} must be a positive scale")


def scale_from_revolution(p0_px: Any, p1_px: Any, crank_length_mm: float) -> float:
    """``mm_per_px = crank_length_mm / mean |P1 - P0|`` [mm/px] over crank samples.

    Arguments:
        p0_px: the crank pivot P0 [px], (2,) or one per sample (n, 2).
        p1_px: P1 [px] over (ideally) whole revolutions, (n, 2); NaN rows (lost markers) are
            ignored. Averaging over revolutions evens out the foreshortening of a tilted view.
        crank_length_mm: the crank length L [mm] as measured; passing ``L + dL`` scales every
            converted point by ``(L + dL) / L`` (the paper's crank-length error).

    Raises:
        ValueError: a non-positive length, fewer than 3 finite samples, or P1 on P0.
    """
    p1 = np.asarray(p1_px, dtype=float)
    if p1.ndim != 2 or p1.shape[1] != 2:
        raise ValueError(f"p1_px must have shape (n, 2); got {p1.shape}")
    p0 = np.asarray(p0_px, dtype=float)
    if p0.shape not in ((2,), p1.shape):
        raise ValueError(f"p0_px must have shape (2,) or {p1.shape}; got {p0.shape}")
    length = float(crank_length_mm)
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"crank_length_mm={crank_length_mm!r} must be a positive length")
    radius = np.linalg.norm(p1 - p0, axis=-1)
    radius = radius[np.isfinite(radius)]
    if radius.size < 3:
        raise ValueError(f"only {radius.size} finite P1 samples; a calibration needs at least 3")
    mean = float(radius.mean())
    if not mean > 0:
        raise ValueError("P1 coincides with P0 in every sample: the crank is not visible")
    return length / mean


def calibrate_mm_per_px(
    projection: PlaneProjection,
    mechanism: FourBarMechanism,
    assumed_crank_length_m: float | None = None,
) -> float:
    """The analytic calibration: :func:`scale_from_revolution` on the camera's projection of
    one crank revolution (:data:`CALIBRATION_SAMPLES` angles) and of P0, through an ideal lens
    (the chain converts undistorted centroids).

    ``assumed_crank_length_m`` is the length the calibration believes [m] (default the true
    one); the env's crank-length error source sets it to ``L + dL``.
    """
    length = mechanism.crank_length if assumed_crank_length_m is None else assumed_crank_length_m
    if not (np.isfinite(length) and length > 0):
        raise ValueError(f"assumed_crank_length_m={length!r} must be positive and finite")
    projection = projection.undistorted  # the scale converts undistorted centroids
    p1 = _calibration_revolution(mechanism)
    u1, v1 = projection(p1[:, 0], p1[:, 1])
    return scale_from_revolution(projection(0.0, 0.0), np.stack([u1, v1], -1), 1000.0 * length)


@lru_cache(maxsize=16)
def _calibration_revolution(mechanism: FourBarMechanism) -> np.ndarray:
    """P1 [m] at the calibration angles, read-only (every camera pose of an env reuses it)."""
    angles = np.linspace(0.0, 2.0 * np.pi, CALIBRATION_SAMPLES, endpoint=False)
    p1 = np.ascontiguousarray(moving_joints(mechanism, angles)[0])
    p1.flags.writeable = False
    return p1


def revolution_window(
    p0_px: Any, p1_px: Any, *, revolutions: float = 1.0
) -> tuple[np.ndarray, float]:
    """Frames of the first ``revolutions`` crank turn(s) in which P0 and P1 were both tracked.

    A turn ends where the unwrapped image angle of ``P1 - P0`` has moved by 2 pi. Returns the
    frame indices and the turns they cover (less than ``revolutions`` if the run is shorter).
    """
    if not (math.isfinite(revolutions) and revolutions > 0):
        raise ValueError(f"revolutions={revolutions!r} must be positive")
    p0 = np.asarray(p0_px, dtype=float)
    p1 = np.asarray(p1_px, dtype=float)
    ok = np.isfinite(p0).all(axis=1) & np.isfinite(p1).all(axis=1)
    idx = np.flatnonzero(ok)
    if idx.size < 2:
        return idx, 0.0
    d = p1[idx] - p0[idx]
    phi = np.unwrap(np.arctan2(-d[:, 1], d[:, 0]))
    turned = np.abs(phi - phi[0])
    done = np.flatnonzero(turned >= 2.0 * np.pi * revolutions)
    end = idx.size if done.size == 0 else done[0] + 1
    return idx[:end], float(turned[end - 1] / (2.0 * np.pi))
