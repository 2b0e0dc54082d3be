"""HSV colour-segmentation tracking of the three markers.

This is the paper's computer-vision step (section 2.3, Figure 4c-d): find the centroids of
the markers at P0, P1 and P2 in each frame. Converting them to millimetres relative to P0
is the measurement chain's job (:mod:`vsensor_env.measurement.chain`).

Tracking, per marker:

1. A region of interest (ROI) around the predicted position: the caller's ``predicted_px``,
   else a constant-velocity extrapolation of the last two tracked positions, else none.
2. In the ROI, a pixel belongs to the marker when its hue is within ``hue_tol_deg`` of the
   marker's and its chroma, saturation and value pass the thresholds. Its weight is its
   **chroma** ``max(R, G, B) - min(R, G, B)`` (= S x V): for a saturated marker blended over a
   grey scene this is exactly the anti-aliased coverage, so the weighted centroid is sub-pixel
   accurate (about 0.02 px RMS on :mod:`vsensor_env.vision.render` frames) where a binary mask's
   moments would be quantised.
3. A blob that reaches the ROI's edge is re-measured once in a larger ROI centred on it.
4. Without a prediction, or when the ROI holds nothing, a full-frame search on a decimated
   frame (every ``search_stride``-th pixel) finds the largest blob of that colour, then step 2
   refines it.

A marker is reported **not visible (centroid NaN)** rather than measured wrongly when: no blob
is found; the blob touches the frame border (it may be cut off); its area is below
``min_area_ratio`` of the reference area (partly hidden); or its spread is too large for one
disc (two blobs of one colour in the ROI). The reference area is ``pi r^2`` from
``expected_radius_px`` if given, else learnt from the accepted detections (a running mean).

Coordinates follow :mod:`vsensor_env.vision.camera`: pixel centres at half-integers, u right,
v down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

__all__ = [
    "DEFAULT_COLORS",
    "MarkerColor",
    "MarkerTracker",
    "TrackResult",
    "tracker_colors",
]

# Hue in OpenCV's COLOR_RGB2HSV_FULL: 0..255 for 0..360 deg.
_HUE_UNITS_PER_DEG = 256.0 / 360.0


@dataclass(frozen=True)
class MarkerColor:
    """A marker's colour class (HSV thresholds in friendly units).

    Arguments:
        name: label used in messages.
        hue_deg: hue of the marker [deg, 0..360): 0 red, 120 green, 240 blue.
        hue_tol_deg: accepted hue distance [deg].
        min_chroma: least ``max(R,G,B) - min(R,G,B)`` [0..255]; rejects grey pixels and
            compression noise. Raise it for real video.
        min_saturation: least HSV saturation [0..1].
        min_value: least HSV value [0..255].
    """

    name: str
    hue_deg: float
    hue_tol_deg: float = 25.0
    min_chroma: float = 12.0
    min_saturation: float = 0.0
    min_value: float = 0.0

    def __post_init__(self) -> None:
        checks = (
            ("hue_deg", 0.0, 360.0),
            ("hue_tol_deg", 0.0, 180.0),
            ("min_chroma", 0.0, 255.0),
            ("min_saturation", 0.0, 1.0),
            ("min_value", 0.0, 255.0),
        )
        for attr, lo, hi in checks:
            value = getattr(self, attr)
            if not isinstance(value, (int, float)) or not lo <= float(value) <= hi:
                raise ValueError(
                    f"MarkerColor({self.name!r}).{attr}={value!r} must lie in [{lo}, {hi}]"
                )
        if self.hue_tol_deg <= 0:
            raise ValueError(f"MarkerColor({self.name!r}).hue_tol_deg must be positive")

    @classmethod
    def from_opencv_hsv_range(
        cls, name: str, lower: tuple[int, int, int], upper: tuple[int, int, int]
    ) -> MarkerColor:
        """From an ``cv2.inRange`` style range in OpenCV's 8-bit HSV (H 0..179, S, V 0..255).

        ``lower[0] > upper[0]`` means a range that wraps through 0 (red).
        """
        (h0, s0, v0), (h1, _, _) = lower, upper
        if not (0 <= h0 <= 179 and 0 <= h1 <= 179):
            raise ValueError(f"hues {h0}, {h1} must lie in OpenCV's 0..179")
        h0d, h1d = 2.0 * h0, 2.0 * h1
        width = (h1d - h0d) % 360.0
        centre = (h0d + width / 2.0) % 360.0
        return cls(
            name, centre, max(width / 2.0, 1.0), min_chroma=1.0,
            min_saturation=s0 / 255.0, min_value=float(v0),
        )  # fmt: skip


DEFAULT_COLORS: tuple[MarkerColor, ...] = (
    MarkerColor("P0", 0.0),
    MarkerColor("P1", 120.0),
    MarkerColor("P2", 240.0),
)


def tracker_colors(
    rgb_colors: Any, *, hue_tol_deg: float = 25.0, min_chroma: float = 12.0
) -> tuple[MarkerColor, ...]:
    """The three :class:`MarkerColor` of P0, P1, P2 for the renderer's RGB marker colours."""
    from vsensor_env.vision.markers import marker_rgb, rgb_hue_deg

    return tuple(
        MarkerColor(name, rgb_hue_deg(rgb), hue_tol_deg=hue_tol_deg, min_chroma=min_chroma)
        for name, rgb in zip(("P0", "P1", "P2"), marker_rgb(rgb_colors))
    )


@dataclass(frozen=True)
class TrackResult:
    """Outcome of :meth:`MarkerTracker.track` for P0, P1, P2.

    ``centroids`` (3, 2) [px, float; NaN where not visible], ``visible`` (3,) bool,
    ``area_px`` (3,) coverage-weighted blob areas [px^2] (NaN where none), ``method`` per marker:
    ``"roi"``, ``"search"`` (found by the full-frame search), or why it is lost: ``"missing"``,
    ``"border"``, ``"partial"``, ``"ambiguous"``.
    """

    centroids: np.ndarray
    visible: np.ndarray
    area_px: np.ndarray
    method: tuple[str, str, str]

    @property
    def lost(self) -> np.ndarray:
        return ~self.visible

    @property
    def all_visible(self) -> bool:
        return bool(self.visible.all())


@dataclass
class _Blob:
    centroid: np.ndarray
    area: float
    spread_ratio: float
    touches_roi: bool
    touches_frame: bool


@dataclass
class MarkerTracker:
    """Tracks three coloured markers frame by frame (see the module docstring).

    Arguments:
        colors: three :class:`MarkerColor` for P0, P1, P2.
        roi_half_size_px: half side of the square ROI [px]; grown to 2.5 marker radii.
        search_stride: decimation of the full-frame search; markers need a diameter of about
            two strides to be found (use 1 for tiny markers or noisy video).
        expected_radius_px: marker radius [px] for the area check; learnt when None.
        min_area_ratio: least area, relative to the reference, of a fully visible marker.
        max_spread_ratio: largest ratio of the blob's second moment to a disc's of equal area.
    """

    colors: tuple[MarkerColor, ...] = DEFAULT_COLORS
    roi_half_size_px: int = 40
    search_stride: int = 4
    expected_radius_px: float | None = None
    min_area_ratio: float = 0.6
    max_spread_ratio: float = 1.6
    _ref_area: list[float | None] = field(init=False, repr=False)
    _history: list[list[np.ndarray]] = field(init=False, repr=False)
    _luts: dict = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.colors = tuple(self.colors)
        if len(self.colors) != 3 or not all(isinstance(c, MarkerColor) for c in self.colors):
            raise ValueError(f"colors={self.colors!r} must be three MarkerColor (P0, P1, P2)")
        if int(self.roi_half_size_px) != self.roi_half_size_px or self.roi_half_size_px < 2:
            raise ValueError(f"roi_half_size_px={self.roi_half_size_px!r} must be an int >= 2")
        if int(self.search_stride) != self.search_stride or not 1 <= self.search_stride <= 16:
            raise ValueError(f"search_stride={self.search_stride!r} must be an int in 1..16")
        if self.expected_radius_px is not None and not self.expected_radius_px > 0:
            raise ValueError(f"expected_radius_px={self.expected_radius_px!r} must be positive")
        if not 0.0 <= self.min_area_ratio < 1.0:
            raise ValueError(f"min_area_ratio={self.min_area_ratio!r} must lie in [0, 1)")
        if not self.max_spread_ratio > 1.0:
            raise ValueError(f"max_spread_ratio={self.max_spread_ratio!r} must exceed 1")
        self.reset()

    def reset(self) -> None:
        """Forget the previous positions and the learnt areas."""
        ref = None if self.expected_radius_px is None else math.pi * self.expected_radius_px**2
        self._ref_area = [ref, ref, ref]
        self._history = [[], [], []]

    # ------------------------------------------------------------------ measurement
    def _hue_lut(self, color: MarkerColor) -> np.ndarray:
        lut = self._luts.get(color)
        if lut is None:
            hue = np.arange(256) / _HUE_UNITS_PER_DEG
            d = np.abs(hue - color.hue_deg) % 360.0
            d = np.minimum(d, 360.0 - d)
            lut = np.where(d <= color.hue_tol_deg, 255, 0).astype(np.uint8)
            self._luts[color] = lut
        return lut

    @staticmethod
    def _planes(rgb: np.ndarray, exact: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Chroma ``max - min`` (uint8) and HSV (OpenCV full-range hue) of an RGB array.

        ``exact=False`` takes chroma as S x V / 255 (off by up to 1 level): about 5x faster on
        large arrays, for the coarse search.
        """
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL)
        if exact:
            r, g, b = cv2.split(rgb)
            chroma = cv2.subtract(cv2.max(cv2.max(r, g), b), cv2.min(cv2.min(r, g), b))
        else:
            sat, val = cv2.extractChannel(hsv, 1), cv2.extractChannel(hsv, 2)
            chroma = cv2.multiply(sat, val, scale=1.0 / 255.0)
        return chroma, hsv

    def _gate_weights(self, planes: tuple[np.ndarray, np.ndarray], color: MarkerColor):
        """uint8 chroma weights of the pixels that belong to ``color`` (0 elsewhere).

        OpenCV element-wise calls throughout: numpy reductions over the 3-channel axis cost
        about ten times as much on ROI-sized arrays.
        """
        chroma, hsv = planes
        mask = cv2.LUT(cv2.extractChannel(hsv, 0), self._hue_lut(color))
        thr = math.ceil(color.min_chroma) - 1
        if thr >= 0:
            mask = cv2.bitwise_and(mask, cv2.threshold(chroma, thr, 255, cv2.THRESH_BINARY)[1])
        for channel, least in ((1, color.min_saturation * 255.0), (2, color.min_value)):
            if least > 0:
                ok = cv2.threshold(
                    cv2.extractChannel(hsv, channel), math.ceil(least) - 1, 255, cv2.THRESH_BINARY
                )[1]
                mask = cv2.bitwise_and(mask, ok)
        return cv2.bitwise_and(chroma, mask)

    def _measure(self, frame: np.ndarray, centre: np.ndarray, half: int, color) -> _Blob | None:
        h, w = frame.shape[:2]
        cu, cv = int(math.floor(centre[0])), int(math.floor(centre[1]))
        x0, x1 = max(0, cu - half), min(w, cu + half + 1)
        y0, y1 = max(0, cv - half), min(h, cv + half + 1)
        if x0 >= x1 or y0 >= y1:
            return None
        weights = self._gate_weights(self._planes(frame[y0:y1, x0:x1]), color)
        m = cv2.moments(weights)
        m00 = m["m00"]
        if m00 <= 0:
            return None
        cx, cy = m["m10"] / m00, m["m01"] / m00
        area = m00 / 255.0
        # Second moment relative to a uniform disc of the same area: A / (2 pi).
        spread = (m["mu20"] + m["mu02"]) / m00 / (area / (2.0 * math.pi))
        bx, by, bw, bh = cv2.boundingRect(weights)
        rx0, ry0, rx1, ry1 = x0 + bx, y0 + by, x0 + bx + bw - 1, y0 + by + bh - 1
        touches_roi = (
            (rx0 == x0 and x0 > 0)
            or (ry0 == y0 and y0 > 0)
            or (rx1 == x1 - 1 and x1 < w)
            or (ry1 == y1 - 1 and y1 < h)
        )
        touches_frame = rx0 == 0 or ry0 == 0 or rx1 == w - 1 or ry1 == h - 1
        # OpenCV's moments put pixel centres at integers; ours are at half-integers.
        centroid = np.array([x0 + cx + 0.5, y0 + cy + 0.5])
        return _Blob(centroid, area, spread, bool(touches_roi), bool(touches_frame))

    def _search(self, frame: np.ndarray, color: MarkerColor, cache: dict) -> np.ndarray | None:
        """Centre [px] of the largest blob of ``color`` in the decimated frame, or None."""
        if "planes" not in cache:
            h, w = frame.shape[:2]
            s = self.search_stride
            size = (max(1, w // s), max(1, h // s))
            # Nearest-neighbour decimation is ~0.1 ms (INTER_AREA ~2.6 ms, a strided copy 0.7).
            small = cv2.resize(frame, size, interpolation=cv2.INTER_NEAREST)
            cache["planes"] = self._planes(small, exact=False)
            cache["step"] = np.array([w / size[0], h / size[1]])
        weights = self._gate_weights(cache["planes"], color)
        if cv2.countNonZero(weights) == 0:
            return None  # connectedComponents costs ~0.7 ms even on an empty mask
        mask = cv2.compare(weights, 0, cv2.CMP_GT)
        n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            return None
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        return (cents[best] + 0.5) * cache["step"]

    def _half_size(self, i: int) -> int:
        half = self.roi_half_size_px
        if self._ref_area[i] is not None:
            half = max(half, int(math.ceil(2.5 * math.sqrt(self._ref_area[i] / math.pi))) + 2)
        return half

    def _predict(self, i: int) -> np.ndarray | None:
        hist = self._history[i]
        if not hist:
            return None
        if len(hist) == 1:
            return hist[-1]
        return 2.0 * hist[-1] - hist[-2]

    def _judge(self, i: int, blob: _Blob) -> str:
        if blob.touches_frame:
            return "border"
        if blob.spread_ratio > self.max_spread_ratio:
            return "ambiguous"
        ref = self._ref_area[i]
        if ref is not None and blob.area < self.min_area_ratio * ref:
            return "partial"
        return "ok"

    def _track_one(self, frame, i: int, predicted, cache: dict) -> tuple[_Blob | None, str]:
        color = self.colors[i]
        half = self._half_size(i)
        blob, method = None, "roi"
        if predicted is not None and np.all(np.isfinite(predicted)):
            blob = self._measure(frame, predicted, half, color)
        if blob is None:
            centre = self._search(frame, color, cache)
            if centre is None:
                return None, "missing"
            method = "search"
            blob = self._measure(frame, centre, half, color)
            if blob is None:
                return None, "missing"
        # A blob cut by the ROI: measure again, centred on it, in a ROI twice as large.
        if blob.touches_roi:
            blob = self._measure(frame, blob.centroid, 2 * half, color)
            if blob is None or blob.touches_roi:
                return blob, "ambiguous"
        return blob, method

    def track(self, frame_rgb: np.ndarray, predicted_px: Any = None) -> TrackResult:
        """Marker centroids in an (H, W, 3) uint8 RGB frame.

        Arguments:
            frame_rgb: the frame.
            predicted_px: optional (3, 2) predicted positions [px] (NaN rows: no prediction);
                by default extrapolated from the previous calls.
        """
        if (
            not isinstance(frame_rgb, np.ndarray)
            or frame_rgb.ndim != 3
            or frame_rgb.shape[2] != 3
            or frame_rgb.dtype != np.uint8
        ):
            got = getattr(frame_rgb, "shape", type(frame_rgb).__name__)
            raise ValueError(f"frame_rgb must be an (H, W, 3) uint8 RGB array; got {got}")
        if predicted_px is not None:
            pred = np.asarray(predicted_px, dtype=float)
            if pred.shape != (3, 2):
                raise ValueError(f"predicted_px must have shape (3, 2); got {pred.shape}")
        centroids = np.full((3, 2), np.nan)
        areas = np.full(3, np.nan)
        visible = np.zeros(3, bool)
        methods = []
        cache: dict = {}
        for i in range(3):
            guess = pred[i] if predicted_px is not None else self._predict(i)
            blob, method = self._track_one(frame_rgb, i, guess, cache)
            if blob is not None and method in ("roi", "search"):
                verdict = self._judge(i, blob)
                if verdict != "ok" and method == "roi":
                    # The ROI may hold a stray fragment while the marker is elsewhere.
                    other, how = self._track_one(frame_rgb, i, None, cache)
                    if other is not None and how == "search" and self._judge(i, other) == "ok":
                        blob, method, verdict = other, how, "ok"
                if verdict != "ok":
                    method = verdict
            if blob is not None:
                areas[i] = blob.area
            if method in ("roi", "search"):
                centroids[i] = blob.centroid
                visible[i] = True
                ref = self._ref_area[i]
                if self.expected_radius_px is None:
                    self._ref_area[i] = blob.area if ref is None else 0.9 * ref + 0.1 * blob.area
                self._history[i] = [*self._history[i][-1:], blob.centroid]
            else:
                self._history[i] = []
            methods.append(method)
        return TrackResult(centroids, visible, areas, tuple(methods))  # type: ignore[arg-type]
