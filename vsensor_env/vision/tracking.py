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

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import cv2
import numpy as np

__all__ = [
    "DEFAULT_COLORS",
    "ExposureFit",
    "FiducialTracker",
    "FootageTracker",
    "MarkerColor",
    "MarkerTracker",
    "TrackResult",
    "fit_exposure_fraction",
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
    ``"border"``, ``"partial"``, ``"ambiguous"`` (and, for :class:`FootageTracker`,
    ``"off-linkage"``: a blob where the marker cannot be, ``"unsure"``: below the least
    confidence). ``confidence`` (3,) in [0, 1]: how sure the tracker is of each centroid (0
    where lost; 1 for every visible marker of :class:`MarkerTracker`).
    """

    centroids: np.ndarray
    visible: np.ndarray
    area_px: np.ndarray
    method: tuple[str, str, str]
    confidence: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.confidence is None:
            object.__setattr__(self, "confidence", self.visible.astype(float))

    @property
    def lost(self) -> np.ndarray:
        return ~self.visible

    @property
    def all_visible(self) -> bool:
        return bool(self.visible.all())


@functools.lru_cache(maxsize=256)
def _hue_offsets(units: int) -> np.ndarray:
    """Signed hue distance [deg] of each OpenCV full-range hue value from ``units``."""
    return ((np.arange(256) - units + 128) % 256 - 128) / _HUE_UNITS_PER_DEG


def _check_frame(frame_rgb: Any, predicted_px: Any) -> np.ndarray | None:
    """The (3, 2) predicted positions (or None), after checking the frame's type."""
    if (
        not isinstance(frame_rgb, np.ndarray)
        or frame_rgb.ndim != 3
        or frame_rgb.shape[2] != 3
        or frame_rgb.dtype != np.uint8
    ):
        got = getattr(frame_rgb, "shape", type(frame_rgb).__name__)
        raise ValueError(f"frame_rgb must be an (H, W, 3) uint8 RGB array; got {got}")
    if predicted_px is None:
        return None
    pred = np.asarray(predicted_px, dtype=float)
    if pred.shape != (3, 2):
        raise ValueError(f"predicted_px must have shape (3, 2); got {pred.shape}")
    return pred


@dataclass
class _Blob:
    centroid: np.ndarray
    area: float
    spread_ratio: float
    touches_roi: bool
    touches_frame: bool
    hue_offset_deg: float = 0.0  # mean hue relative to the colour class (when measured)
    hue_var_deg2: float = 0.0  # the spread of its pixels' hues
    disc_spread: float = 1.0  # the spread ratio against its pixel count (shading-proof)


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
    #: Whether blobs get their mean hue measured (the colour model of FootageTracker uses it).
    _measure_hue: ClassVar[bool] = False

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
    def _balanced(self, rgb: np.ndarray) -> np.ndarray:
        """The pixels as the colour gates see them (a colour correction hook: none here)."""
        return rgb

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
        planes = self._planes(self._balanced(frame[y0:y1, x0:x1]))
        weights = self._select(self._gate_weights(planes, color), centre[0] - x0, centre[1] - y0)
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
        hue = self._blob_hue(planes[1], weights, color, m00) if self._measure_hue else (0.0, 0.0)
        # The same second moment against the disc of the blob's pixel count: unlike the
        # weighted area, that does not shrink when light falls off across the marker.
        moment = (m["mu20"] + m["mu02"]) / m00
        disc = moment / (max(cv2.countNonZero(weights), 1) / (2.0 * math.pi))
        return _Blob(centroid, area, spread, bool(touches_roi), bool(touches_frame), *hue, disc)

    def _select(self, weights: np.ndarray, u: float, v: float) -> np.ndarray:
        """The ROI weights the centroid is taken over (all of them here; ``u, v`` the
        predicted place in ROI pixels)."""
        return weights

    @staticmethod
    def _blob_hue(hsv: np.ndarray, weights: np.ndarray, color, m00: float):
        """Chroma-weighted mean [deg] and variance [deg^2] of a blob's pixel hues, relative to
        ``color``'s hue."""
        hist = np.bincount(
            cv2.extractChannel(hsv, 0).ravel(), weights=weights.ravel(), minlength=256
        )
        off = _hue_offsets(int(round(color.hue_deg * _HUE_UNITS_PER_DEG)) % 256)
        mean = float(hist @ off) / m00
        return mean, max(float(hist @ (off * off)) / m00 - mean * mean, 0.0)

    def _color(self, i: int) -> MarkerColor:
        """The colour class marker ``i`` is segmented with now."""
        return self.colors[i]

    def _search(self, frame: np.ndarray, i: int, cache: dict) -> np.ndarray | None:
        """Centre [px] of the largest blob of marker ``i``'s colour in the decimated frame."""
        stats, cents = self._components(frame, self._color(i), cache)
        if stats is None:
            return None
        best = int(np.argmax(stats[:, cv2.CC_STAT_AREA]))
        return (cents[best] + 0.5) * cache["step"]

    def _components(self, frame: np.ndarray, color: MarkerColor, cache: dict):
        """Stats and centroids (decimated px) of the blobs of ``color`` in the decimated
        frame (background row dropped), or ``(None, None)`` when there is none."""
        if "planes" not in cache:
            h, w = frame.shape[:2]
            s = self.search_stride
            size = (max(1, w // s), max(1, h // s))
            # Nearest-neighbour decimation is ~0.1 ms (INTER_AREA ~2.6 ms, a strided copy 0.7).
            small = cv2.resize(frame, size, interpolation=cv2.INTER_NEAREST)
            cache["small"] = small
            cache["planes"] = self._planes(self._balanced(small), exact=False)
            cache["step"] = np.array([w / size[0], h / size[1]])
        weights = self._gate_weights(cache["planes"], color)
        if cv2.countNonZero(weights) == 0:
            return None, None  # connectedComponents costs ~0.7 ms even on an empty mask
        mask = cv2.compare(weights, 0, cv2.CMP_GT)
        n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n <= 1:
            return None, None
        return stats[1:], cents[1:]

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
        color = self._color(i)
        half = self._half_size(i)
        blob, method = None, "roi"
        if predicted is not None and np.all(np.isfinite(predicted)):
            blob = self._measure(frame, predicted, half, color)
        if blob is None:
            centre = self._search(frame, i, cache)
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
        pred = _check_frame(frame_rgb, predicted_px)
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


# ====================================================================== real footage
#: Hue gate of a learnt colour model: the marker's mean hue +- (``_HUE_SIGMAS`` x its pixels'
#: hue std + ``_HUE_MARGIN_DEG``), at least ``_MIN_HUE_TOL_DEG``, at most the colour's own.
_HUE_SIGMAS = 2.5
_HUE_MARGIN_DEG = 8.0
_MIN_HUE_TOL_DEG = 15.0
#: Per-frame rates of the running colour model and white balance: slow light changes only.
_COLOR_RATE = 0.05
_BALANCE_RATE = 0.2
#: Where the white balance samples the bars (fractions of P0-P1 and P1-P2, clear of the
#: markers), the gains it allows, and gains treated as none (|g - 1| below).
_BAR_FRACTIONS = (0.3, 0.4, 0.5, 0.6, 0.7)
_GAIN_RANGE = (0.6, 1.6)
_BALANCE_DEADBAND = 0.03
#: Chroma floors (0..255) tried beside a colour's own ``min_chroma``: a scene of the
#: marker's hue is less saturated than the marker.
_CHROMA_LEVELS = (90.0, 150.0, 200.0)
#: Frames between two tries of a raised floor's way back down.
_FLOOR_RETRY_FRAMES = 30
#: Candidates per colour (and floor) the acquisition weighs, and what a disc-like blob is.
_CANDIDATES = 4
#: Largest share of the frame a marker's blob may cover at acquisition.
_MAX_MARKER_SHARE = 0.004
_MAX_ASPECT = 2.5
_MIN_FILL = 0.35
#: Accepted area of a searched blob relative to the marker's reference area.
_SEARCH_AREA_RANGE = (0.4, 2.5)
#: Spread ratio up to which a blob counts as a clean disc (blur widens it a little).
_CLEAN_SPREAD = 1.25
#: Accepted positions kept for the learnt geometry (P0's place, |P1 - P0|, |P2 - P1|).
_PIVOT_FRAMES = 15
_PROBE_FRAMES = 600
_LENGTH_FRAMES = 300
#: The exposure fit of colour discs (:meth:`FootageTracker.smear_moments`): the marker's mask
#: is grown by this many px and weighed by chroma without the chroma floor, so the faint ends
#: of a smear (a coverage below ``min_chroma`` over the marker's chroma) count too: with the
#: floor alone 1/60 s at 60 fps fitted about 13.6 ms, grown by 4 px 16.3 ms. The marker-frames
#: the fit takes the median over, and the least smear [px] (the median travel over a frame
#: times the fitted fraction) taken as a smear: the imaging suite's 16 sharp colour videos
#: show 0 to 1.6 px, other sharp clips up to 2.0 px (the codec's edges and the pixel grid; a
#: lossless clip 0.7 to 1.0 px), 1/240 s at 14 px a frame 3.7 px. A smear under 3 px lags
#: the centroid by under 1.5 px, which gave no confident wrong force.
_DISC_FIT_GROW_PX = 4
_DISC_FIT_SAMPLES = 32
_DISC_FIT_MIN_SMEAR_PX = 3.0
#: The blob area, relative to the marker's learnt one, of a blob the fit takes: a partly
#: hidden marker is smaller, one merged with a blob of its colour larger.
_DISC_FIT_AREA_RANGE = (0.8, 1.25)


@dataclass
class FootageTracker(MarkerTracker):
    """Tracks the three markers in real footage (cluttered scene, colour casts, compression).

    The measurement of a marker is :class:`MarkerTracker`'s (chroma-weighted sub-pixel
    centroid in a region of interest); around it:

    * **White balance.** After each frame, the gains that make the machine's bars grey (the
      pixels between the tracked markers, where greyish and lit) are blended into running
      gains, and every colour gate of the next frame sees the corrected pixels: a warm cast
      turns grey links orange, close to a red marker's hue, and this turns them grey again.
      Grey-world over the whole frame was tried and fails on a scene of one dominant colour
      (a brown photo came out blue). Gains within 3 % of 1 are none (a clean render).
    * **Colour model learnt from the footage.** Each marker's hue (the chroma-weighted mean of
      its pixels, and their spread) is learnt from its accepted detections with a running
      mean (rate ``_COLOR_RATE`` per frame: slow light changes are followed); the hue gate
      narrows from the colour's ``hue_tol_deg`` to the learnt mean +- (2.5 std + 8 deg), at
      least 15 deg (a narrower gate cuts the codec's smeared rim unevenly).
    * **Search gated by the linkage.** P0 is the fixed crank pivot: once its place is learnt
      (median of its last accepted positions) it is looked for there only, never elsewhere;
      P1 must lie at ``radius_band`` x the learnt median |P1 - P0| from P0 (the crank circle,
      an ellipse in an oblique view, lies in that band), P2 likewise from P1. A full-frame
      search only (re)acquires, and takes the candidate that passes these gates with the
      marker's size, not the largest blob. The first frame's acquisition picks the three blobs
      (one per colour) of most similar size whose distances fit ``coupler_to_crank``.
    * **Confidence.** Per marker and frame, in [0, 1]: the least of the geometric gate, the
      blob's shape (spread), its area against the learnt one, and its hue against the model.
      Below ``min_confidence`` the marker is reported lost ("unsure", or "off-linkage" when
      the gate refuses it), never as a confident wrong point.

    Arguments (beside :class:`MarkerTracker`'s):
        coupler_to_crank: the linkage's coupler length over its crank length (in the
            mechanism plane), for the acquisition; None: by blob size and shape only.
        white_balance: correct colour casts (above).
        learn_colors: learn each marker's hue from the footage (above).
        min_confidence: least confidence of a reported marker.
        pivot_gate: how far P0 may stray from its learnt place [crank radii] (camera shake).
        radius_band: accepted |P1 - P0| and |P2 - P1| relative to their learnt medians.
    """

    coupler_to_crank: float | None = None
    white_balance: bool = False
    learn_colors: bool = True
    min_confidence: float = 0.5
    pivot_gate: float = 0.25
    radius_band: tuple[float, float] = (0.6, 1.6)
    _measure_hue: ClassVar[bool] = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.coupler_to_crank is not None and not (
            math.isfinite(self.coupler_to_crank) and self.coupler_to_crank > 0
        ):
            raise ValueError(f"coupler_to_crank={self.coupler_to_crank!r} must be positive")
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ValueError(f"min_confidence={self.min_confidence!r} must lie in [0, 1]")
        if not self.pivot_gate > 0:
            raise ValueError(f"pivot_gate={self.pivot_gate!r} must be positive")
        lo, hi = self.radius_band
        if not 0 < lo < 1 < hi:
            raise ValueError(f"radius_band={self.radius_band!r} must be (lo, hi), 0 < lo < 1 < hi")

    def reset(self) -> None:
        """Forget the previous positions, the learnt areas, colours, geometry and balance."""
        super().reset()
        self._gains: np.ndarray | None = None
        self._gain_scalar: tuple[float, ...] | None = None
        self._models: list[tuple[float, float] | None] = [None, None, None]
        self._learnt: list[MarkerColor] = list(self.colors)
        self._floors = [float(c.min_chroma) for c in self.colors]
        self._floor_age = [0, 0, 0]
        self._home: np.ndarray | None = None
        self._pivot_fixed = False
        self._probe: list[np.ndarray] = []
        self._turn, self._last_angle = 0.0, None
        self._pivots: list[np.ndarray] = []
        self._lengths: tuple[list[float], list[float]] = ([], [])
        self._medians: list[float | None] = [None, None]
        self._length_updates = [0, 0]

    # ------------------------------------------------------------------ colour
    @property
    def gains(self) -> np.ndarray:
        """The white-balance gains now applied to the frame's three channels."""
        return np.ones(3) if self._gains is None else self._gains.copy()

    def _balanced(self, rgb: np.ndarray) -> np.ndarray:
        if self._gain_scalar is None:
            return rgb
        return cv2.multiply(rgb, self._gain_scalar)

    def _update_white_balance(self, frame: np.ndarray, found: list) -> None:
        """Blend in the gains that make the machine's bars grey: the pixels on the lines
        P0-P1 and P1-P2 between the markers (a scene's own colours say nothing of the light:
        grey-world on a brown photo turns it blue). Frames without all three are skipped."""
        if any(p is None for p in found):
            return
        h, w = frame.shape[:2]
        t = np.asarray(_BAR_FRACTIONS)[:, None]
        pts = np.vstack([found[a] + t * (found[b] - found[a]) for a, b in ((0, 1), (1, 2))])
        u = np.clip(pts[:, 0].astype(int), 0, w - 1)
        v = np.clip(pts[:, 1].astype(int), 0, h - 1)
        px = frame[v, u].astype(np.float64)
        hi, lo = px.max(axis=1), px.min(axis=1)
        # Greyish and lit: a bar painted in a colour, or in shadow, is no reference.
        usable = (hi >= 48) & (hi < 250) & (hi - lo <= 0.5 * hi)
        if usable.sum() < 4:
            return
        means = px[usable].mean(axis=0)
        gains = np.clip(means.mean() / means, *_GAIN_RANGE)
        if self._gains is not None:
            gains = (1.0 - _BALANCE_RATE) * self._gains + _BALANCE_RATE * gains
        self._gains = gains
        still = np.abs(gains - 1.0).max() < _BALANCE_DEADBAND
        self._gain_scalar = None if still else (*(float(g) for g in gains), 0.0)

    def _color(self, i: int) -> MarkerColor:
        return self._learnt[i]

    def _model_color(self, i: int) -> MarkerColor:
        base, model = self.colors[i], self._models[i]
        floor = {"min_chroma": self._floors[i]}
        if model is None:
            return replace(base, **floor) if floor["min_chroma"] != base.min_chroma else base
        hue, var = model
        tol = _HUE_SIGMAS * math.sqrt(var) + _HUE_MARGIN_DEG
        tol = min(base.hue_tol_deg, max(_MIN_HUE_TOL_DEG, tol))
        return replace(base, hue_deg=float(round(hue) % 360), hue_tol_deg=float(round(tol)),
                       **floor)  # fmt: skip

    def _set_floor(self, i: int, floor: float) -> None:
        self._floors[i] = float(floor)
        self._learnt[i] = self._model_color(i)

    def _floor_levels(self, i: int) -> list[float]:
        """The chroma floors to try when marker ``i`` is not measured well at its own: higher
        ones first (a background of the marker's hue, less saturated), then lower ones (the
        light has dimmed)."""
        levels = sorted({float(self.colors[i].min_chroma), *_CHROMA_LEVELS})
        now = self._floors[i]
        return [v for v in levels if v > now] + [v for v in reversed(levels) if v < now]

    def _learn_color(self, i: int, color: MarkerColor, blob: _Blob) -> None:
        hue = color.hue_deg + blob.hue_offset_deg
        model = self._models[i]
        if model is None:
            self._models[i] = (hue % 360.0, blob.hue_var_deg2)
        else:
            mean, var = model
            d = (hue - mean + 180.0) % 360.0 - 180.0
            rate = _COLOR_RATE
            var = (1 - rate) * var + rate * blob.hue_var_deg2
            self._models[i] = ((mean + rate * d) % 360.0, var)
        self._learnt[i] = self._model_color(i)

    def learnt_colors(self) -> tuple[MarkerColor, ...]:
        """The colour classes the tracker segments with now (the learnt hue and gate, the
        chroma floor): what ``vsensor calibrate-markers`` saves."""
        return tuple(self._learnt)

    # ------------------------------------------------------------------ geometry
    def _pivot_home(self) -> np.ndarray | None:
        """P0's learnt place, once it has proved fixed (None before)."""
        return self._home if self._pivot_fixed else None

    def _gate(self, i: int, centre: np.ndarray, found: list) -> float:
        """1 where marker ``i`` may be at ``centre`` given the linkage, 0 where it cannot."""
        crank = self._medians[0]
        if i == 0:
            home = self._pivot_home()
            if home is None or crank is None:
                return 1.0
            d = math.hypot(*(centre - home)) / (self.pivot_gate * crank)
            return min(1.0, max(0.0, 2.0 - 2.0 * d))  # 1 within half the gate, 0 outside it
        ref = found[i - 1]
        if ref is None and i == 1:
            ref = self._pivot_home()
        # Gates learnt from the video itself, never from the linkage: with swapped colours
        # the markers must still be tracked, for the geometry check to refuse them.
        length, (lo, hi) = self._medians[i - 1], self.radius_band
        if ref is None or length is None:
            return 1.0
        ratio = math.hypot(*(centre - ref)) / length
        return 1.0 if lo <= ratio <= hi else 0.0

    def _probe_pivot(self, centre: np.ndarray) -> None:
        """Probation: P0 is gated to its place only once it has kept still there while the
        crank turned half a revolution (with swapped colours the "P0" marker moves, if only
        slowly at the end of a rocker's swing, and the geometry check must see that)."""
        if self._pivot_fixed:
            return
        self._probe = [*self._probe[-(_PROBE_FRAMES - 1) :], centre]
        crank = self._medians[0]
        if crank is None:
            return
        probe = np.asarray(self._probe)
        if np.abs(probe - np.median(probe, axis=0)).max() > 0.5 * self.pivot_gate * crank:
            self._probe, self._turn, self._last_angle = [centre], 0.0, None

    def _learn_geometry(self, i: int, centre: np.ndarray, found: list) -> None:
        if i == 0:
            self._pivots = [*self._pivots[-(_PIVOT_FRAMES - 1) :], centre]
            if len(self._pivots) >= 3:
                self._home = np.median(self._pivots, axis=0)
            self._probe_pivot(centre)
            return
        if i == 1 and found[0] is not None and not self._pivot_fixed:
            angle = math.atan2(centre[1] - found[0][1], centre[0] - found[0][0])
            if self._last_angle is not None:
                self._turn += abs((angle - self._last_angle + math.pi) % (2 * math.pi) - math.pi)
            self._last_angle = angle
            if self._turn >= math.pi and len(self._probe) >= _PIVOT_FRAMES:
                self._pivot_fixed = True
        if found[i - 1] is None:
            return
        lengths = self._lengths[i - 1]
        d = centre - found[i - 1]
        lengths.append(math.hypot(d[0], d[1]))
        if len(lengths) > _LENGTH_FRAMES:
            del lengths[0]
        self._length_updates[i - 1] += 1
        if len(lengths) >= 3 and (len(lengths) < 30 or self._length_updates[i - 1] % 8 == 0):
            self._medians[i - 1] = float(np.median(lengths))  # every 8th frame: it moves slowly

    # ------------------------------------------------------------------ search
    def _candidates(self, frame: np.ndarray, i: int, cache: dict, color=None):
        """Disc-like blobs of marker ``i``'s colour: (centres [px], areas [px^2])."""
        stats, cents = self._components(frame, color or self._color(i), cache)
        if stats is None:
            return np.empty((0, 2)), np.empty(0)
        step = cache["step"]
        w, h = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
        area = stats[:, cv2.CC_STAT_AREA].astype(float)
        aspect = np.maximum(w, h) / np.maximum(np.minimum(w, h), 1)
        tiny = np.maximum(w, h) <= 2
        disc = tiny | ((aspect <= _MAX_ASPECT) & (area >= _MIN_FILL * w * h))
        return (cents[disc] + 0.5) * step, area[disc] * step[0] * step[1]

    def _search(self, frame: np.ndarray, i: int, cache: dict) -> np.ndarray | None:
        """The candidate of marker ``i``'s colour that the linkage allows, of the marker's
        size (the largest while no size is learnt), or None."""
        centres, areas = self._candidates(frame, i, cache)
        ref = self._ref_area[i]
        if ref is None:  # the markers are discs of one size: another's area will do
            known = [a for a in self._ref_area if a is not None]
            ref = float(np.mean(known)) if known else None
        best, best_cost = None, math.inf
        for centre, area in zip(centres, areas):
            if ref is not None and not (
                _SEARCH_AREA_RANGE[0] <= area / ref <= _SEARCH_AREA_RANGE[1]
            ):
                continue
            if self._gate(i, centre, cache["found"]) <= 0.0:
                continue
            cost = -area if ref is None else abs(math.log(area / ref))
            if cost < best_cost:
                best, best_cost = centre, cost
        return best

    def _acquire(self, frame: np.ndarray, cache: dict) -> list:
        """Seeds for P0, P1, P2 (None where no blob): the candidates (one per colour) of most
        alike size whose distances fit the linkage."""
        from itertools import product

        options = []
        largest = _MAX_MARKER_SHARE * frame.shape[0] * frame.shape[1]
        for i in range(3):
            found = []
            for floor in [self._floors[i], *self._floor_levels(i)]:
                color = replace(self._color(i), min_chroma=floor)
                centres, areas = self._candidates(frame, i, cache, color)
                keep = np.flatnonzero(areas <= largest)
                top = keep[np.argsort(-areas[keep])][:_CANDIDATES]
                found += [(centres[k], areas[k], floor) for k in top]
            options.append(found or [None])
        best, best_cost = [None, None, None], math.inf
        for combo in product(*options):
            cost = self._acquisition_cost(combo)
            if cost < best_cost:
                best, best_cost = combo, cost
        for i, choice in enumerate(best):
            if choice is not None:
                self._set_floor(i, choice[2])
        return [None if c is None else c[0] for c in best]

    def _acquisition_cost(self, combo: tuple) -> float:
        seen = [c for c in combo if c is not None]
        if not seen:
            return math.inf
        logs = np.log([c[1] for c in seen])
        cost = float(np.abs(logs - logs.mean()).sum()) + 5.0 * (3 - len(seen))
        cost += 0.002 * sum(c[2] for c in seen)  # of the same blobs, those at the lowest floor
        p0, p1, p2 = combo
        if p0 is not None and p1 is not None:
            crank = float(np.linalg.norm(p1[0] - p0[0]))
            if crank < 3.0 * math.sqrt(p0[1] / math.pi):
                cost += 10.0  # the markers would overlap
            if p2 is not None and self.coupler_to_crank is not None and crank > 0:
                coupler = float(np.linalg.norm(p2[0] - p1[0]))
                cost += abs(math.log(max(coupler, 1e-9) / crank / self.coupler_to_crank))
        return cost

    # ------------------------------------------------------------------ per frame
    def _track_one(self, frame, i: int, predicted, cache: dict) -> tuple[_Blob | None, str]:
        """As :class:`MarkerTracker`'s; a marker not measured well at its chroma floor is
        measured again at the other floors, and the first that measures it well is kept."""
        base = float(self.colors[i].min_chroma)
        self._floor_age[i] += 1
        if self._floors[i] > base and self._floor_age[i] % _FLOOR_RETRY_FRAMES == 0:
            # Back to the colour's own floor when it measures well again (finer rims).
            now = self._floors[i]
            self._set_floor(i, base)
            blob, method = super()._track_one(frame, i, predicted, cache)
            if self._measured_well(i, blob, method):
                return blob, method
            self._set_floor(i, now)
        blob, method = super()._track_one(frame, i, predicted, cache)
        if self._measured_well(i, blob, method):
            return blob, method
        now = self._floors[i]
        for floor in self._floor_levels(i):
            self._set_floor(i, floor)
            other, how = super()._track_one(frame, i, predicted, cache)
            if self._measured_well(i, other, how):
                return other, how
        self._set_floor(i, now)
        return blob, method

    def _measured_well(self, i: int, blob: _Blob | None, method: str) -> bool:
        if blob is None or method not in ("roi", "search") or self._judge(i, blob) != "ok":
            return False
        ref = self._ref_area[i]
        return ref is None or blob.area <= _SEARCH_AREA_RANGE[1] * ref

    def _select(self, weights: np.ndarray, u: float, v: float) -> np.ndarray:
        """Only the blob nearest the predicted place: a marker-coloured object beside the
        marker, in the same region of interest, is not averaged into it."""
        if cv2.countNonZero(weights) == 0:
            return weights
        n, labels, stats, cents = cv2.connectedComponentsWithStats(
            cv2.compare(weights, 0, cv2.CMP_GT), connectivity=8
        )
        if n <= 2:
            return weights
        d = np.hypot(cents[1:, 0] + 0.5 - u, cents[1:, 1] + 0.5 - v)
        # Among blobs that are not specks (a tenth of the largest), the nearest.
        big = stats[1:, cv2.CC_STAT_AREA] >= 0.1 * stats[1:, cv2.CC_STAT_AREA].max()
        keep = 1 + int(np.argmin(np.where(big, d, np.inf)))
        return cv2.bitwise_and(weights, cv2.compare(labels, keep, cv2.CMP_EQ))

    def _judge(self, i: int, blob: _Blob) -> str:
        # A marker shaded by a lamp on one side weighs its dim half less: judge its shape by
        # its pixels, not its weights.
        return super()._judge(i, replace(blob, spread_ratio=blob.disc_spread))

    def _confidence(self, i: int, blob: _Blob, color: MarkerColor, found: list) -> float:
        gate = self._gate(i, blob.centroid, found)
        top = self.max_spread_ratio
        shape = (top - blob.disc_spread) / (top - _CLEAN_SPREAD)
        ref = self._ref_area[i]
        size = 1.0
        if ref is not None:
            ratio = blob.area / ref
            size = min((ratio - self.min_area_ratio) / (0.85 - self.min_area_ratio), 3.0 - ratio)
        hue = 2.0 - 2.0 * abs(blob.hue_offset_deg) / color.hue_tol_deg
        return float(min(1.0, max(0.0, min(gate, shape, size, hue))))

    def _guess(self, i: int, seeds: list | None) -> np.ndarray | None:
        if i == 0:
            home = self._pivot_home()
            if home is not None:
                return home
        guess = self._predict(i)
        if guess is None and seeds is not None:
            guess = seeds[i]
        return guess

    def _verdict(self, i: int, blob: _Blob, found: list) -> tuple[str, float]:
        verdict = self._judge(i, blob)
        if verdict != "ok":
            return verdict, 0.0
        conf = self._confidence(i, blob, self._color(i), found)
        if conf >= self.min_confidence:
            return "ok", conf
        return ("off-linkage" if self._gate(i, blob.centroid, found) <= 0 else "unsure"), conf

    def track(self, frame_rgb: np.ndarray, predicted_px: Any = None) -> TrackResult:
        """Marker centroids and confidences in an (H, W, 3) uint8 RGB frame (class docstring).

        Arguments:
            frame_rgb: the frame.
            predicted_px: optional (3, 2) predicted positions [px] (NaN rows: none).
        """
        pred = _check_frame(frame_rgb, predicted_px)
        found: list = [None, None, None]
        cache: dict = {"found": found}
        seeds = None
        if pred is None and not any(self._history):
            seeds = self._acquire(frame_rgb, cache)
        centroids = np.full((3, 2), np.nan)
        areas, confidence = np.full(3, np.nan), np.zeros(3)
        visible = np.zeros(3, bool)
        methods = []
        for i in range(3):
            guess = pred[i] if pred is not None else self._guess(i, seeds)
            color = self._color(i)
            blob, method = self._track_one(frame_rgb, i, guess, cache)
            conf = 0.0
            if blob is not None and method in ("roi", "search"):
                verdict, conf = self._verdict(i, blob, found)
                if verdict != "ok" and method == "roi":
                    # The ROI may hold something else (a fragment, a distractor): search.
                    other, how = self._track_one(frame_rgb, i, None, cache)
                    if other is not None and how == "search":
                        v2, c2 = self._verdict(i, other, found)
                        if v2 == "ok":
                            blob, method, verdict, conf = other, how, v2, c2
                if verdict != "ok":
                    method, conf = verdict, 0.0
            if blob is not None:
                areas[i] = blob.area
            if method in ("roi", "search"):
                centroids[i], visible[i], confidence[i] = blob.centroid, True, conf
                self._accept(i, blob, color, found)
                found[i] = blob.centroid
            else:
                self._history[i] = []
            methods.append(method)
        if self.white_balance:
            self._update_white_balance(frame_rgb, found)
        return TrackResult(centroids, visible, areas, tuple(methods), confidence)  # type: ignore[arg-type]

    def smear_moments(self, frame_rgb: np.ndarray) -> list[tuple[float, float]]:
        """After :meth:`track` of ``frame_rgb``: ``(excess, travel)`` for each marker accepted
        in it and in the frame before that moved at least ``_FIT_MIN_TRAVEL_PX`` between them
        (``travel`` [px]), its blob whole (clear of its region's and the frame's edges, of
        the learnt area: not clipped, not merged with another blob). ``excess`` [px^2] is
        the blob's chroma-weighted second moment along that motion less the one across it:
        a disc of radius r smeared over a straight path of length L has r^2 / 4 + L^2 / 12
        along it and r^2 / 4 across, so ``excess = L^2 / 12``. What
        :func:`fit_exposure_fraction` takes the median of for colour discs."""
        out = []
        for i in range(3):
            hist = self._history[i]
            if len(hist) < 2 or self._ref_area[i] is None:
                continue
            motion = hist[-1] - hist[-2]
            travel = float(np.hypot(*motion))
            if travel < _FIT_MIN_TRAVEL_PX:
                continue
            cov = self._smear_covariance(frame_rgb, i, hist[-1])
            if cov is not None:
                along = motion / travel
                across = np.array([-along[1], along[0]])
                out.append((float(along @ cov @ along - across @ cov @ across), travel))
        return out

    def _smear_covariance(self, frame: np.ndarray, i: int, centre: np.ndarray):
        """The (2, 2) chroma-weighted covariance [px^2] of marker ``i``'s blob at ``centre``
        over its mask grown by ``_DISC_FIT_GROW_PX`` without the chroma floor (the faint ends
        of a smear), or None where it is clipped or its area is not the marker's."""
        h, w = frame.shape[:2]
        half = self._half_size(i)
        cu, cv = int(math.floor(centre[0])), int(math.floor(centre[1]))
        x0, x1 = max(0, cu - half), min(w, cu + half + 1)
        y0, y1 = max(0, cv - half), min(h, cv + half + 1)
        if x1 - x0 < 2 * half + 1 or y1 - y0 < 2 * half + 1:
            return None  # too near the frame's edge for the whole blob and its rim
        color = self._color(i)
        planes = self._planes(self._balanced(frame[y0:y1, x0:x1]))
        gated = self._select(self._gate_weights(planes, color), centre[0] - x0, centre[1] - y0)
        area = cv2.moments(gated)["m00"] / 255.0
        if not _DISC_FIT_AREA_RANGE[0] <= area / self._ref_area[i] <= _DISC_FIT_AREA_RANGE[1]:
            return None
        size = 2 * _DISC_FIT_GROW_PX + 1
        mask = cv2.dilate(cv2.compare(gated, 0, cv2.CMP_GT), np.ones((size, size), np.uint8))
        bx, by, bw, bh = cv2.boundingRect(mask)
        if bx == 0 or by == 0 or bx + bw == x1 - x0 or by + bh == y1 - y0:
            return None  # the grown mask reaches the region's edge: clipped or merged
        faint = replace(color, min_chroma=0.0, min_saturation=0.0, min_value=0.0)
        m = cv2.moments(cv2.bitwise_and(self._gate_weights(planes, faint), mask))
        if m["m00"] <= 0:
            return None
        return np.array([[m["mu20"], m["mu11"]], [m["mu11"], m["mu02"]]]) / m["m00"]

    def _accept(self, i: int, blob: _Blob, color: MarkerColor, found: list) -> None:
        ref = self._ref_area[i]
        if self.expected_radius_px is None:
            self._ref_area[i] = blob.area if ref is None else 0.9 * ref + 0.1 * blob.area
        self._history[i] = [*self._history[i][-1:], blob.centroid]
        if self.learn_colors:
            self._learn_color(i, color, blob)
        self._learn_geometry(i, blob.centroid, found)


# ====================================================================== printed fiducials
#: Side of the region of interest a fiducial is looked for in, in marker sides.
_FIDUCIAL_ROI_SIDES = 2.5
#: Template pixels per marker cell (the printed pattern the refinement aligns).
_TEMPLATE_PX_PER_CELL = 8
#: Smoothing [image px, Gaussian sigma] of the template for the fine alignment (a camera's
#: pixel integrates light over its area) and of both images for the coarse one (a wider
#: basin from a prediction alone).
_FINE_SIGMA_PX, _COARSE_SIGMA_PX = 0.35, 1.5
#: ECC correlation of the aligned pattern that gives full confidence, and none; a marker
#: below confidence 0.5 (halfway) is reported lost.
_RHO_FULL, _RHO_NONE = 0.9, 0.5
#: Frames in a row a marker may be lost (neither detected nor aligned: no pose) with its
#: pose still extrapolated to the next one: ``_predict`` reaches up to this plus one frames
#: past the last pose, so a marker is aligned from its extrapolated pose on up to 3 frames.
_MAX_PREDICTED_FRAMES = 2
#: Accepted size of a found marker relative to the learnt side, and the largest ratio of its
#: diagonals (a square seen obliquely stays within it).
_SIDE_RANGE = (0.8, 1.25)
_MAX_DIAGONAL_RATIO = 1.3
#: Largest shift [marker sides] and turn [rad] of an aligned pose from where it started.
_MAX_SHIFT_SIDES, _MAX_TURN_RAD = 0.5, 0.35
#: The search of a marker the detector missed and its extrapolated pose did not find: turns
#: of its last pose [rad] (each way, per frame since, at most three frames' worth) in steps,
#: and shifts up to ``_SEARCH_SIDES`` marker sides, scored by normalised correlation; the
#: least score a candidate needs before it is aligned.
_SEARCH_TURN_RAD, _SEARCH_STEP_RAD, _SEARCH_SIDES = 0.45, 0.06, 1.25
_MIN_SEARCH_SCORE = 0.5
#: The least alignment correlation of the sharp pattern on a square the detector found but
#: could not decode, for a marker never seen yet (or lost) to be taken from it, and by how
#: much it must beat the other markers' patterns on the same square (which marker it is).
_RHO_ACQUIRE, _RHO_MARGIN = 0.75, 0.05
#: Undecoded squares tried per marker and frame (the nearest to the learnt size first).
_MAX_CANDIDATES = 8
#: The crank marker's search on its circle about P0 (``crank_sides``): the radial slack
#: [marker sides] each way, the smears tried (arc the marker travels over the exposure
#: [marker sides]: a fast crank's speed is not known before it is found), and the best
#: places (distinct turns or orientations) aligned.
_ORBIT_SLACK_SIDES = 0.3
_ORBIT_SMEARS_SIDES = (0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0)
_ORBIT_PLACES = 4
#: The exposure fit (:func:`fit_exposure_fraction`): the exposure fractions tried, the least
#: travel [px] over a frame of a marker's corners for its smear to tell them apart (a
#: step of 0.2 smears it 1 px more), the marker-frames it averages, and by how much the
#: best smeared pattern's mean correlation must beat the sharp one's for the markers to be
#: taken as smeared (on the imaging suite's six sharp ArUco videos the best smear's gain is
#: -0.031 to +0.004, the phone video's defocus and vibration the most; 1/120 s gives 0.045).
_FIT_FRACTIONS = tuple(k / 5.0 for k in range(6))
_FIT_MIN_TRAVEL_PX = 5.0
_FIT_SAMPLES = 8
_FIT_MIN_GAIN = 0.02
#: Frames without P1 that skip the search on its circle after one that found nothing: a
#: search costs several frames' tracking (about 30 ms on a sharp 1120 x 600 frame, 150 ms
#: with the smeared patterns), too much to pay on every frame P1 is hidden.
_ORBIT_RETRY_FRAMES = 10


def _homogeneous(g: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (n, 2) mapped by the 3 x 3 homography ``g``."""
    q = pts @ g[:, :2].T + g[:, 2]
    return q[:, :2] / q[:, 2:3]


def _translation(x: float, y: float) -> np.ndarray:
    return np.array([[1.0, 0.0, x], [0.0, 1.0, y], [0.0, 0.0, 1.0]])


def _rotation_about(centre: np.ndarray, angle: float) -> np.ndarray:
    """The image motion (3 x 3) turning by ``angle`` [rad, image axes] about ``centre``."""
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return _translation(*centre) @ rot @ _translation(*(-centre))


def _orbit_pose(pattern: Any, pivot: np.ndarray, radius: float, turn: float, quarter: int):
    """The template-to-image homography of a marker of ``pattern`` centred at ``radius``
    [px] from ``pivot`` at ``turn`` [rad, image axes], its x axis along the radius turned by
    ``quarter`` quarter turns."""
    a, s = turn + 0.5 * math.pi * quarter, 1.0 / pattern.scale
    c, n = math.cos(a) * s, math.sin(a) * s
    centre = pivot + radius * np.array([math.cos(turn), math.sin(turn)])
    rot = np.array([[c, -n, 0.0], [n, c, 0.0], [0.0, 0.0, 1.0]])
    return _translation(*centre) @ rot @ _translation(*(-pattern.centre))


@dataclass
class _FiducialPattern:
    """A marker's printed pattern (black square and its one-cell white quiet zone) in template
    coordinates: the images the refinement aligns, the mask of the printed area, the square's
    corners (detector order) and centre."""

    fine: np.ndarray
    coarse: np.ndarray
    mask: np.ndarray
    corners: np.ndarray
    centre: np.ndarray
    raw: np.ndarray  # the unsmoothed pattern
    scale: float  # template px per image px

    @classmethod
    def make(cls, fiducials: Any, marker_id: int, side_px: float) -> _FiducialPattern:
        bits, ppc = fiducials.bits, _TEMPLATE_PX_PER_CELL
        cells = bits + 2
        black = cv2.aruco.generateImageMarker(
            fiducials.aruco_dictionary(), marker_id, cells * ppc, borderBits=1
        )
        img = cv2.copyMakeBorder(black, ppc, ppc, ppc, ppc, cv2.BORDER_CONSTANT, value=255)
        img = img.astype(np.float32)
        n = img.shape[0]
        mask = np.zeros((n, n), np.uint8)
        mask[ppc // 2 : n - ppc // 2, ppc // 2 : n - ppc // 2] = 255  # clear of the scene
        scale = cells * ppc / max(side_px, 1.0)  # template px per image px
        a, b = ppc - 0.5, ppc * (cells + 1) - 0.5
        corners = np.array([[a, a], [b, a], [b, b], [a, b]])
        return cls(
            fine=cv2.GaussianBlur(img, (0, 0), _FINE_SIGMA_PX * scale),
            coarse=cv2.GaussianBlur(img, (0, 0), _COARSE_SIGMA_PX * scale),
            mask=mask,
            corners=corners,
            centre=np.full(2, n / 2.0 - 0.5),
            raw=img,
            scale=scale,
        )

    def smeared(self, motions: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(fine, coarse, mask)`` of the pattern averaged over ``motions`` (template to
        template homographies over the exposure: motion blur); the mask keeps the pixels
        inside the printed area at every instant."""
        n = self.raw.shape[0]
        acc = np.zeros_like(self.raw)
        mask = np.full_like(self.mask, 255)
        for m in motions:
            acc += cv2.warpPerspective(self.raw, m, (n, n), borderMode=cv2.BORDER_REPLICATE)
            mask = np.minimum(mask, cv2.warpPerspective(self.mask, m, (n, n),
                                                        flags=cv2.INTER_NEAREST))  # fmt: skip
        acc /= len(motions)
        return (
            cv2.GaussianBlur(acc, (0, 0), _FINE_SIGMA_PX * self.scale),
            cv2.GaussianBlur(acc, (0, 0), _COARSE_SIGMA_PX * self.scale),
            mask,
        )


@dataclass
class _FiducialPose:
    """Where a marker's pattern is in one frame: ``g`` maps template to image coordinates
    (OpenCV's, pixel centres at integers)."""

    g: np.ndarray
    frame: int

    def centre(self, pattern: _FiducialPattern) -> np.ndarray:
        return _homogeneous(self.g, pattern.centre[None])[0]

    def corners(self, pattern: _FiducialPattern) -> np.ndarray:
        return _homogeneous(self.g, pattern.corners)

    def angle(self, pattern: _FiducialPattern) -> float:
        c = _homogeneous(self.g, np.stack([pattern.centre, pattern.centre + [1.0, 0.0]]))
        d = c[1] - c[0]
        return math.atan2(d[1], d[0])


def _quad_side(corners: np.ndarray) -> float:
    """Mean side [px] of a quadrilateral (4, 2)."""
    return float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))


def _square_enough(corners: np.ndarray) -> bool:
    """A convex quadrilateral whose diagonals are about equal (a square, obliquely)."""
    d1 = np.linalg.norm(corners[2] - corners[0])
    d2 = np.linalg.norm(corners[3] - corners[1])
    if min(d1, d2) <= 0:
        return False
    return max(d1, d2) / min(d1, d2) <= _MAX_DIAGONAL_RATIO and bool(
        cv2.isContourConvex(corners.astype(np.float32))
    )


class FiducialTracker:
    """Finds the printed ArUco/AprilTag markers at P0, P1, P2 by id, with OpenCV's own
    detector (``cv2.aruco.ArucoDetector``) and OpenCV's area-based alignment
    (``cv2.findTransformECC``) of each marker's known pattern; same interface as
    :class:`MarkerTracker`.

    Per frame and marker:

    1. **Detect** it by id in a region of interest around its predicted place (the whole frame
       to acquire, or after a loss). A detection whose square is not the marker's learnt size
       (``_SIDE_RANGE``) or not square (``_MAX_DIAGONAL_RATIO``), or that is not where the
       marker can be, is not used.
    2. **Align** the marker's printed pattern (its id's bits, black square and white quiet
       zone, drawn by ``cv2.aruco.generateImageMarker``) to the frame with
       ``cv2.findTransformECC`` (a homography), starting from the detected corners, or, when
       the detector could not decode it (motion blur, compression), from the pose extrapolated
       from the last two frames (the marker's rigid motion repeated: exact for a constant
       turn about its pivot). Each aligned frame is a pose to extrapolate from again; a
       marker lost (no pose) is extrapolated from its last pose over up to
       ``_MAX_PREDICTED_FRAMES + 1`` (3) frames past it, then searched for afresh.
    3. The centre is the pattern's centre under the aligned homography: every pixel of the
       marker weighs in, about 0.02-0.04 px RMS on clean renders where the four
       detector corners give about 0.3 px (a one-cell quiet zone leaves cornerSubPix no
       clean window). Under motion blur it is the pose that matches the smeared pattern best:
       the middle of the exposure, as the colour centroid.
    4. The **confidence** is the alignment's correlation: 1 at ``_RHO_FULL`` and above, 0 at
       ``_RHO_NONE``; below 0.5, or when the aligned pose moved, turned or changed size more
       than a marker can between frames, the marker is reported lost (``"unsure"``), never as
       a confident wrong point.

    With ``exposure_fraction`` > 0 (the camera's exposure over the frame period), the pattern
    aligned is the printed one smeared by the marker's motion over the exposure (the last
    frame's motion, a fraction of it centred on the frame's pose): a blurred marker then
    matches its pattern as well as a sharp one, and its centre is the middle of the exposure.

    A crank marker already fast when the recording starts can be smeared beyond anything the
    detector finds a square in. Told ``crank_sides`` (the crank length over the marker's
    ``size_mm``), the tracker then looks for P1 where it can be: on its circle about P0 (found
    this frame), turned with the crank (the marker's x axis along P0 -> P1, or a quarter turn
    of it), smeared along the circle by one of a few arcs (``_ORBIT_SMEARS_SIDES``), scored by
    normalised correlation in the unrolled annulus (``cv2.matchTemplate``: the crank's turn is
    a shift there, its blur a smear along it); the best places are aligned with ECC under the
    same rules as an undecoded square (correlation >= ``_RHO_ACQUIRE``, ``_RHO_MARGIN`` above
    the other markers' patterns). The next frame searches it again: two poses give its motion.
    The search runs only while P1 has no pose to start from (not on a frame where it is
    detected or extrapolated), and after one that finds nothing the next
    ``_ORBIT_RETRY_FRAMES`` frames without P1 skip it (a search costs several frames'
    tracking). It assumes what the renderer draws and most mounts give: the camera square on
    to the linkage (a circle in the image at the scale of P0's marker, within
    ``_ORBIT_SLACK_SIDES``) and the marker's sides along and across the crank; otherwise it
    may find nothing, and P1 waits for the detector as without ``crank_sides``.

    Arguments:
        fiducials: the :class:`~vsensor_env.vision.markers.FiducialMarkers` (dictionary, ids).
        bgr: frames are BGR (as OpenCV decodes them) rather than RGB.
        exposure_fraction: the exposure time over the frame period, in [0, 1] (0: sharp).
        crank_sides: the crank length (P0 to P1) over the marker side ``fiducials.size_mm``;
            None: P1 is found by the detector alone.
    """

    def __init__(
        self,
        fiducials: Any,
        *,
        bgr: bool = False,
        exposure_fraction: float = 0.0,
        crank_sides: float | None = None,
    ) -> None:
        import cv2.aruco as aruco

        if not (math.isfinite(exposure_fraction) and 0.0 <= exposure_fraction <= 1.0):
            raise ValueError(
                f"exposure_fraction={exposure_fraction!r} must be in [0, 1] (the exposure "
                "time over the frame period)"
            )
        self.fiducials = fiducials
        self.bgr = bool(bgr)
        self.exposure_fraction = float(exposure_fraction)
        if crank_sides is not None and not (math.isfinite(crank_sides) and crank_sides > 0):
            raise ValueError(
                f"crank_sides={crank_sides!r} must be a positive length ratio (the crank "
                "length over the marker size), or None"
            )
        self.crank_sides = None if crank_sides is None else float(crank_sides)
        params = aruco.DetectorParameters()
        params.cornerRefinementMethod = aruco.CORNER_REFINE_SUBPIX
        self._detector = aruco.ArucoDetector(fiducials.aruco_dictionary(), params)
        # A second, permissive pass for markers the first cannot decode (blur, compression):
        # every correctable bit corrected, the cells' margins ignored. Its detections count
        # only once the marker's own pattern aligns to them (the confidence).
        permissive = aruco.DetectorParameters()
        permissive.cornerRefinementMethod = aruco.CORNER_REFINE_SUBPIX
        permissive.errorCorrectionRate = 1.0
        permissive.perspectiveRemoveIgnoredMarginPerCell = 0.3
        permissive.adaptiveThreshConstant = 3.0  # a smeared border is a weak edge
        permissive.polygonalApproxAccuracyRate = 0.08  # with rounded corners
        self._permissive = aruco.ArucoDetector(fiducials.aruco_dictionary(), permissive)
        self.reset()

    def reset(self) -> None:
        """Forget the previous poses and the learnt marker size."""
        self._poses: list[list[_FiducialPose]] = [[], [], []]
        self._patterns: list[_FiducialPattern | None] = [None, None, None]
        self._side_px: float | None = None
        self._frame = -1
        self._rejected: list[np.ndarray] = []
        self._orbited = -2  # the last frame P1 was found on its circle
        self._orbit_wait = 0  # frames without P1 before its circle is searched again

    def _detect(
        self, gray: np.ndarray, x0: int = 0, y0: int = 0, wanted: Any = None
    ) -> dict[int, np.ndarray]:
        """Detected corners by id (the frame's coordinates), the permissive pass when the
        first one misses one of the ``wanted`` ids (default: all three)."""
        wanted = self.fiducials.ids if wanted is None else wanted
        out: dict[int, np.ndarray] = {}
        for detector in (self._detector, self._permissive):
            corners, ids, rejected = detector.detectMarkers(gray)
            self._rejected = [c.reshape(4, 2) + [x0, y0] for c in rejected]
            if ids is not None:
                for c, i in zip(corners, ids.ravel()):
                    out.setdefault(int(i), c.reshape(4, 2) + [x0, y0])
            if all(i in out for i in wanted):
                break
        return out

    def _predict(self, i: int) -> _FiducialPose | None:
        """The pose extrapolated to this frame from the last two consecutive ones."""
        poses = self._poses[i]
        if not poses:
            return None
        last = poses[-1]
        ahead = self._frame - last.frame
        if ahead > _MAX_PREDICTED_FRAMES + 1:
            return None
        if i == 0 or len(poses) < 2 or last.frame - poses[-2].frame != 1:
            return _FiducialPose(last.g, self._frame)
        step = last.g @ np.linalg.inv(poses[-2].g)  # the last frame's motion, repeated
        return _FiducialPose(np.linalg.matrix_power(step, ahead) @ last.g, self._frame)

    def _plausible(self, corners: np.ndarray) -> bool:
        side = _quad_side(corners)
        if self._side_px is not None:
            lo, hi = _SIDE_RANGE
            if not lo * self._side_px <= side <= hi * self._side_px:
                return False
        return _square_enough(corners)

    def _pattern(self, i: int) -> _FiducialPattern:
        if self._patterns[i] is None:
            side = self._side_px if self._side_px is not None else 20.0
            self._patterns[i] = _FiducialPattern.make(self.fiducials, self.fiducials.ids[i], side)
        return self._patterns[i]  # type: ignore[return-value]

    def _last_motion(self, i: int) -> np.ndarray | None:
        """The image motion (3 x 3) of marker ``i`` from its last-but-one to its last frame."""
        poses = self._poses[i]
        if len(poses) < 2 or poses[-1].frame - poses[-2].frame != 1:
            return None
        return poses[-1].g @ np.linalg.inv(poses[-2].g)

    def _appearance(
        self,
        i: int,
        g: np.ndarray,
        motion: np.ndarray | None = None,
        fraction: float | None = None,
    ):
        """``(fine, coarse, mask)``: marker ``i``'s pattern as the camera records it at pose
        ``g``: smeared over the exposure (``fraction`` of the frame period, default the
        tracker's) by ``motion`` (a frame's image motion, 3 x 3) or else the last frame's
        motion, else sharp."""
        pattern = self._pattern(i)
        fraction = self.exposure_fraction if fraction is None else fraction
        if motion is None and fraction > 0:
            motion = self._last_motion(i)
        if motion is None or fraction <= 0:
            return pattern.fine, pattern.coarse, pattern.mask
        import scipy.linalg

        log = np.real(scipy.linalg.logm(motion))
        g_inv = np.linalg.inv(g)
        half = 0.5 * fraction
        ends = [g_inv @ scipy.linalg.expm(a * log) @ g for a in (-half, half)]
        travel = np.max(np.linalg.norm(
            _homogeneous(ends[1], pattern.corners) - _homogeneous(ends[0], pattern.corners), axis=1
        ))  # fmt: skip
        if not np.isfinite(travel) or travel < 1.0:
            return pattern.fine, pattern.coarse, pattern.mask
        m = int(min(24, math.ceil(travel) + 1))
        steps = [half * (2.0 * (k + 0.5) / m - 1.0) for k in range(m)]
        return pattern.smeared([g_inv @ scipy.linalg.expm(a * log) @ g for a in steps])

    def _align(
        self,
        gray: np.ndarray,
        i: int,
        start: _FiducialPose,
        coarse: bool,
        *,
        sharp: bool = False,
        motion: np.ndarray | None = None,
        fraction: float | None = None,
    ):
        """``(pose, rho)`` of marker ``i``'s pattern aligned from ``start`` (smeared by
        ``motion``, else by its last motion, over ``fraction`` of the frame period, default
        the tracker's exposure, unless ``sharp``), or None."""
        pattern = self._pattern(i)
        corners = start.corners(pattern)
        side = _quad_side(corners)
        half = int(math.ceil(0.75 * side * (self.fiducials.bits + 4) / (self.fiducials.bits + 2)))
        u, v = (int(round(c)) for c in start.centre(pattern))
        h, w = gray.shape
        x0, y0, x1, y1 = u - half, v - half, u + half + 1, v + half + 1
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            return None  # at the frame's edge: maybe cut off
        roi = gray[y0:y1, x0:x1]
        # ECC's warp maps the ROI's pixels into the template (the template is the warped one).
        warp = (np.linalg.inv(start.g) @ _translation(x0, y0)).astype(np.float32)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
        fine, rough, mask = (
            (pattern.fine, pattern.coarse, pattern.mask)
            if sharp
            else self._appearance(i, start.g, motion, fraction)
        )
        start_warp = warp / warp[2, 2]
        # Tried in turn until one converges: as asked; both images smoothed first (a wider
        # basin); an affine warp (fewer parameters: steadier on compression noise).
        tries = [(coarse, cv2.MOTION_HOMOGRAPHY), (True, cv2.MOTION_HOMOGRAPHY)][int(coarse) :]
        for smooth_first, motion in [*tries, (True, cv2.MOTION_AFFINE)]:
            warp = start_warp.copy() if motion == cv2.MOTION_HOMOGRAPHY else start_warp[:2].copy()
            try:
                if smooth_first:
                    blurred = cv2.GaussianBlur(roi, (0, 0), _COARSE_SIGMA_PX)
                    _, warp = cv2.findTransformECC(blurred, rough, warp, motion, crit, mask, 1)
                rho, warp = cv2.findTransformECC(roi, fine, warp, motion, crit, mask, 1)
                break
            except cv2.error:  # did not converge
                continue
        else:
            return None
        if warp.shape[0] == 2:
            warp = np.vstack([warp, [0.0, 0.0, 1.0]])
        g = _translation(x0, y0) @ np.linalg.inv(warp.astype(float))
        return _FiducialPose(g / g[2, 2], self._frame), float(rho)

    def _search(self, gray: np.ndarray, i: int, start: _FiducialPose, turn_rad: float):
        """The best of ``start``'s pose turned about its centre (+-``turn_rad``) and shifted
        (up to ``_SEARCH_SIDES`` sides), by normalised correlation of the pattern's middle
        (a patch inside the printed square at every turn), or None below the least score."""
        pattern = self._pattern(i)
        side = _quad_side(start.corners(pattern))
        centre = start.centre(pattern)
        cells = self.fiducials.bits + 2
        inner = int(0.5 * side * (cells + 2) / cells / math.sqrt(2.0))  # inscribed, any turn
        reach = int(math.ceil(_SEARCH_SIDES * side)) + inner
        u, v = (int(round(c)) for c in centre)
        h, w = gray.shape
        x0, y0, x1, y1 = u - reach, v - reach, u + reach + 1, v + reach + 1
        if inner < 4 or x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            return None
        region = gray[y0:y1, x0:x1]
        fine = self._appearance(i, start.g)[0]
        best = (-1.0, None)
        for turn in np.arange(-turn_rad, turn_rad + 1e-9, _SEARCH_STEP_RAD):
            c, s_ = math.cos(turn), math.sin(turn)
            rot = _translation(u, v) @ np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
            g = rot @ _translation(-u, -v) @ start.g
            patch = cv2.warpPerspective(
                fine, _translation(inner - u, inner - v) @ g, (2 * inner + 1,) * 2,
                flags=cv2.INTER_LINEAR,
            )  # fmt: skip
            score = cv2.matchTemplate(region, patch, cv2.TM_CCOEFF_NORMED)
            _, top, _, (px, py) = cv2.minMaxLoc(score)
            if top > best[0]:
                shift = _translation(x0 + px + inner - u, y0 + py + inner - v)
                best = (top, shift @ g)
        if best[1] is None or best[0] < _MIN_SEARCH_SCORE:
            return None
        return _FiducialPose(best[1], self._frame)

    def _next_frame(self, frame_index: int | None) -> int:
        if frame_index is None:
            return self._frame + 1
        if isinstance(frame_index, bool) or not isinstance(frame_index, int | np.integer):
            raise TypeError(f"frame_index={frame_index!r} must be a whole number (or None)")
        if frame_index <= self._frame:
            raise ValueError(
                f"frame_index={frame_index} must follow the previous frame's {self._frame}; "
                "call reset() before tracking a new stream"
            )
        return int(frame_index)

    def _consistent(self, i: int, pose: _FiducialPose, ref: _FiducialPose) -> bool:
        """The aligned pose is the same marker as ``ref`` (its prediction or detection) moved
        by what a marker can move: not shifted, turned or resized beyond the limits."""
        pattern = self._pattern(i)
        side = _quad_side(pose.corners(pattern))
        if not self._plausible(pose.corners(pattern)):
            return False
        shift = np.linalg.norm(pose.centre(pattern) - ref.centre(pattern))
        turn = abs((pose.angle(pattern) - ref.angle(pattern) + math.pi) % (2 * math.pi) - math.pi)
        return bool(shift <= _MAX_SHIFT_SIDES * side and turn <= _MAX_TURN_RAD)

    def track(
        self, frame_rgb: np.ndarray, predicted_px: Any = None, *, frame_index: int | None = None
    ) -> TrackResult:
        """Marker centres and confidences in an (H, W, 3) uint8 frame (class docstring).

        ``predicted_px`` (3, 2), when given, centres the detector's regions of interest; the
        alignment starts from the marker's own extrapolated pose. ``frame_index`` is the
        frame's place in the stream (default: the previous call's plus one): after frames
        dropped by a live source, a marker's pose is extrapolated over the gap, or, beyond
        ``_MAX_PREDICTED_FRAMES``, searched for afresh, rather than taken one frame on."""
        pred = _check_frame(frame_rgb, predicted_px)
        self._frame = self._next_frame(frame_index)
        code = cv2.COLOR_BGR2GRAY if self.bgr else cv2.COLOR_RGB2GRAY
        gray8 = cv2.cvtColor(frame_rgb, code)
        h, w = gray8.shape
        ids = self.fiducials.ids
        starts = [self._predict(i) for i in range(3)]
        if self._orbited == self._frame - 1 and self._last_motion(1) is None:
            starts[1] = None  # found on its circle, speed unknown: searched again
        detected: dict[int, np.ndarray] = {}
        methods = ["missing"] * 3
        for i in range(3):
            guess = pred[i] if pred is not None else None
            if guess is None and starts[i] is not None:
                guess = starts[i].centre(self._pattern(i))
            if guess is None or self._side_px is None or not np.all(np.isfinite(guess)):
                continue
            half = int(math.ceil(_FIDUCIAL_ROI_SIDES * self._side_px))
            u, v = int(guess[0]), int(guess[1])
            x0, y0 = max(0, u - half), max(0, v - half)
            x1, y1 = min(w, u + half + 1), min(h, v + half + 1)
            if x1 - x0 < 8 or y1 - y0 < 8:
                continue
            hit = self._detect(gray8[y0:y1, x0:x1], x0, y0, (ids[i],)).get(ids[i])
            if hit is not None and self._plausible(hit):
                detected[i], methods[i] = hit, "roi"
        if any(i not in detected and starts[i] is None for i in range(3)):
            full = self._detect(gray8)
            for i in range(3):
                hit = full.get(ids[i])
                if i not in detected and starts[i] is None and hit is not None:
                    if self._plausible(hit):
                        detected[i], methods[i] = hit, "search"
        if self._side_px is None and detected:
            self._side_px = float(np.median([_quad_side(c) for c in detected.values()]))
        gray = gray8.astype(np.float32)
        acquired = {}
        if self._side_px is not None and any(
            i not in detected and starts[i] is None for i in range(3)
        ):
            for i in range(3):
                if i not in detected and starts[i] is None:
                    taken = [c.mean(axis=0) for c in detected.values()]
                    taken += [st.centre(self._pattern(k)) for k, st in enumerate(starts) if st]
                    pose = self._undecoded(gray, i, taken)
                    if pose is not None:
                        acquired[i], methods[i] = pose, "search"
        motions: dict[int, np.ndarray] = {}
        if 1 not in detected and 1 not in acquired and starts[1] is None:
            found = self._orbit_search(gray, detected, acquired, starts)
            if found is not None:
                acquired[1], motions[1] = found
                methods[1], self._orbited = "search", self._frame
        centroids = np.full((3, 2), np.nan)
        areas = np.full(3, np.nan)
        confidence = np.zeros(3)
        for i in range(3):
            pose, conf = None, 0.0
            pattern = self._pattern(i) if self._side_px is not None else None
            if i in detected and pattern is not None:
                start = _FiducialPose(
                    cv2.getPerspectiveTransform(
                        pattern.corners.astype(np.float32), detected[i].astype(np.float32)
                    ).astype(float),
                    self._frame,
                )
                pose, conf = self._refined(gray, i, start, coarse=False)
            elif i in acquired:
                pose, conf = self._refined(
                    gray, i, acquired[i], coarse=False, motion=motions.get(i)
                )
            elif starts[i] is not None and pattern is not None:
                pose, conf = self._refined(gray, i, starts[i], coarse=True)
                if pose is None:
                    pose, conf = self._searched(gray, i)
                methods[i] = "aligned" if pose is not None else "unsure"
            if pose is None:  # the last pose is kept: searched from for a few frames
                if methods[i] in ("roi", "search"):
                    methods[i] = "unsure"
                continue
            corners = pose.corners(pattern)  # type: ignore[arg-type]
            centroids[i] = pose.centre(pattern) + 0.5  # ours: pixel centres at half-integers
            d1, d2 = corners[2] - corners[0], corners[3] - corners[1]
            areas[i] = 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
            confidence[i] = conf
            side = _quad_side(corners)
            self._side_px = 0.9 * self._side_px + 0.1 * side  # type: ignore[operator]
            self._poses[i] = [*self._poses[i][-1:], pose]
        visible = np.isfinite(centroids).all(axis=1)
        if visible[1]:
            self._orbit_wait = 0  # lost again later: its circle is searched at once
        return TrackResult(centroids, visible, areas, tuple(methods), confidence)  # type: ignore[arg-type]

    def _undecoded(self, gray: np.ndarray, i: int, taken: list) -> _FiducialPose | None:
        """Marker ``i`` from the squares the detector found but could not decode (motion
        blur): its sharp pattern aligned to each, in each of the four orientations; the best
        if it correlates at least ``_RHO_ACQUIRE``. Squares of the wrong size or where
        another marker is are skipped, and so is a square another marker's pattern fits as
        well (within ``_RHO_MARGIN``)."""
        side = self._side_px
        quads = []
        for quad in self._rejected:
            centre = quad.mean(axis=0)
            if not self._plausible(quad):
                continue
            if any(np.linalg.norm(centre - c) < side for c in taken):  # type: ignore[operator]
                continue
            quads.append((abs(_quad_side(quad) - side), quad))  # type: ignore[operator]
        best: tuple[float, _FiducialPose | None, np.ndarray | None] = (_RHO_ACQUIRE, None, None)
        for _, quad in sorted(quads, key=lambda q: q[0])[:_MAX_CANDIDATES]:
            rho, pose = self._best_orientation(gray, i, quad)
            if pose is not None and rho >= best[0]:
                best = (rho, pose, quad)
        if best[1] is None:
            return None
        others = [self._best_orientation(gray, k, best[2])[0] for k in range(3) if k != i]
        if max(others) > best[0] - _RHO_MARGIN:
            return None  # as like another marker's pattern: not sure which it is
        return best[1]

    def _orbit_search(self, gray: np.ndarray, detected: dict, acquired: dict, starts: list):
        """``(pose, motion)`` of P1 found on its circle about P0 (class docstring): its start
        pose, aligned, and the image motion per frame its smear says (either way round), or
        None where P0 is not found this frame or no place aligns surely."""
        if self.crank_sides is None or self._side_px is None:
            return None
        if self._orbit_wait > 0:
            self._orbit_wait -= 1
            return None
        centres = {}
        for k in (0, 2):
            if k in detected:
                centres[k] = detected[k].mean(axis=0)
            elif k in acquired or starts[k] is not None:
                centres[k] = (acquired.get(k) or starts[k]).centre(self._pattern(k))
        if 0 not in centres:
            return None
        pivot, side = centres[0], self._side_px
        radius = self.crank_sides * side
        strip, rows = self._orbit_strip(gray, pivot, radius)
        if strip is None:
            return None
        self._orbit_wait = _ORBIT_RETRY_FRAMES  # unless found, below
        step = 1.0 / radius  # rad per column of the unrolled annulus: 1 px of arc
        slack = int(round(_ORBIT_SLACK_SIDES * side))
        places = []
        smears = [a * side * step for a in _ORBIT_SMEARS_SIDES if a == 0 or self.exposure_fraction]
        for quarter in range(4):
            for smear_rad, (tmpl, mask, centre_col) in zip(
                smears, self._orbit_templates(radius, rows, quarter, smears)
            ):
                if tmpl is None:
                    continue
                score = cv2.matchTemplate(strip, tmpl, cv2.TM_CCOEFF_NORMED, mask=mask)
                score = np.nan_to_num(score, nan=-1.0, posinf=-1.0, neginf=-1.0)
                _, top, _, (x, y) = cv2.minMaxLoc(score)
                turn = ((x + centre_col) * step) % (2.0 * math.pi)
                places.append((top, quarter, smear_rad, turn, y - slack))
        places.sort(key=lambda p: -p[0])
        best: tuple[float, Any] = (_RHO_ACQUIRE, None)
        tried: list[tuple[int, float]] = []
        for _, quarter, smear_rad, turn, dr in places:
            d_turn = [abs((turn - t + math.pi) % (2 * math.pi) - math.pi) for q, t in tried
                      if q == quarter]  # fmt: skip
            if any(d < 0.5 * side / radius for d in d_turn):
                continue
            if len(tried) == _ORBIT_PLACES:
                break
            tried.append((quarter, turn))
            g = _orbit_pose(self._pattern(1), pivot, radius + dr, turn, quarter)
            start = _FiducialPose(g, self._frame)
            centre = start.centre(self._pattern(1))
            if any(np.linalg.norm(centre - c) < side for c in centres.values()):
                continue
            motion = None
            if smear_rad > 0:
                motion = _rotation_about(pivot, smear_rad / self.exposure_fraction)
            out = self._align(gray, 1, start, False, motion=motion)
            if out is None or out[1] < best[0] or not self._consistent(1, out[0], start):
                continue
            best = (out[1], (out[0], motion))
        if best[1] is None:
            return None
        pose, motion = best[1]
        for k in (0, 2):  # as like another marker's pattern: not sure which it is
            other = self._align(gray, k, pose, False, motion=motion)
            if other is not None and other[1] > best[0] - _RHO_MARGIN:
                return None
        self._orbit_wait = 0
        return pose, motion

    def _orbit_strip(self, gray: np.ndarray, pivot: np.ndarray, radius: float):
        """The annulus about ``pivot`` that holds a marker at ``radius`` [px], unrolled
        (rows: radius outwards from ``rows[0]``; columns: 1 px of arc at ``radius``, once
        round and a marker's width more), and its rows' radii; ``(None, None)`` when the
        marker would overlap the pivot's."""
        side = self._side_px
        cells = self.fiducials.bits + 2
        half = 0.5 * side * (cells + 2) / cells  # the printed area, quiet zone included
        slack = int(round(_ORBIT_SLACK_SIDES * side))
        inner = radius - half - slack
        if inner < 2.0 * half:
            return None, None
        rows = inner + np.arange(2 * slack + int(math.ceil(2.0 * half)) + 1)
        step = 1.0 / radius
        wrap = int(math.ceil(2.0 * (half + side) / inner / step))  # the template's width
        theta = np.arange(int(math.ceil(2.0 * math.pi / step)) + wrap) * step
        map_u = (pivot[0] + rows[:, None] * np.cos(theta)).astype(np.float32)
        map_v = (pivot[1] + rows[:, None] * np.sin(theta)).astype(np.float32)
        strip = cv2.remap(gray, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return strip, rows

    def _orbit_templates(self, radius: float, rows: np.ndarray, quarter: int, smears: list):
        """``(image, mask, centre column)`` of P1's pattern unrolled as :meth:`_orbit_strip`
        does, centred at turn 0 and ``radius``, turned by ``quarter`` quarter turns, for each
        smear along the circle in ``smears`` [rad]: a running mean along the turn of the
        sharp pattern unrolled at a quarter column. The mask keeps the printed area at every
        instant; ``(None, None, 0)`` where the smear leaves less than a quarter of it."""
        pattern = self._pattern(1)
        cells = self.fiducials.bits + 2
        half = 0.5 * self._side_px * (cells + 2) / cells  # type: ignore[operator]
        slack = int(round(_ORBIT_SLACK_SIDES * self._side_px))  # type: ignore[operator]
        rho = rows[slack : len(rows) - slack, None]
        step, sub = 1.0 / radius, 4
        reach = half * math.sqrt(2.0) / rho[0, 0]  # the printed area's half-width [rad]
        fine = int(math.ceil((reach + max(smears)) / step)) * sub + sub
        phi = (np.arange(2 * fine + 1) - fine) * (step / sub)
        g_inv = np.linalg.inv(_orbit_pose(pattern, np.zeros(2), radius, 0.0, quarter))
        x, y = rho * np.cos(phi), rho * np.sin(phi)
        w = g_inv[2, 0] * x + g_inv[2, 1] * y + g_inv[2, 2]
        mu = ((g_inv[0, 0] * x + g_inv[0, 1] * y + g_inv[0, 2]) / w).astype(np.float32)
        mv = ((g_inv[1, 0] * x + g_inv[1, 1] * y + g_inv[1, 2]) / w).astype(np.float32)
        sharp = cv2.remap(pattern.fine, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        inside = cv2.remap(pattern.mask, mu, mv, cv2.INTER_NEAREST, borderValue=0) > 0
        zero = np.zeros((rho.size, 1))
        sums = np.hstack([zero, np.cumsum(sharp, axis=1, dtype=float)])
        counts = np.hstack([zero, np.cumsum(inside, axis=1, dtype=float)])
        out = []
        for smear in smears:
            n = max(1, int(round(smear / (step / sub))))  # quarter columns averaged
            centre_col = int(math.ceil((reach + 0.5 * smear) / step))
            lo = fine + (np.arange(2 * centre_col + 1) - centre_col) * sub - n // 2
            image = ((sums[:, lo + n] - sums[:, lo]) / n).astype(np.float32)
            mask = (counts[:, lo + n] - counts[:, lo]) == n
            if np.count_nonzero(mask) < 0.25 * (2.0 * half) ** 2:
                out.append((None, None, 0))
            else:
                out.append((image, mask.astype(np.float32), centre_col))
        return out

    def _best_orientation(self, gray: np.ndarray, i: int, quad: np.ndarray):
        """``(rho, pose)`` of marker ``i``'s sharp pattern aligned to ``quad`` in the best of
        its four orientations (``(-1, None)`` if none aligns where it started)."""
        pattern = self._pattern(i)
        best: tuple[float, _FiducialPose | None] = (-1.0, None)
        for turn in range(4):
            g = cv2.getPerspectiveTransform(
                pattern.corners.astype(np.float32),
                np.roll(quad, -turn, axis=0).astype(np.float32),
            ).astype(float)
            start = _FiducialPose(g, self._frame)
            out = self._align(gray, i, start, False, sharp=True)
            if out is not None and out[1] > best[0] and self._consistent(i, out[0], start):
                best = (out[1], out[0])
        return best

    def _searched(self, gray: np.ndarray, i: int):
        """``(pose, confidence)`` of marker ``i`` searched for around its last pose."""
        last = self._poses[i][-1]
        ahead = min(self._frame - last.frame, 3)
        found = self._search(gray, i, _FiducialPose(last.g, self._frame), _SEARCH_TURN_RAD * ahead)
        if found is None:
            return None, 0.0
        return self._refined(gray, i, found, coarse=True)

    def _refined(
        self,
        gray: np.ndarray,
        i: int,
        start: _FiducialPose,
        *,
        coarse: bool,
        motion: np.ndarray | None = None,
    ):
        """``(pose, confidence)`` of marker ``i`` aligned from ``start`` (smeared by
        ``motion``, else by its last motion); ``(None, 0)`` when the alignment fails, is
        unsure, or lands where the marker cannot be. A smeared pattern that does not fit is
        tried sharp (a stated exposure longer than the real one, or a marker that stopped)."""
        smeared = self.exposure_fraction > 0 and (
            motion is not None or self._last_motion(i) is not None
        )
        for sharp in (False, True) if smeared else (False,):
            out = self._align(gray, i, start, coarse, sharp=sharp, motion=motion)
            if out is None:
                continue
            pose, rho = out
            conf = float(np.clip((rho - _RHO_NONE) / (_RHO_FULL - _RHO_NONE), 0.0, 1.0))
            if conf >= 0.5 and self._consistent(i, pose, start):
                return pose, conf
        return None, 0.0

    def smear_correlations(self, frame_rgb: np.ndarray) -> list[np.ndarray]:
        """After :meth:`track` of ``frame_rgb``: for each marker with a pose in it whose
        corners moved at least ``_FIT_MIN_TRAVEL_PX`` over the last frame, the alignment
        correlation of its pattern smeared by that motion over each exposure fraction of
        ``_FIT_FRACTIONS`` (0: the sharp pattern), aligned from that pose; NaN where an
        alignment fails. What :func:`fit_exposure_fraction` averages."""
        code = cv2.COLOR_BGR2GRAY if self.bgr else cv2.COLOR_RGB2GRAY
        gray = cv2.cvtColor(frame_rgb, code).astype(np.float32)
        out = []
        for i in range(3):
            poses, motion = self._poses[i], self._last_motion(i)
            if not poses or poses[-1].frame != self._frame or motion is None:
                continue
            corners = poses[-1].corners(self._pattern(i))
            if np.max(np.linalg.norm(_homogeneous(motion, corners) - corners, axis=1)) < (
                _FIT_MIN_TRAVEL_PX
            ):
                continue
            rho = np.full(len(_FIT_FRACTIONS), np.nan)
            for k, fraction in enumerate(_FIT_FRACTIONS):
                aligned = self._align(gray, i, poses[-1], False, motion=motion, fraction=fraction)
                if aligned is not None:
                    rho[k] = aligned[1]
            out.append(rho)
        return out


def fit_exposure_fraction(
    tracker: FiducialTracker | FootageTracker, frames: Any, *, samples: int = _FIT_SAMPLES
) -> tuple[float, int]:
    """``(fraction, n)``: the camera's exposure over the frame period, fitted from how the
    printed markers are smeared by their own motion, and the marker-frames it rests on.

    ``frames`` (an iterable of frames) are tracked by ``tracker`` (a fresh one, told no
    exposure) until ``samples`` marker-frames moved enough to show a smear
    (:meth:`FiducialTracker.smear_correlations`); each exposure fraction of
    ``_FIT_FRACTIONS`` is scored by its mean correlation over them, and the best is refined
    by a parabola through it and its neighbours. A blur is the marker's image averaged over
    the exposure, so the pattern smeared over the right fraction fits best. 0 where the best
    beats the sharp pattern by less than ``_FIT_MIN_GAIN`` (sharp footage: compression and
    noise alone never smear a pattern along its motion), or where no marker moved enough
    (n = 0: nothing to fit).

    Colour discs (a :class:`FootageTracker`) are fitted from their blobs' shape instead
    (:meth:`FootageTracker.smear_moments`): over ``_DISC_FIT_SAMPLES`` marker-frames, the
    fraction is ``sqrt(12 median(excess / travel^2))`` (a smear's length over the frame's
    travel), 0 where the median travel times it is under ``_DISC_FIT_MIN_SMEAR_PX``.

    The fit frame by frame, for a stream that tracks its frames itself: :class:`ExposureFit`."""
    fit = ExposureFit(tracker, samples=samples)
    for frame in frames:
        tracker.track(frame)
        if fit.add(frame):
            break
    return fit.result()


class ExposureFit:
    """:func:`fit_exposure_fraction` one frame at a time: after ``tracker`` (a fresh one, told
    no exposure) tracks a frame, :meth:`add` takes its markers' smear and says whether the fit
    has what it needs; :meth:`result` is then ``(fraction, n)``. ``vsensor watch`` fits a
    stream with it on its own tracker, so no frame is tracked twice or kept for the fit."""

    def __init__(self, tracker: FiducialTracker | FootageTracker, *, samples: int = _FIT_SAMPLES):
        discs = isinstance(tracker, FootageTracker)
        if not discs and tracker.exposure_fraction != 0:
            raise ValueError(
                f"tracker.exposure_fraction={tracker.exposure_fraction!r}: the fit needs a tracker "
                "told no exposure (0), so that its poses come from the sharp pattern"
            )
        self.tracker = tracker
        self.frames = 0  # frames added
        self._needed = _DISC_FIT_SAMPLES if discs else int(samples)
        self._samples: list[Any] = []  # (excess, travel) per disc, else a correlation curve

    def add(self, frame: np.ndarray) -> bool:
        """Take the smear of the markers in ``frame``, just tracked by the tracker; True once
        there are enough marker-frames (more frames change nothing)."""
        if self.done:
            return True
        self.frames += 1
        if isinstance(self.tracker, FootageTracker):
            self._samples += self.tracker.smear_moments(frame)
        else:
            curves = self.tracker.smear_correlations(frame)
            self._samples += [c for c in curves if np.isfinite(c[0])]
        return self.done

    @property
    def done(self) -> bool:
        return len(self._samples) >= self._needed

    def result(self) -> tuple[float, int]:
        """``(fraction, n)`` from the marker-frames so far (:func:`fit_exposure_fraction`)."""
        if not self._samples:
            return 0.0, 0
        if isinstance(self.tracker, FootageTracker):
            return _disc_exposure_fraction(self._samples)
        return _pattern_exposure_fraction(self._samples)


def _pattern_exposure_fraction(curves: list[np.ndarray]) -> tuple[float, int]:
    """:func:`fit_exposure_fraction` of printed patterns, from their smear correlations."""
    mean = np.nanmean(np.array(curves), axis=0)
    best = int(np.nanargmax(mean))
    if best == 0 or mean[best] - mean[0] < _FIT_MIN_GAIN:
        return 0.0, len(curves)
    fraction = _FIT_FRACTIONS[best]
    if 0 < best < len(mean) - 1 and np.all(np.isfinite(mean[best - 1 : best + 2])):
        a, b, c = mean[best - 1 : best + 2]
        curvature = a - 2.0 * b + c
        if curvature < 0:  # a peak: its vertex, within half a step of the best
            step = _FIT_FRACTIONS[1] - _FIT_FRACTIONS[0]
            fraction += step * float(np.clip(0.5 * (a - c) / curvature, -0.5, 0.5))
    return float(np.clip(fraction, 0.0, 1.0)), len(curves)


def _disc_exposure_fraction(samples: list[tuple[float, float]]) -> tuple[float, int]:
    """:func:`fit_exposure_fraction` of colour discs, from their blobs' second moments."""
    excess, travel = np.array(samples).T
    # The median of the ratio, not of its root: on sharp discs the excess is noise about 0.
    fraction = math.sqrt(12.0 * max(float(np.median(excess / travel**2)), 0.0))
    if fraction * float(np.median(travel)) < _DISC_FIT_MIN_SMEAR_PX:
        return 0.0, len(samples)
    return min(fraction, 1.0), len(samples)
