"""Synthetic camera frames of the four-bar: background, links, ground pivots and three markers.

The frames feed the HSV tracker (:mod:`vsensor_env.vision.tracking`), so they are drawn for it:

* The markers at P0 (= A), P1 and P2 are fully saturated discs of distinct hues (red, green,
  blue by default); everything else (background, links, pivots) is grey, with no chroma. An
  anti-aliased marker pixel is then ``alpha * marker + (1 - alpha) * grey``, whose chroma
  ``max(R, G, B) - min(R, G, B)`` is exactly ``alpha * 255`` whatever the grey: the tracker
  weighs pixels by it and gets the centroid of the disc's coverage to about 0.02 px.
* Drawing uses ``cv2.LINE_AA`` with :data:`SHIFT` fractional bits, so positions are sub-pixel.
* Pixel coordinates follow :mod:`vsensor_env.vision.camera`: pixel centres at half-integers, so a
  point ``(u, v)`` is drawn by OpenCV at ``(u - 0.5, v - 0.5)``.

**Lens distortion.** With a distorting lens (:class:`~vsensor_env.vision.camera.Lens`) the
frame is drawn for the ideal lens on a canvas large enough for everything the lens shows, then
remapped through the lens (:class:`LensWarp`: ``cv2.remap``, bilinear, with the maps from
``cv2.undistortPoints`` at every pixel centre), so that marker discs, links and the background
take the distorted shapes a real lens gives them. Bilinear resampling keeps a blob's
coverage-weighted centroid where the lens maps the disc's, to the curvature of the map across
one disc (below 0.01 px for k1 = -0.2 at 1920 x 1080; the tests measure it).

**Imaging effects** (both off by default):

* *Motion blur.* :meth:`FrameRenderer.render` also takes the joints at ``m`` instants spread
  over the exposure, ``(m, 4, 2)``, and returns the average of the ``m`` frames (a box filter in
  time, rounded to uint8): what a sensor integrating light over the exposure records. Since a
  marker pixel's chroma is linear in its coverage (above), the tracker's chroma-weighted
  centroid of a blurred marker is the time average of the marker's position over the exposure
  (less the faint tails under the tracker's ``min_chroma``). For a marker moving at angular
  speed ``w`` on a circle of radius ``r`` with the exposure ``[t - e, t]``, that average lags
  the position at ``t`` by ``w e / 2`` of arc (half the exposure) and lies at radius
  ``r sin(w e / 2) / (w e / 2) ~ r (1 - (w e)^2 / 24)``: a small pull towards the centre
  (0.12 px for the crank pin at 3 rev/s and e = 1/120 s). The env computes the instants from
  the crank state (:class:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv` ``exposure_s``),
  about 2 px of marker motion apart: enough for a disc's centroid, but a printed fiducial's
  cells would show as faint copies, so fiducials are drawn at instants interpolated between
  the given ones, at most 0.5 px apart (a smooth smear, as a camera records it).
* *Sensor noise.* ``read_noise`` [grey levels]: zero-mean Gaussian noise added to every
  channel of every pixel, then clipped to 0..255 (saturation). Drawing 8 M fresh normals per
  2240 x 1200 frame costs about 40 ms, so the renderer draws a seeded bank of rounded normals
  once (one frame plus 2^20 values, at the first noisy frame after :meth:`set_noise_rng`) and
  takes each frame's noise as a window of it at a seeded random offset: Gaussian and
  independent across the pixels of a frame, and across frames except where two offsets nearly
  coincide (about a marker-sized patch in 10^4 frames).

Speed: a 2240 x 1200 RGB frame is 8 MB, and filling or copying it costs about 1 ms, more than
drawing. :meth:`FrameRenderer.render` therefore keeps one persistent frame and, each call,
restores the background only inside the rectangles the previous frame drew on, then draws the
new frame. The array it returns **is that persistent buffer and is overwritten by the next
call**; pass ``copy=True`` or ``out=`` for a frame of your own, or use
:meth:`FrameRenderer.render_full` (a fresh full frame, for ``render_mode="rgb_array"``).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import cv2
import numpy as np

from vsensor_env.physics.linkage import Linkage, as_linkage, linkage_drawing
from vsensor_env.vision.camera import (
    STANDARD_POSE,
    Lens,
    OrthographicCamera,
    PinholeCamera,
    joint_points_px,
    mechanism_to_world,
)
from vsensor_env.vision.markers import (
    DEFAULT_MARKER_COLORS,
    DEFAULT_MARKER_RADIUS_MM,
    FiducialMarkers,
)

__all__ = [
    "DEFAULT_LINK_WIDTH_MM",
    "FRONT_BARS",
    "SHIFT",
    "FrameRenderer",
    "LensWarp",
    "SensorNoise",
    "check_marker_colors",
    "lens_warp",
]

#: Bars that may lie in front of the others (``FrameRenderer(front_bar=...)``), and the
#: markers each carries on its own pins (drawn in front of it): 0 = P0, 1 = P1, 2 = P2.
FRONT_BARS = ("crank", "coupler", "rocker")
FRONT_BARS_CARRY = {"crank": (0, 1), "coupler": (1, 2), "rocker": (2,)}
#: Grey levels of a printed fiducial's ink and paper.
_FIDUCIAL_BLACK, _FIDUCIAL_WHITE = 25.0, 235.0
#: Fractional bits of the fixed-point coordinates passed to OpenCV (1/256 px).
SHIFT = 8
_ONE = 1 << SHIFT
#: Link width [mm] used when the pixel size is not given.
DEFAULT_LINK_WIDTH_MM = 20.0
# Coordinates are clipped to this many px around the frame before the int32 fixed-point cast.
_CLIP_PAD_PX = 64.0
# Tile size [px] on which LensWarp merges the regions it warps again.
_WARP_TILE_PX = 32
#: Largest motion [px] of a joint between the instants a blurred fiducial is drawn at: its
#: cells smear smoothly (at the env's 2 px they would leave faint copies).
_FIDUCIAL_BLUR_STEP_PX = 0.5
#: Most instants one blurred frame averages (their sum of 0..255 must fit uint16).
_MAX_BLUR_INSTANTS = 257


def _finer_instants(pts: np.ndarray, step_px: float) -> np.ndarray:
    """The joints ``pts`` (m, 4, 2), at the midpoints of m equal parts of the exposure, at
    the midpoints of ``k m`` equal parts instead (linear interpolation between the given
    instants, extended linearly to the ends), ``k`` the least for which no joint moves more
    than ``step_px`` between instants (at most :data:`_MAX_BLUR_INSTANTS` in all)."""
    m = pts.shape[0]
    steps = np.hypot(*np.moveaxis(np.diff(pts, axis=0), -1, 0))
    travel = float(np.nanmax(steps)) if np.isfinite(steps).any() else 0.0
    k = max(1, min(_MAX_BLUR_INSTANTS // m, math.ceil(travel / step_px)))
    if k == 1:
        return pts
    # Instant j of the k m is at index (j + 0.5) / k - 0.5 of the given ones.
    x = (np.arange(k * m) + 0.5) / k - 0.5
    lo = np.clip(np.floor(x).astype(int), 0, m - 2)
    frac = (x - lo)[:, None, None]
    return pts[lo] + frac * (pts[lo + 1] - pts[lo])


class LensWarp:
    """What a distorting lens shows, from a frame drawn for the ideal lens.

    The ideal frame is drawn on a *canvas*: the ideal camera with its principal point moved by
    :attr:`offset`, sized to hold the ideal position of every image pixel (a barrel lens sees
    more than the ideal frame). :meth:`warp` samples it at those positions (``cv2.remap``).
    Build it with :func:`lens_warp` (cached per lens and resolution: the maps cost about 1 s
    at 1920 x 1080 and do not depend on the camera pose).
    """

    def __init__(self, lens: Lens, width: int, height: int) -> None:
        self.lens, self.width, self.height = lens, int(width), int(height)
        ju, iv = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        ideal_u, ideal_v = lens.undistort(ju, iv)
        if not (np.isfinite(ideal_u).all() and np.isfinite(ideal_v).all()):
            raise ValueError(f"the lens {lens.coefficients} cannot be inverted over the frame")
        pad = 3  # bilinear taps and anti-aliasing
        x0 = int(math.floor(ideal_u.min())) - pad
        y0 = int(math.floor(ideal_v.min())) - pad
        x1 = int(math.ceil(ideal_u.max())) + pad
        y1 = int(math.ceil(ideal_v.max())) + pad
        #: Canvas pixel = ideal pixel + offset.
        self.offset = (float(-x0), float(-y0))
        self.canvas_size = (x1 - x0, y1 - y0)
        # OpenCV samples with pixel centres at integers.
        self._map_u = (ideal_u - x0 - 0.5).astype(np.float32)
        self._map_v = (ideal_v - y0 - 0.5).astype(np.float32)

    def canvas_camera(self, camera: PinholeCamera) -> PinholeCamera:
        """The ideal camera of ``camera`` on the canvas (same pose and focal length)."""
        cu, cv = camera.principal_px
        w, h = self.canvas_size
        return PinholeCamera(
            camera.pose, camera.focal_px, width=w, height=h,
            principal_px=(cu + self.offset[0], cv + self.offset[1]),
        )  # fmt: skip

    def to_canvas(self, points_px: Any) -> np.ndarray:
        """Image pixels (..., 2) (what the lens shows) -> canvas pixels (..., 2)."""
        pts = np.asarray(points_px, dtype=float)
        u, v = self.lens.undistort(pts[..., 0], pts[..., 1])
        return np.stack([u + self.offset[0], v + self.offset[1]], -1)

    def canvas_background(self, image: np.ndarray) -> np.ndarray:
        """An image as the lens shows it -> the canvas (undistorted, ``cv2.remap``)."""
        w, h = self.canvas_size
        k = self.lens.opencv_matrix()
        k_canvas = k.copy()
        k_canvas[0, 2] += self.offset[0]
        k_canvas[1, 2] += self.offset[1]
        maps = cv2.initUndistortRectifyMap(
            k, np.array(self.lens.coefficients), None, k_canvas, (w, h), cv2.CV_32FC1
        )
        return cv2.remap(image, *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def warp_regions(self, canvas: np.ndarray, rects: list, out: np.ndarray) -> None:
        """Redo ``out`` (the warped frame) wherever it samples one of the canvas rectangles
        ``(x0, y0, x1, y1)``: the fast path of :meth:`FrameRenderer.render`, which changes the
        canvas only inside such rectangles. The rectangles' images under the lens are merged
        on a grid of 32 px tiles, and each run of tiles along a row is remapped once."""
        if not rects:
            return
        r = np.asarray(rects, dtype=float)
        # Each rectangle's outline as the lens shows it (edges bow: 9 samples per edge).
        t = np.linspace(0.0, 1.0, 9)
        x0, y0, x1, y1 = (r[:, i : i + 1] for i in range(4))
        xs = np.hstack([x0 + (x1 - x0) * t, x1 + 0 * t, x0 + (x1 - x0) * t, x0 + 0 * t])
        ys = np.hstack([y0 + 0 * t, y0 + (y1 - y0) * t, y1 + 0 * t, y0 + (y1 - y0) * t])
        u, v = self.lens.distort(xs - self.offset[0], ys - self.offset[1])
        tile = _WARP_TILE_PX
        tx0 = np.clip((np.floor(u.min(1)) - 2) // tile, 0, None).astype(int)
        ty0 = np.clip((np.floor(v.min(1)) - 2) // tile, 0, None).astype(int)
        tx1 = (np.ceil(u.max(1)) + 2) // tile + 1
        ty1 = (np.ceil(v.max(1)) + 2) // tile + 1
        nx, ny = -(-self.width // tile), -(-self.height // tile)
        mask = np.zeros((ny, nx), bool)
        for a, b, c, d in zip(tx0, ty0, np.minimum(tx1, nx).astype(int), np.minimum(ty1, ny)):
            mask[b : int(d), a:c] = True
        for row in np.flatnonzero(mask.any(1)):
            edges = np.diff(np.concatenate([[0], mask[row].astype(np.int8), [0]]))
            oy0, oy1 = row * tile, min(self.height, (row + 1) * tile)
            for c0, c1 in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
                ox0, ox1 = c0 * tile, min(self.width, c1 * tile)
                out[oy0:oy1, ox0:ox1] = cv2.remap(
                    canvas, self._map_u[oy0:oy1, ox0:ox1], self._map_v[oy0:oy1, ox0:ox1],
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE,
                )  # fmt: skip

    def warp(self, canvas: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The frame the lens shows (H, W, ...) from a canvas image."""
        w, h = self.canvas_size
        if canvas.shape[:2] != (h, w):
            raise ValueError(f"canvas of shape {canvas.shape} must be ({h}, {w}, ...)")
        return cv2.remap(
            canvas, self._map_u, self._map_v, cv2.INTER_LINEAR, dst=out,
            borderMode=cv2.BORDER_REPLICATE,
        )  # fmt: skip


@lru_cache(maxsize=4)
def _cached_warp(lens: Lens, width: int, height: int) -> LensWarp:
    return LensWarp(lens, width, height)


def lens_warp(camera: Any) -> LensWarp | None:
    """The :class:`LensWarp` of a camera's lens and resolution, or None for an ideal lens."""
    lens = getattr(camera, "lens", None)
    if lens is None:
        return None
    return _cached_warp(lens, int(camera.width), int(camera.height))


def _rgb(value: Any, name: str) -> tuple[int, int, int]:
    try:
        rgb = tuple(int(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}={value!r} must be an (R, G, B) triple of 0..255") from exc
    if len(rgb) != 3 or not all(0 <= v <= 255 for v in rgb):
        raise ValueError(f"{name}={value!r} must be an (R, G, B) triple of 0..255")
    return rgb  # type: ignore[return-value]


def _hue_deg(rgb: tuple[int, int, int]) -> float:
    hsv = cv2.cvtColor(np.array([[rgb]], np.uint8), cv2.COLOR_RGB2HSV_FULL)[0, 0]
    return float(hsv[0]) * 360.0 / 256.0


def _hue_distance(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def check_marker_colors(colors: Any) -> tuple[tuple[int, int, int], ...]:
    """Three RGB marker colours for P0, P1, P2, checked as the tracker needs them: fully
    saturated (``max - min == 255``) and with hues at least 60 deg apart."""
    try:
        items = [_rgb(c, f"marker_colors[{i}]") for i, c in enumerate(colors)]
    except TypeError as exc:
        raise ValueError(f"marker_colors={colors!r} must be three RGB triples") from exc
    if len(items) != 3:
        raise ValueError(f"marker_colors={colors!r} must be three RGB triples (P0, P1, P2)")
    for i, c in enumerate(items):
        if max(c) - min(c) != 255:
            raise ValueError(
                f"marker_colors[{i}]={c} must be fully saturated (max - min = 255, e.g. "
                "(255, 0, 0)) so that anti-aliased coverage can be read back from chroma"
            )
    hues = [_hue_deg(c) for c in items]
    for i in range(3):
        for j in range(i + 1, 3):
            if _hue_distance(hues[i], hues[j]) < 60.0:
                raise ValueError(
                    f"marker_colors[{i}]={items[i]} and [{j}]={items[j]} have hues "
                    f"{hues[i]:.0f} and {hues[j]:.0f} deg: they must be >= 60 deg apart"
                )
    return tuple(items)  # type: ignore[return-value]


class SensorNoise:
    """Zero-mean Gaussian sensor noise of ``std`` grey levels added to uint8 frames, saturated.

    Drawing 8 M fresh normals per 2240 x 1200 frame costs about 40 ms, so a seeded bank of
    rounded normals (one frame plus 2^20 values) is drawn at the first frame and each frame
    takes a window of it at a seeded random offset (module docstring of
    :mod:`vsensor_env.vision.render`). ``rng`` defaults to fresh entropy.
    """

    def __init__(self, std: float, rng: np.random.Generator | None = None) -> None:
        self.std = float(std)
        self.rng = np.random.default_rng() if rng is None else rng
        self._bank_pos: np.ndarray | None = None
        self._bank_neg: np.ndarray | None = None

    def add(self, frame: np.ndarray, out: np.ndarray) -> np.ndarray:
        """``out = saturate(frame + noise)`` (``out`` may be ``frame``); returns ``out``."""
        size = frame.size
        if self._bank_pos is None or self._bank_pos.size < size + 1:
            bank = self.rng.standard_normal(size + (1 << 20), dtype=np.float32)
            bank = np.rint(bank * self.std)
            # Two saturating uint8 adds are exact since one of them is 0 at each pixel.
            self._bank_pos = np.clip(bank, 0, 255).astype(np.uint8)
            self._bank_neg = np.clip(-bank, 0, 255).astype(np.uint8)
        k = int(self.rng.integers(0, self._bank_pos.size - size + 1))
        cv2.add(frame, self._bank_pos[k : k + size].reshape(frame.shape), dst=out)
        cv2.subtract(out, self._bank_neg[k : k + size].reshape(frame.shape), dst=out)
        return out


class FrameRenderer:
    """Draws frames of the linkage from its joints' pixel positions.

    Arguments:
        camera: gives the resolution and, for the default sizes, the scale (mm/px). Default:
            the Table 1 orthographic camera.
        mechanism: optional; lets :meth:`render_state` take mechanism-plane positions [m]. A
            :class:`~vsensor_env.physics.slider_crank.SliderCrankMechanism` is drawn as one:
            its guide (in the pivot colour) and slider block (in the link colour) instead of
            the rocker and pivot B (the fourth point is then not drawn).
        marker_radius_px: marker disc radius [px]; default :data:`DEFAULT_MARKER_RADIUS_MM`
            at the camera's scale (about 13 px at Table 1), at least 2 px.
        link_width_px: link thickness [px] (an integer for OpenCV); default
            :data:`DEFAULT_LINK_WIDTH_MM` at the camera's scale, at least 1.
        pivot_radius_px: ground-pivot disc radius [px]; default 0.8 x the link width.
        background: an RGB colour or an (H, W, 3) uint8 RGB image (as the camera sees it).
        link_color, pivot_color: RGB colours of the links and of the ground pivots.
        marker_colors: three RGB colours for P0, P1, P2, of pairwise distinct hues.
        read_noise: std [grey levels] of the Gaussian sensor noise (module docstring); 0: off.
        noise_rng: the generator of the noise (seeded by the caller); default fresh entropy.
        fiducials: draw these printed ArUco/AprilTag markers at P0, P1, P2 instead of the
            colour discs (:class:`~vsensor_env.vision.markers.FiducialMarkers`: dictionary,
            size in mm at the camera's scale, ids, orientation as mounted).
        front_bar: ``"crank"``, ``"coupler"`` or ``"rocker"``: that bar lies in front of the
            others and hides the markers it does not carry where it crosses them (each joint's
            marker sits on its pin, in front of the bars it joins); None: markers on top.

    Raises:
        ValueError: for bad sizes or colours; in particular when a marker colour is not fully
            saturated (the tracker's coverage weighting needs ``max - min == 255``), when two
            markers' hues are closer than 60 deg, or when the background, links or pivots have
            colour (chroma above 24 of 255) of a hue within 40 deg of a marker's.
    """

    def __init__(
        self,
        camera: OrthographicCamera | PinholeCamera | None = None,
        mechanism: Linkage | None = None,
        *,
        marker_radius_px: float | None = None,
        link_width_px: int | None = None,
        pivot_radius_px: float | None = None,
        background: Any = (36, 36, 36),
        link_color: Any = (150, 150, 150),
        pivot_color: Any = (95, 95, 95),
        marker_colors: Any = DEFAULT_MARKER_COLORS,
        read_noise: float = 0.0,
        noise_rng: np.random.Generator | None = None,
        fiducials: FiducialMarkers | None = None,
        front_bar: str | None = None,
    ) -> None:
        self.camera = OrthographicCamera(STANDARD_POSE) if camera is None else camera
        self.mechanism = mechanism
        self.width, self.height = self.camera.width, self.camera.height
        # With a distorting lens, drawing happens on the ideal canvas, then is warped.
        self._warp = lens_warp(self.camera)
        self._draw_w, self._draw_h = (
            (self.width, self.height) if self._warp is None else self._warp.canvas_size
        )
        scale = self.camera.scale_mm_per_px
        if marker_radius_px is None:
            marker_radius_px = max(2.0, DEFAULT_MARKER_RADIUS_MM / scale)
        if link_width_px is None:
            link_width_px = max(1, round(DEFAULT_LINK_WIDTH_MM / scale))
        marker_radius_px = float(marker_radius_px)
        if not (math.isfinite(marker_radius_px) and marker_radius_px >= 1.0):
            raise ValueError(f"marker_radius_px={marker_radius_px!r} must be at least 1 px")
        if isinstance(link_width_px, bool) or int(link_width_px) != link_width_px:
            raise ValueError(f"link_width_px={link_width_px!r} must be a positive integer")
        if not 1 <= int(link_width_px) <= 1000:
            raise ValueError(f"link_width_px={link_width_px!r} must lie in 1..1000 px")
        if pivot_radius_px is None:
            pivot_radius_px = max(1.5, 0.8 * int(link_width_px))
        pivot_radius_px = float(pivot_radius_px)
        if not (math.isfinite(pivot_radius_px) and pivot_radius_px > 0):
            raise ValueError(f"pivot_radius_px={pivot_radius_px!r} must be a positive size")
        self.marker_radius_px = marker_radius_px
        self.link_width_px = int(link_width_px)
        self.pivot_radius_px = pivot_radius_px

        self.marker_colors = self._check_marker_colors(marker_colors)
        self.link_color = _rgb(link_color, "link_color")
        self.pivot_color = _rgb(pivot_color, "pivot_color")
        for name, color in (("link_color", self.link_color), ("pivot_color", self.pivot_color)):
            self._check_not_marker_hue(color, name)

        if isinstance(background, np.ndarray) and background.ndim == 3:
            if background.shape != (self.height, self.width, 3) or background.dtype != np.uint8:
                raise ValueError(
                    f"background image of shape {background.shape} and dtype "
                    f"{background.dtype} must be ({self.height}, {self.width}, 3) uint8 RGB"
                )
            self.background = np.ascontiguousarray(background).copy()
            self.background_color = None
        else:
            self.background_color = _rgb(background, "background")
            self._check_not_marker_hue(self.background_color, "background")
            self.background = np.empty((self.height, self.width, 3), np.uint8)
            self.background[:] = self.background_color
        self.background.setflags(write=False)
        # What is drawn on: the frame itself, or the lens's ideal canvas.
        if self._warp is None:
            self._canvas_background = self.background
        elif self.background_color is not None:
            self._canvas_background = np.empty((self._draw_h, self._draw_w, 3), np.uint8)
            self._canvas_background[:] = self.background_color
        else:
            self._canvas_background = self._warp.canvas_background(self.background)
        self._canvas_background.setflags(write=False)
        self._buffer = self._canvas_background.copy()
        self._frame = None if self._warp is None else self._warp.warp(self._buffer)
        # Rectangles (x0, y0, x1, y1) drawn on by the last render() / the current _draw().
        self._dirty: list[tuple[int, int, int, int]] = []
        self._rects: list[tuple[int, int, int, int]] = []
        # Extra pixels around each primitive's exact extent that anti-aliasing may touch.
        self._pad = 3

        self.front_bar = front_bar
        self.fiducials = fiducials
        self._fiducial_images: list[tuple[np.ndarray, float]] = []
        if fiducials is not None:
            self._fiducial_images = self._make_fiducials(fiducials, scale)
        self.read_noise = float(read_noise)
        if not (math.isfinite(self.read_noise) and 0.0 <= self.read_noise <= 64.0):
            raise ValueError(f"read_noise={read_noise!r} grey levels must lie in [0, 64]")
        self._noisy: np.ndarray | None = None
        self.set_noise_rng(noise_rng)
        # What the linkage looks like (links, pivots, guides, blocks): its own drawing(); the
        # default four-bar's without a mechanism.
        self._drawing = linkage_drawing(as_linkage(mechanism))
        bar_names = tuple(name for name, _, _ in self._drawing.bars)
        if front_bar is not None and front_bar not in bar_names:
            raise ValueError(f"front_bar={front_bar!r} must be None or one of {bar_names}")
        self._guides, self._blocks = self._fixed_geometry(as_linkage(mechanism))

    def _fixed_geometry(self, linkage: Any) -> tuple[list, list]:
        """Canvas pixels of the drawing's guides' ends, and its blocks' point index and half
        axes (at their reference centre), fixed for a camera: a block moves with its point."""
        d = self._drawing
        refs = [(c, c + along, c + across) for _, c, along, across in d.blocks]
        plane = [p for guide in d.guides for p in guide] + [p for ref in refs for p in ref]
        if not plane:
            return [], []
        px = np.asarray(
            self.camera.project(mechanism_to_world(np.array(plane), linkage)), dtype=float
        )
        if self._warp is not None:
            px = self._warp.to_canvas(px)
        n = 2 * len(d.guides)
        guides = [(px[2 * i], px[2 * i + 1]) for i in range(len(d.guides))]
        blocks = [
            (k, px[n + 3 * i + 1] - px[n + 3 * i], px[n + 3 * i + 2] - px[n + 3 * i])
            for i, (k, _, _, _) in enumerate(d.blocks)
        ]
        return guides, blocks

    def set_noise_rng(self, rng: np.random.Generator | None) -> None:
        """Use ``rng`` for the sensor noise from the next frame on (the bank is redrawn)."""
        self._noise = SensorNoise(self.read_noise, rng)

    # ------------------------------------------------------------------ validation
    def _check_marker_colors(self, colors: Any) -> tuple[tuple[int, int, int], ...]:
        items = check_marker_colors(colors)
        self._marker_hues = [_hue_deg(c) for c in items]
        return items

    def _check_not_marker_hue(self, color: tuple[int, int, int], name: str) -> None:
        if max(color) - min(color) <= 24:
            return
        hue = _hue_deg(color)
        for i, mhue in enumerate(self._marker_hues):
            if _hue_distance(hue, mhue) < 40.0:
                raise ValueError(
                    f"{name}={color} has hue {hue:.0f} deg, within 40 deg of marker {i} "
                    f"({self.marker_colors[i]}); use a grey or another hue"
                )

    # ------------------------------------------------------------------ drawing
    def _check_points(self, points_px: Any, *, exposure: bool = False) -> np.ndarray:
        pts = np.asarray(points_px, dtype=float)
        if pts.shape != (4, 2) and not (exposure and pts.ndim == 3 and pts.shape[1:] == (4, 2)):
            raise ValueError(
                "points_px must have shape (4, 2) for P0 (= A), P1, P2, B"
                + (" or (m, 4, 2) over an exposure" if exposure else "")
                + f"; got {pts.shape}"
            )
        if pts.ndim == 3 and pts.shape[0] < 1:
            raise ValueError("points_px over an exposure needs at least one instant")
        return pts if self._warp is None else self._warp.to_canvas(pts)

    def _fixed(self, u: float, v: float) -> tuple[int, int]:
        # Half-integer pixel centres -> OpenCV's integer centres, in 1/256 px.
        return (round((u - 0.5) * _ONE), round((v - 0.5) * _ONE))

    def _clip_segment(self, p: np.ndarray, q: np.ndarray, pad: float):
        """Liang-Barsky clip of segment p-q to the frame grown by pad; None when outside."""
        lo = np.array([-pad, -pad])
        hi = np.array([self._draw_w + pad, self._draw_h + pad])
        d = q - p
        t0, t1 = 0.0, 1.0
        for k in range(2):
            if d[k] == 0.0:
                if p[k] < lo[k] or p[k] > hi[k]:
                    return None
                continue
            ta, tb = (lo[k] - p[k]) / d[k], (hi[k] - p[k]) / d[k]
            if ta > tb:
                ta, tb = tb, ta
            t0, t1 = max(t0, ta), min(t1, tb)
            if t0 > t1:
                return None
        return p + t0 * d, p + t1 * d

    def _rect(self, umin: float, vmin: float, umax: float, vmax: float, grow: float) -> None:
        x0 = max(0, int(math.floor(umin - grow)) - self._pad)
        y0 = max(0, int(math.floor(vmin - grow)) - self._pad)
        x1 = min(self._draw_w, int(math.ceil(umax + grow)) + self._pad)
        y1 = min(self._draw_h, int(math.ceil(vmax + grow)) + self._pad)
        if x0 < x1 and y0 < y1:
            self._rects.append((x0, y0, x1, y1))

    def _line(self, img: np.ndarray, p: np.ndarray, q: np.ndarray, color, width: int) -> None:
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            return
        clipped = self._clip_segment(p, q, _CLIP_PAD_PX + width)
        if clipped is None:
            return
        p, q = clipped
        cv2.line(img, self._fixed(*p), self._fixed(*q), color, width, cv2.LINE_AA, SHIFT)
        half = width / 2.0 + 1.0
        # Behind a lens every changed pixel is warped again: cover a long diagonal link with
        # short pieces' rectangles rather than its whole bounding box.
        pieces = 1 if self._warp is None else max(1, int(np.hypot(*(q - p)) // 48.0))
        for k in range(pieces):
            a, b = p + (q - p) * (k / pieces), p + (q - p) * ((k + 1) / pieces)
            self._rect(min(a[0], b[0]), min(a[1], b[1]), max(a[0], b[0]), max(a[1], b[1]), half)

    def _disc(self, img: np.ndarray, c: np.ndarray, radius: float, color) -> None:
        if not np.all(np.isfinite(c)):
            return
        if not (
            -radius - 2 < c[0] < self._draw_w + radius + 2
            and -radius - 2 < c[1] < self._draw_h + radius + 2
        ):
            return
        cv2.circle(img, self._fixed(*c), round(radius * _ONE), color, -1, cv2.LINE_AA, SHIFT)
        self._rect(c[0], c[1], c[0], c[1], radius + 1.0)

    def _draw(self, img: np.ndarray, pts: np.ndarray) -> None:
        d, w = self._drawing, self.link_width_px
        self._rects = []
        for g0, g1 in self._guides:
            self._line(img, g0, g1, self.pivot_color, w)
        for k, along, across in self._blocks:
            c = pts[k]
            if np.all(np.isfinite(c)):
                corners = np.array([c - along - across, c + along - across,
                                    c + along + across, c - along + across])  # fmt: skip
                fixed = np.array([self._fixed(*p) for p in corners], dtype=np.int32)
                cv2.fillConvexPoly(img, fixed, self.link_color, cv2.LINE_AA, SHIFT)
                self._rect(*corners.min(axis=0), *corners.max(axis=0), 1.0)
        front = None
        for name, i, j in d.bars:
            if name == self.front_bar:
                front = (i, j)
            else:
                self._line(img, pts[i], pts[j], self.link_color, w)
        for k in d.pivots:
            self._disc(img, pts[k], self.pivot_radius_px, self.pivot_color)
        # A bar in front hides the markers it does not carry (module notes).
        carried = (0, 1, 2) if front is None else tuple(k for k in front if k < 3)
        self._draw_markers(img, pts, [k for k in range(3) if k not in carried])
        if front is not None:
            self._line(img, pts[front[0]], pts[front[1]], self.link_color, w)
        self._draw_markers(img, pts, [k for k in range(3) if k in carried])

    def _draw_markers(self, img: np.ndarray, pts: np.ndarray, which: list[int]) -> None:
        if self.fiducials is not None:
            # As mounted: each marker turns with the link it sits on (the drawing's mounts).
            for k, base in enumerate(self._drawing.mounts):
                if k in which:
                    point = pts[k]
                    angle = 0.0 if base is None else math.atan2(*(point - pts[base])[::-1])
                    self._fiducial(img, point, angle, self._fiducial_images[k])
            return
        for k, color in enumerate(self.marker_colors):
            if k in which:
                self._disc(img, pts[k], self.marker_radius_px, color)

    @staticmethod
    def _make_fiducials(
        fid: FiducialMarkers, scale_mm_per_px: float
    ) -> list[tuple[np.ndarray, float]]:
        """Each marker with its one-cell white quiet zone, RGB, at about 2 px per cell more
        than it shows (warped down bilinearly when drawn)."""
        cells = fid.bits + 2
        cell_px = fid.size_mm / scale_mm_per_px / cells
        if cell_px < 1.5:
            raise ValueError(
                f"fiducial size_mm={fid.size_mm:g} is {cell_px * cells:.3g} px at this camera: "
                f"{cell_px:.2g} px per cell; detection needs at least 1.5 (use larger markers)"
            )
        k = max(2, math.ceil(2 * cell_px))
        out = []
        for marker_id in fid.ids:
            black = cv2.aruco.generateImageMarker(fid.aruco_dictionary(), marker_id, cells * k,
                                                  borderBits=1)  # fmt: skip
            grey = cv2.copyMakeBorder(black, k, k, k, k, cv2.BORDER_CONSTANT, value=255)
            # Printed ink and paper: not quite 0 and 255.
            grey = (
                (
                    _FIDUCIAL_BLACK
                    + grey.astype(np.float32) * ((_FIDUCIAL_WHITE - _FIDUCIAL_BLACK) / 255.0)
                )
                .round()
                .astype(np.uint8)
            )
            out.append(np.ascontiguousarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)))
        scale = cell_px / k  # image px per source px
        return [(img, scale) for img in out]

    def _fiducial(self, img: np.ndarray, c: np.ndarray, angle: float, marker) -> None:
        """Draw a fiducial (its image and scale) centred at ``c`` [px], turned by ``angle``
        [rad, image axes], by a bilinear affine warp into the frame (sub-pixel placement)."""
        if not np.all(np.isfinite(c)):
            return
        src, scale = marker
        n = src.shape[0]
        half = 0.5 * n * scale * math.sqrt(2.0) + 2.0
        x0, y0 = int(math.floor(c[0] - half)), int(math.floor(c[1] - half))
        x1, y1 = int(math.ceil(c[0] + half)), int(math.ceil(c[1] + half))
        x0c, y0c = max(0, x0), max(0, y0)
        x1c, y1c = min(self._draw_w, x1), min(self._draw_h, y1)
        if x0c >= x1c or y0c >= y1c:
            return
        cos, sin = math.cos(angle) * scale, math.sin(angle) * scale
        # dst = R s (src - centre_src) + c, in OpenCV's integer pixel centres (-0.5 px).
        m = np.array([[cos, -sin, 0.0], [sin, cos, 0.0]])
        centre_src = np.array([n / 2.0 - 0.5, n / 2.0 - 0.5])
        m[:, 2] = (c - 0.5 - np.array([x0c, y0c])) - m[:, :2] @ centre_src
        roi = img[y0c:y1c, x0c:x1c]
        cv2.warpAffine(src, m, (x1c - x0c, y1c - y0c), dst=roi, flags=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_TRANSPARENT)  # fmt: skip
        self._rects.append((x0c, y0c, x1c, y1c))

    def _restore(self, buf: np.ndarray) -> None:
        bg = self._canvas_background
        for x0, y0, x1, y1 in self._dirty:
            buf[y0:y1, x0:x1] = bg[y0:y1, x0:x1]

    def _extent(self, pts: np.ndarray) -> tuple[int, int, int, int] | None:
        """The rectangle (x0, y0, x1, y1) that drawing any of the joint sets ``pts`` touches."""
        finite = pts[np.all(np.isfinite(pts), axis=-1)]
        if finite.size == 0:
            return None
        grow = max(self.marker_radius_px, self.pivot_radius_px, self.link_width_px / 2.0) + 2.0
        for src, scale in self._fiducial_images:  # a turned square: its half-diagonal
            grow = max(grow, 0.5 * src.shape[0] * scale * math.sqrt(2.0) + 3.0)
        for g0, g1 in self._guides:  # drawn every time
            finite = np.vstack([finite, g0, g1])
        for _, along, across in self._blocks:  # around their point
            grow = max(grow, float(np.abs(along).sum() + np.abs(across).sum()) + 2.0)
        self._rects = []
        self._rect(*finite.min(axis=0), *finite.max(axis=0), grow)
        return self._rects[0] if self._rects else None

    def _blur(self, buf: np.ndarray, pts: np.ndarray) -> None:
        """Draw the average of the frames of ``pts`` (m, 4, 2) into ``buf`` (motion blur);
        fiducials at instants at most :data:`_FIDUCIAL_BLUR_STEP_PX` apart (module notes)."""
        if self.fiducials is not None:
            pts = _finer_instants(pts, _FIDUCIAL_BLUR_STEP_PX)
        box = self._extent(pts)
        if box is None:
            self._rects = []
            return
        x0, y0, x1, y1 = box
        acc = np.zeros((y1 - y0, x1 - x0, 3), np.uint16)  # m <= 257 frames of 0..255 fit
        for sub in pts:
            self._restore(buf)
            self._draw(buf, sub)
            self._dirty = self._rects
            np.add(acc, buf[y0:y1, x0:x1], out=acc, casting="unsafe")
        self._restore(buf)
        m = pts.shape[0]
        buf[y0:y1, x0:x1] = (acc + m // 2) // m  # rounded mean
        self._rects = [box]

    def _add_noise(self, buf: np.ndarray) -> np.ndarray:
        """``buf`` plus the sensor noise, saturated, in a second persistent buffer."""
        if self._noisy is None:
            self._noisy = np.empty_like(buf)
        noisy = self._noisy
        noisy.setflags(write=True)
        self._noise.add(buf, noisy)
        noisy.setflags(write=False)
        return noisy

    def render(
        self, points_px: Any, *, out: np.ndarray | None = None, copy: bool = False
    ) -> np.ndarray:
        """Frame (H, W, 3) uint8 RGB of the joints ``[P0 (= A), P1, P2, B]`` in px, shape (4, 2).

        ``points_px`` of shape (m, 4, 2), the joints at m instants over the exposure, gives the
        motion-blurred frame (their average, module docstring); ``read_noise`` adds the sensor
        noise. Fast path: redraws only what changed on a persistent buffer. The returned array
        is that buffer (read-only, overwritten by the next call) unless ``copy=True`` (a new
        array) or ``out`` (an (H, W, 3) uint8 array the frame is copied into, and returned).
        Non-finite points are not drawn, nor the links that end at them.
        """
        pts = self._check_points(points_px, exposure=True)
        buf = self._buffer
        buf.setflags(write=True)
        previous = list(self._dirty)  # what the last frame drew: to be restored (and re-warped)
        if pts.ndim == 3 and pts.shape[0] > 1:
            self._blur(buf, pts)
        else:
            self._restore(buf)
            self._draw(buf, pts.reshape(4, 2))
        changed = previous + self._rects
        self._dirty = self._rects
        buf.setflags(write=False)
        if self._warp is not None:
            # Warp only where the canvas changed (a full 1920 x 1080 remap is about 40 ms).
            self._frame.setflags(write=True)
            self._warp.warp_regions(buf, changed, self._frame)
            self._frame.setflags(write=False)
            buf = self._frame
        if self.read_noise > 0:
            buf = self._add_noise(buf)
        if out is not None:
            if out.shape != buf.shape or out.dtype != np.uint8:
                raise ValueError(
                    f"out has shape {out.shape} and dtype {out.dtype}; it must be {buf.shape} uint8"
                )
            np.copyto(out, buf)
            return out
        return buf.copy() if copy else buf

    def render_full(self, points_px: Any) -> np.ndarray:
        """A new frame drawn from scratch on a copy of the background (no shared state), of
        one instant and without sensor noise: the ideal image."""
        pts = self._check_points(points_px)
        img = self._canvas_background.copy()
        self._draw(img, pts)  # its rectangles are ignored: render() keeps its own _dirty
        return img if self._warp is None else self._warp.warp(img)

    def render_state(self, p1_m: Any, p2_m: Any, *, full: bool = False, **kwargs: Any):
        """Frame from mechanism-plane joint positions [m] (needs ``mechanism``).

        The mechanism is placed as :func:`vsensor_env.vision.camera.mechanism_to_world` does by
        default; ``full=True`` uses :meth:`render_full`, otherwise :meth:`render` (``kwargs``).
        """
        if self.mechanism is None:
            raise ValueError("render_state needs the FrameRenderer's mechanism; none was given")
        px = joint_points_px(self.camera, self.mechanism, p1_m, p2_m)
        return self.render_full(px) if full else self.render(px, **kwargs)
