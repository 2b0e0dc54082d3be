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

:func:`noise_weighted_confidence` folds the noise into the tracker's confidence, which the
sensors that take it (kalman, kalman-smoother, structured) turn into a marker variance
(``1 / c^2``): the least noisy marker keeps its confidence, a noisier one gets it times
``sigma_min / sigma_i``. It applies only where tracking noise is large enough to matter
(the noisiest marker above :data:`NOISE_FLOOR_PX`) and the markers differ by at least
:data:`MIN_NOISE_RATIO`: a sharp video's points and forces stay bit for bit those of the
sensors' own model.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["MIN_NOISE_RATIO", "NOISE_FLOOR_PX", "marker_noise_px", "noise_weighted_confidence"]

#: Order of the time difference and its gain on white noise's variance (binomial(8, 4)).
_ORDER, _GAIN = 4, 70.0
#: Fewest finite differences of each pair for an estimate.
_MIN_SAMPLES = 30
#: Per-marker noise std [px] the noisiest marker must exceed before the markers are weighted
#: apart (a clean render tracks at 0.03-0.07 px, H.264 at CRF 32 at 0.1-0.4 px). At 0.15 the
#: suite's JPEG video (0.05 / 0.15 / 0.12 px) was weighted too and went 0.38 -> 0.40 %: a
#: still P0 shows little frame-to-frame noise while its codec error is a steady offset.
NOISE_FLOOR_PX = 0.2
#: Ratio of the noisiest to the least noisy marker's std below which they count as alike.
MIN_NOISE_RATIO = 1.25


def _pair_variance(a: np.ndarray, b: np.ndarray) -> float:
    """Robust variance [px^2] of one coordinate's noise in ``a - b`` (n, 2), both markers'
    noise together; NaN with too few samples."""
    d = np.diff(a - b, n=_ORDER, axis=0)
    d = d[np.isfinite(d).all(axis=1)]
    if d.shape[0] < _MIN_SAMPLES:
        return float("nan")
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    return float(np.mean((1.4826 * mad) ** 2) / _GAIN)


def marker_noise_px(points_px: Any) -> np.ndarray | None:
    """(3,) each marker's centroid noise std per coordinate [px] from a run's consecutive
    tracked points (n, 3, 2) (NaN where lost), or None when a pair has fewer than 30 frames
    of 5 in a row."""
    px = np.asarray(points_px, dtype=float)
    if px.ndim != 3 or px.shape[1:] != (3, 2):
        raise ValueError(f"points_px must have shape (n, 3, 2), got {px.shape}")
    s01 = _pair_variance(px[:, 1], px[:, 0])
    s02 = _pair_variance(px[:, 2], px[:, 0])
    s12 = _pair_variance(px[:, 2], px[:, 1])
    if not np.isfinite([s01, s02, s12]).all():
        return None
    var = np.array([s01 + s02 - s12, s01 + s12 - s02, s02 + s12 - s01]) / 2.0
    # A pair's sampling error can make the split negative: no marker is noise-free.
    var = np.maximum(var, 0.05 * max(s01, s02, s12))
    return np.sqrt(var)


def noise_weighted_confidence(
    points_px: Any, confidence: Any
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(confidence, noise)``: the tracker's (n, 3) confidences with each marker's noise
    folded in (module docstring), and the (3,) noise [px] it used; the confidences as given
    (the same object) and None where the markers are not weighted apart."""
    conf = np.asarray(confidence, dtype=float)
    noise = marker_noise_px(points_px)
    if noise is None:
        return confidence, None
    top, least = float(noise.max()), float(noise.min())
    if top < NOISE_FLOOR_PX or top < MIN_NOISE_RATIO * least:
        return confidence, None
    factor = least / noise
    return np.where(conf > 0, conf * factor, 0.0), noise
