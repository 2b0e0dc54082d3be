"""Each marker's own tracking noise, read from the track, as a per-marker measurement weight.

The sensors weigh the three markers alike (one centroid noise, learnt from the data). A codec
can break that: libx264 chooses its motion vectors and modes from the luma alone, so a marker
of the bars' brightness (the green P1 on a grey bar: luma 149 on 149) is coded from motion
vectors that do not follow it and a coarse chroma residual. At CRF 32 its centroid scatters
0.41 px RMS per frame, twice P0's and P2's (0.20 and 0.21 px): the imaging suite's ``h264``
video. Given the same weight as the other two, P1's noise dominates the crank angle.

:func:`marker_noise_px` reads each marker's noise from the track itself. The 4th difference
in time of a point pair's separation removes the motion (a point at radius R turning at
omega moves R (omega dt)^4 in it: 0.04 px for a 60 px crank at 1.5 rev/s and 60 fps) and
keeps 70 times the sum of both markers' noise variances; the three pairs (P1 - P0, P2 - P0,
P2 - P1) give the three variances. Differences of pairs cancel a shaking camera's
translation. The robust spread (median absolute deviation) ignores glitches and occlusion
edges; gaps drop out (NaN).

:class:`MarkerNoiseWeights` folds the noise into the tracker's confidence, which the
sensors that take it (kalman, kalman-smoother, structured) turn into a marker variance
(``1 / c^2``): a marker noisier than the least noisy one by :data:`MIN_NOISE_RATIO`, beyond
the reading's sampling error, gets its confidence times ``sigma_min / sigma_i``; the others
keep theirs. It applies only where tracking noise is large enough to matter (the noisiest
marker above :data:`NOISE_FLOOR_PX`): a sharp video's points and forces stay bit for bit those
of the sensors' own model.

For a causal sensor the noise is read causally, frame by frame: every
:data:`NOISE_REFRESH_FRAMES` frames from the last :data:`NOISE_WINDOW_FRAMES` (the frame in hand
included), and that reading weighs the frames until the next one. ``vsensor watch`` does it on
the stream as it comes, ``vsensor track`` over the recording with the same code
(:func:`noise_weighted_confidence`), so the two give the same forces. An offline sensor
(kalman-smoother), which ``watch`` cannot run, has it read once over the whole recording.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

__all__ = [
    "MIN_NOISE_RATIO",
    "NOISE_FLOOR_PX",
    "NOISE_REFRESH_FRAMES",
    "NOISE_WINDOW_FRAMES",
    "MarkerNoiseWeights",
    "marker_noise_px",
    "noise_message",
    "noise_weighted_confidence",
]

#: Order of the time difference and its gain on white noise's variance (binomial(8, 4)).
_ORDER, _GAIN = 4, 70.0
#: Fewest finite differences of each pair for an estimate.
_MIN_SAMPLES = 30
#: Per-marker noise std [px] the noisiest marker must exceed before the markers are weighted
#: apart (a clean render tracks at 0.03-0.07 px, H.264 at CRF 32 at 0.1-0.4 px). At 0.15 the
#: suite's JPEG video (0.05 / 0.15 / 0.12 px) was weighted too and went 0.38 -> 0.40 %: a
#: still P0 shows little frame-to-frame noise while its codec error is a steady offset.
NOISE_FLOOR_PX = 0.2
#: A marker counts as noisier than the least noisy one, and is weighed apart, where its std
#: exceeds that one's by this ratio beyond the reading's sampling error (below).
MIN_NOISE_RATIO = 1.25
#: Relative standard error of a pair's variance read from N 4th differences (both coordinates
#: counted): 3.2 / sqrt(N), measured on white noise (neighbouring differences are correlated);
#: and the standard errors a marker's variance must clear. Without it, readings of markers
#: alike at 0.20 / 0.21 / 0.22 px weighed them apart in all 24 synthetic runs tried (1200
#: frames, 600-frame windows); with it in none, while a 0.40 px marker among 0.12 / 0.18 px
#: ones is weighed apart from frame 90 on.
_VARIANCE_SE, _SIGNIFICANCE = 3.2, 2.0
#: Frames between two readings of the noise, and the frames a reading uses (10 s at 60 fps: a
#: stream's cost per reading stays bounded, and a change of the light or codec is followed).
NOISE_REFRESH_FRAMES = 30
NOISE_WINDOW_FRAMES = 600


def _pair_variance(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """Robust variance [px^2] of one coordinate's noise in ``a - b`` (n, 2), both markers'
    noise together (NaN with too few samples), and the number of differences it is read from
    (both coordinates)."""
    d = np.diff(a - b, n=_ORDER, axis=0)
    d = d[np.isfinite(d).all(axis=1)]
    if d.shape[0] < _MIN_SAMPLES:
        return float("nan"), 0
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return float(np.mean((1.4826 * mad) ** 2) / _GAIN), 2 * d.shape[0]


def _marker_variances(points_px: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(3,) each marker's noise variance [px^2] and (3,) its standard error, or None."""
    px = np.asarray(points_px, dtype=float)
    if px.ndim != 3 or px.shape[1:] != (3, 2):
        raise ValueError(f"points_px must have shape (n, 3, 2), got {px.shape}")
    (s01, n01), (s02, n02), (s12, n12) = (
        _pair_variance(px[:, 1], px[:, 0]),
        _pair_variance(px[:, 2], px[:, 0]),
        _pair_variance(px[:, 2], px[:, 1]),
    )
    if not np.isfinite([s01, s02, s12]).all():
        return None
    var = np.array([s01 + s02 - s12, s01 + s12 - s02, s02 + s12 - s01]) / 2.0
    # A pair's sampling error can make the split negative: no marker is noise-free.
    var = np.maximum(var, 0.05 * max(s01, s02, s12))
    # Each marker's variance is half a signed sum of the three pairs'; the pairs' errors are
    # correlated through the marker they share (Gaussian: cov(s_ab, s_ac) ~ v_a^2), which
    # leaves var(v_a) ~ (2 v_a^2 + v_a (v_b + v_c) + v_b v_c) / 2 per unit of a pair's.
    b, c = var[[1, 0, 0]], var[[2, 2, 1]]
    spread = 2.0 * var**2 + var * (b + c) + b * c
    se = _VARIANCE_SE / np.sqrt(2.0 * min(n01, n02, n12)) * np.sqrt(spread)
    return var, se


def marker_noise_px(points_px: Any) -> np.ndarray | None:
    """(3,) each marker's centroid noise std per coordinate [px] from a run's consecutive
    tracked points (n, 3, 2) (NaN where lost), or None when a pair has fewer than 30 frames
    of 5 in a row."""
    read = _marker_variances(points_px)
    return None if read is None else np.sqrt(read[0])


def _noise_factor(read: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray | None:
    """(3,) each marker's weight: ``sigma_min / sigma_i`` for a marker noisier than the least
    noisy one beyond the reading's error, 1 for the others; None where the noise is below
    :data:`NOISE_FLOOR_PX` or no marker is noisier (module docstring)."""
    if read is None:
        return None
    var, se = read
    least = int(np.argmin(var))
    if np.sqrt(var.max()) < NOISE_FLOOR_PX:
        return None
    bound = MIN_NOISE_RATIO**2 * (var[least] + _SIGNIFICANCE * se[least])
    apart = var - _SIGNIFICANCE * se >= bound
    if not apart.any():
        return None
    return np.where(apart, np.sqrt(var[least] / var), 1.0)


class MarkerNoiseWeights:
    """Each marker's noise read causally from the points tracked so far, folded into the
    tracker's confidence frame by frame (module docstring); one per run, fed every frame in
    order (a frame with no points as NaN: gaps drop out)."""

    def __init__(self) -> None:
        self._points: deque[np.ndarray] = deque(maxlen=NOISE_WINDOW_FRAMES)
        self._frames = 0
        self._factor: np.ndarray | None = None
        #: (3,) the noise [px] of the last reading that weighed the markers apart.
        self.weighed_noise: np.ndarray | None = None
        #: The first frame weighed apart (None: none yet).
        self.first_frame: int | None = None

    def weigh(self, points_px: Any, confidence: Any) -> Any:
        """The confidence (3,) of this frame's markers (``points_px`` (3, 2), NaN where lost)
        with their noise folded in; ``confidence`` itself (the same object) while the markers
        count as alike."""
        px = np.asarray(points_px, dtype=float)
        if px.shape != (3, 2) or np.shape(confidence) != (3,):
            raise ValueError(
                f"points_px must have shape (3, 2) and confidence (3,) (P0, P1, P2), got "
                f"{px.shape} and {np.shape(confidence)}"
            )
        self._points.append(px)
        k, self._frames = self._frames, self._frames + 1
        if k and k % NOISE_REFRESH_FRAMES == 0:
            read = _marker_variances(np.array(self._points))
            self._factor = _noise_factor(read)
            if self._factor is not None:
                self.weighed_noise = np.sqrt(read[0])
        if self._factor is None:
            return confidence
        if self.first_frame is None:
            self.first_frame = k
        conf = np.asarray(confidence, dtype=float)
        return np.where(conf > 0, conf * self._factor, 0.0)


def noise_message(noise: Any) -> str:
    """What a run says when its markers are weighed apart with ``noise`` (3,) [px]."""
    named = ", ".join(f"P{i} {float(v):.2f}" for i, v in enumerate(noise))
    return (
        f"the markers are tracked with unequal noise ({named} px RMS); the sensor weighs each "
        "with its own"
    )


def noise_weighted_confidence(
    points_px: Any, confidence: Any, *, causal: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(confidence, noise)``: a run's (n, 3) tracker confidences with each marker's noise
    folded in, and the (3,) noise [px] of the last reading that weighed the markers apart; the
    confidences as given (the same object) and None where they are never weighed apart.

    ``causal`` (a causal sensor, which ``vsensor watch`` can run): read as
    :class:`MarkerNoiseWeights` reads a stream, frame by frame over the run's (n, 3, 2)
    points. Otherwise (an offline sensor, which needs the whole run anyway): one reading over
    the whole run weighs every frame, by the same rule."""
    n_points, n_conf = np.shape(points_px)[:1], np.shape(confidence)[:1]
    if n_points != n_conf:  # one weight per frame: not read from more or fewer points
        raise ValueError(
            f"points_px has {n_points[0] if n_points else 'no'} frames and confidence "
            f"{n_conf[0] if n_conf else 'no'}: give one row of each per frame"
        )
    if not causal:
        read = _marker_variances(points_px)
        factor = _noise_factor(read)
        if read is None or factor is None:
            return confidence, None
        conf = np.asarray(confidence, dtype=float)
        return np.where(conf > 0, conf * factor, 0.0), np.sqrt(read[0])
    weights = MarkerNoiseWeights()
    rows = [weights.weigh(p, c) for p, c in zip(np.asarray(points_px, float), confidence)]
    if weights.first_frame is None:
        return confidence, None
    return np.array([np.asarray(r, dtype=float) for r in rows]), weights.weighed_noise
