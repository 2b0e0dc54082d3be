"""The imaging model: what a real camera does to the renderer's ideal frames.

The renderer (:mod:`vsensor_env.vision.render`) draws a flat grey background, perfect marker
colours and a still camera. Real footage has a cluttered scene, uneven and changing light, a
colour cast, sensor noise, lossy compression, blur, a vibrating mount, things in front of the
markers and a rolling shutter. :class:`Imaging` describes any combination of these effects (one
frozen value, every effect off by default, each strength a number with a unit in its name);
:class:`ImagingModel` applies it to a video's frames, each effect with its own seeded generator
(like the uncertainty sources: switching one effect off leaves the others' draws unchanged).

Effects, in the order a camera applies them (:data:`EFFECTS` lists the keys):

=================  ====================================================================
scene              ``background`` (a real photograph: :data:`BACKGROUNDS`, or an image file),
                   ``distractors`` (marker-coloured objects in the scene, static),
                   ``occlusion_marker`` / ``occlusion_start_s`` / ``occlusion_s`` (a dark
                   foreign object over one marker for a while), ``bar_in_front`` (that bar,
                   crank, coupler or rocker, lies in front and hides the markers it does not
                   carry where it crosses them), ``shading`` (fraction of the
                   light lost across each marker disc: a lamp on one side)
timing             ``exposure_s`` (motion blur: the exposure, averaged over it),
                   ``readout_s`` (rolling shutter: row ``v`` is exposed at
                   ``t + readout_s * v / height``, v in px from the top edge)
camera             ``vibration_px`` / ``vibration_deg`` / ``vibration_hz`` (the whole image
                   shifted and rotated about its centre, sinusoidally, seeded phases),
                   ``defocus_px`` (disc point-spread function of that radius)
light and sensor   ``gradient`` (brightness varies by +-gradient across the frame, seeded
                   direction), ``flicker`` / ``flicker_hz`` (mains flicker: gain
                   ``1 + flicker sin(2 pi f t)``), ``exposure_step`` / ``exposure_step_hz``
                   (auto-exposure steps: the gain jumps by a factor ``1 +- step`` at seeded
                   Poisson times), ``red_gain`` / ``blue_gain`` (white-balance cast),
                   ``noise`` (Gaussian sensor noise, grey levels)
encoder            ``jpeg_quality`` (1-100) with ``chroma`` subsampling ("420", "422", "444"):
                   each frame through ``cv2.imencode``/``imdecode``, before the video encoder;
                   ``h264_crf`` (1-51): the video is written as H.264 by libx264 (PyAV, the
                   ``video`` extra) at that constant rate factor, 4:2:0, instead of ``mp4v``
                   (phones record at about 20-28; 35 and above is heavy compression)
=================  ====================================================================

A spec string (``vsensor render --imaging``) is ``key=value`` pairs separated by commas, and
may start with a preset name (:data:`PRESETS`: ``phone`` is the combined phone video)::

    background=coffee,distractors=2,gradient=0.3,noise=3,jpeg_quality=30
    phone,jpeg_quality=20

The truth written beside a video is the linkage's true geometry at the frame time ``t``: the
effects are errors for the tracker to survive (vibration moves the image, not the machine;
with a rolling shutter the markers are seen at their rows' times).

With every effect off (``Imaging()``) nothing changes: frames are bit-identical to the
renderer's.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from vsensor_env.vision.render import FRONT_BARS

__all__ = [
    "BACKGROUNDS",
    "EFFECTS",
    "PRESETS",
    "Imaging",
    "ImagingModel",
    "as_imaging",
    "background_photo",
    "marker_paths_px",
]

#: Photographs shipped with the package (``vsensor_env/vision/backgrounds``, licences in its
#: LICENSE.md): scikit-image's sample photos.
BACKGROUNDS = ("coffee", "astronaut", "chelsea", "rocket", "brick")
_BACKGROUND_DIR = Path(__file__).with_name("backgrounds")
MARKER_NAMES = ("P0", "P1", "P2")
_TEXT_FIELDS = ("background", "occlusion_marker", "bar_in_front", "chroma")
CHROMA_MODES = {
    "420": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420,
    "422": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_422,
    "444": cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444,
}
#: Grey [RGB] of the foreign object that hides a marker (a glove, a cable: no marker hue).
OCCLUDER_RGB = (70, 70, 70)
#: Occluder radius in marker radii.
OCCLUDER_SCALE = 1.6
#: Distractor radius in marker radii (larger than a tracker's search window around a marker).
DISTRACTOR_SCALE = 3.0

#: Per-effect constants mixed with the seed: each effect has its own generator.
STREAM_KEYS = {
    "distractors": 0x1A6E01,
    "shading": 0x1A6E02,
    "vibration": 0x1A6E03,
    "gradient": 0x1A6E04,
    "flicker": 0x1A6E05,
    "exposure_step": 0x1A6E06,
    "noise": 0x1A6E07,
}


def _background_path(name: str) -> Path:
    if name in BACKGROUNDS:
        return _BACKGROUND_DIR / f"{name}.jpg"
    path = Path(name)
    if not path.is_file():
        raise ValueError(
            f"imaging background={name!r} is neither a shipped photo ({', '.join(BACKGROUNDS)}) "
            "nor an image file"
        )
    return path


@dataclass(frozen=True)
class Imaging:
    """Which imaging effects act on the frames, and how strongly (module docstring).

    Every field is off at its default. Units are in the names: ``_px`` pixels, ``_deg``
    degrees, ``_s`` seconds, ``_hz`` hertz; ``gradient``, ``flicker``, ``exposure_step`` and
    ``shading`` are fractions of the brightness, ``noise`` is in grey levels (0-255),
    ``red_gain``/``blue_gain`` multiply those channels.
    """

    background: str | None = None
    distractors: int = 0
    occlusion_marker: str | None = None
    occlusion_start_s: float = 1.0
    occlusion_s: float = 0.0
    bar_in_front: str | None = None
    shading: float = 0.0
    exposure_s: float = 0.0
    readout_s: float = 0.0
    vibration_px: float = 0.0
    vibration_deg: float = 0.0
    vibration_hz: float = 8.0
    defocus_px: float = 0.0
    gradient: float = 0.0
    flicker: float = 0.0
    flicker_hz: float = 100.0
    exposure_step: float = 0.0
    exposure_step_hz: float = 0.5
    red_gain: float = 1.0
    blue_gain: float = 1.0
    noise: float = 0.0
    jpeg_quality: int = 0
    chroma: str = "420"
    h264_crf: int = 0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _TEXT_FIELDS:
                continue
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise ValueError(f"imaging {f.name}={value!r} must be a number")
            if not math.isfinite(value):
                raise ValueError(f"imaging {f.name}={value!r} must be finite")
        _check_range(self.distractors, "distractors", 0, 20, integer=True)
        _check_range(self.occlusion_start_s, "occlusion_start_s", 0.0, 1e6)
        _check_range(self.occlusion_s, "occlusion_s", 0.0, 1e6)
        _check_range(self.shading, "shading", 0.0, 0.9)
        _check_range(self.exposure_s, "exposure_s", 0.0, 1.0)
        _check_range(self.readout_s, "readout_s", 0.0, 1.0)
        _check_range(self.vibration_px, "vibration_px", 0.0, 100.0)
        _check_range(self.vibration_deg, "vibration_deg", 0.0, 10.0)
        _check_range(self.vibration_hz, "vibration_hz", 0.0, 1e4)
        _check_range(self.defocus_px, "defocus_px", 0.0, 20.0)
        _check_range(self.gradient, "gradient", 0.0, 0.9)
        _check_range(self.flicker, "flicker", 0.0, 0.9)
        _check_range(self.flicker_hz, "flicker_hz", 0.0, 1e4)
        _check_range(self.exposure_step, "exposure_step", 0.0, 0.9)
        _check_range(self.exposure_step_hz, "exposure_step_hz", 0.0, 100.0)
        _check_range(self.red_gain, "red_gain", 0.1, 4.0)
        _check_range(self.blue_gain, "blue_gain", 0.1, 4.0)
        _check_range(self.noise, "noise", 0.0, 64.0)
        _check_range(self.jpeg_quality, "jpeg_quality", 0, 100, integer=True)
        _check_range(self.h264_crf, "h264_crf", 0, 51, integer=True)
        if self.chroma not in CHROMA_MODES:
            raise ValueError(f"imaging chroma={self.chroma!r} must be one of {list(CHROMA_MODES)}")
        if self.occlusion_marker is not None and self.occlusion_marker not in MARKER_NAMES:
            raise ValueError(
                f"imaging occlusion_marker={self.occlusion_marker!r} must be one of {MARKER_NAMES}"
            )
        if self.bar_in_front is not None and self.bar_in_front not in FRONT_BARS:
            raise ValueError(
                f"imaging bar_in_front={self.bar_in_front!r} must be one of {FRONT_BARS}"
            )
        if self.background is not None:
            _background_path(self.background)  # fails now, not at the first frame

    # ------------------------------------------------------------------ spec strings
    @classmethod
    def parse(cls, text: str) -> Imaging:
        """An :class:`Imaging` from ``"key=value,..."``, optionally starting with a preset
        name (:data:`PRESETS`); ``""``, ``"none"`` and ``"off"`` are no effect."""
        text = str(text).strip()
        if text in ("", "none", "off"):
            return cls()
        items = [t.strip() for t in text.split(",") if t.strip()]
        base = cls()
        if items and "=" not in items[0]:
            name = items.pop(0)
            if name not in PRESETS:
                raise ValueError(
                    f"imaging preset {name!r} is unknown; presets: {', '.join(PRESETS)} "
                    f"(or key=value pairs: {', '.join(EFFECTS)})"
                )
            base = PRESETS[name]
        types = {f.name: f.type for f in fields(cls)}
        values: dict[str, Any] = {}
        for item in items:
            key, sep, raw = item.partition("=")
            key, raw = key.strip(), raw.strip()
            if not sep or key not in types:
                raise ValueError(
                    f"imaging item {item!r}: expected key=value with a key of {', '.join(EFFECTS)}"
                )
            values[key] = _parse_value(key, raw)
        return replace(base, **values)

    def to_dict(self) -> dict[str, Any]:
        """The effects that are on, as JSON (what metadata records); ``{}`` when all are off."""
        default = Imaging()
        return {k: v for k, v in asdict(self).items() if v != getattr(default, k)}

    @property
    def is_off(self) -> bool:
        return not self.to_dict()

    def __str__(self) -> str:
        return ",".join(f"{k}={v}" for k, v in self.to_dict().items()) or "none"


def _check_range(value: Any, name: str, lo: float, hi: float, *, integer: bool = False) -> None:
    if integer and int(value) != value:
        raise ValueError(f"imaging {name}={value!r} must be an integer in [{lo}, {hi}]")
    if not lo <= value <= hi:
        raise ValueError(f"imaging {name}={value!r} must lie in [{lo}, {hi}]")


def _parse_value(key: str, raw: str) -> Any:
    if key in _TEXT_FIELDS:
        return None if raw in ("none", "off", "") else raw
    try:
        number = float(raw)
    except ValueError:
        raise ValueError(f"imaging {key}={raw!r} must be a number") from None
    whole = key in ("distractors", "jpeg_quality", "h264_crf") and number.is_integer()
    return int(number) if whole else number


#: Keys of a spec string (the :class:`Imaging` fields).
EFFECTS = tuple(f.name for f in fields(Imaging))

#: Named combinations. ``phone``: what a phone filming a machine indoors gives (real-photo
#: background, uneven light with a warm cast, sensor noise, JPEG-grade compression, slight
#: defocus and a vibrating hand-held or clamped mount).
PRESETS: dict[str, Imaging] = {
    "phone": Imaging(
        background="coffee",
        gradient=0.3,
        flicker=0.05,
        red_gain=1.15,
        blue_gain=0.85,
        noise=3.0,
        jpeg_quality=40,
        defocus_px=1.0,
        vibration_px=1.0,
        vibration_deg=0.1,
    ),
}


def as_imaging(value: Imaging | str | Mapping[str, Any] | None) -> Imaging | None:
    """An :class:`Imaging` from itself, a spec string or a :meth:`Imaging.to_dict` dict;
    None (or no effect at all) stays None, so that callers keep their exact clean path."""
    if value is None:
        return None
    if isinstance(value, Imaging):
        spec = value
    elif isinstance(value, str):
        spec = Imaging.parse(value)
    elif isinstance(value, Mapping):
        unknown = sorted(set(value) - set(EFFECTS))
        if unknown:
            raise ValueError(f"imaging keys {unknown} are unknown; allowed: {', '.join(EFFECTS)}")
        spec = Imaging(**dict(value))
    else:
        raise ValueError(
            f"imaging={value!r} must be an Imaging, a spec string such as 'noise=3,jpeg_quality=30'"
            " or a dict of its fields"
        )
    return None if spec.is_off else spec


# --------------------------------------------------------------------------- backgrounds
@lru_cache(maxsize=8)
def _read_photo(path: str) -> np.ndarray:
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"imaging background {path!r} cannot be read as an image")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb.setflags(write=False)
    return rgb


def background_photo(name: str, width: int, height: int) -> np.ndarray:
    """The photo ``name`` (shipped, or an image file) covering a ``width`` x ``height`` frame:
    scaled to fill it, centre-cropped, RGB uint8."""
    photo = _read_photo(str(_background_path(name)))
    h, w = photo.shape[:2]
    scale = max(width / w, height / h)
    sw, sh = max(width, round(w * scale)), max(height, round(h * scale))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_CUBIC
    big = cv2.resize(photo, (sw, sh), interpolation=interp)
    x0, y0 = (sw - width) // 2, (sh - height) // 2
    return np.ascontiguousarray(big[y0 : y0 + height, x0 : x0 + width])


def marker_paths_px(camera: Any, mechanism: Any) -> np.ndarray:
    """Pixels (n, 2) of P0, the P1 circle and the P2 arc over a crank revolution: where the
    markers go (what :meth:`ImagingModel.background` keeps the distractors away from)."""
    from vsensor_env.uncertainty.sources import swept_marker_points_mm

    return np.asarray(camera.project(swept_marker_points_mm(mechanism)), float)


# --------------------------------------------------------------------------- the model
def _rng(seed: int | None, effect: str) -> np.random.Generator:
    if seed is None:
        return np.random.default_rng()
    return np.random.default_rng(np.random.SeedSequence([int(seed), STREAM_KEYS[effect]]))


def _disc_kernel(radius: float) -> np.ndarray:
    """A normalised disc of ``radius`` px, anti-aliased by 8 x 8 supersampling."""
    n = int(math.ceil(radius))
    s = 8
    ax = (np.arange((2 * n + 1) * s) + 0.5) / s - (n + 0.5)
    xx, yy = np.meshgrid(ax, ax)
    inside = (xx * xx + yy * yy <= radius * radius).astype(np.float32)
    k = inside.reshape(2 * n + 1, s, 2 * n + 1, s).mean(axis=(1, 3))
    return (k / k.sum()).astype(np.float32)


class ImagingModel:
    """Applies an :class:`Imaging` to the frames of one video (or one env episode).

    Arguments:
        imaging: the effects (an :class:`Imaging`, a spec string or a dict).
        width, height: the frame size [px].
        marker_radius_px: the markers' radius [px] (sizes the occluder, shading, distractors).
        marker_colors: the three marker RGB colours (the distractors take them).
        seed: seeds every effect's generator (None: fresh entropy).

    Use :meth:`background` for the scene behind the linkage, then :meth:`render` for each
    frame (or :meth:`process` on a frame drawn elsewhere). Frames are RGB uint8.
    """

    def __init__(
        self,
        imaging: Imaging | str | Mapping[str, Any],
        *,
        width: int,
        height: int,
        marker_radius_px: float,
        marker_colors: Any = ((255, 0, 0), (0, 255, 0), (0, 0, 255)),
        seed: int | None = None,
    ) -> None:
        spec = as_imaging(imaging)
        self.spec = Imaging() if spec is None else spec
        self.width, self.height = int(width), int(height)
        self.marker_radius_px = float(marker_radius_px)
        self.marker_colors = tuple(tuple(int(v) for v in c) for c in marker_colors)
        self.seed = seed
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Restart every effect's generator (a new episode); ``seed=None`` keeps the seed."""
        if seed is not None:
            self.seed = seed
        s, seed = self.spec, self.seed
        rngs = {k: _rng(seed, k) for k in STREAM_KEYS}
        self._distractor_rng = rngs["distractors"]
        angle = float(rngs["shading"].uniform(0.0, 2.0 * math.pi))
        #: Unit image direction (u, v) along which the marker shading's light loss grows.
        self.light_direction = np.array([math.cos(angle), math.sin(angle)])
        vib = rngs["vibration"]
        self._vib_phase = vib.uniform(0.0, 2.0 * math.pi, 3)
        self._vib_freq = s.vibration_hz * vib.uniform(0.8, 1.25, 3)
        self._gradient_angle = float(rngs["gradient"].uniform(0.0, 2.0 * math.pi))
        self._flicker_phase = float(rngs["flicker"].uniform(0.0, 2.0 * math.pi))
        self._ae_rng = rngs["exposure_step"]
        self._ae_gain, self._ae_next = 1.0, self._next_step(0.0)
        self._noise = None
        if s.noise > 0:
            from vsensor_env.vision.render import SensorNoise

            self._noise = SensorNoise(s.noise, rngs["noise"])
        self._gain_field: np.ndarray | None = None
        self._kernel = _disc_kernel(s.defocus_px) if s.defocus_px > 0 else None

    # ------------------------------------------------------------------ scene
    def background(self, keep_out_px: Any = None, base: Any = (36, 36, 36)) -> Any:
        """The scene behind the linkage: the photo (or ``base``, the renderer's background
        colour) with the distractors drawn at seeded places at least a distractor and three
        marker radii away from every point of ``keep_out_px`` (n, 2) (where the markers
        go). Returns ``base`` unchanged when neither effect is on."""
        s = self.spec
        if s.background is None and s.distractors == 0:
            return base
        if s.background is not None:
            img = background_photo(s.background, self.width, self.height)
        else:
            img = np.empty((self.height, self.width, 3), np.uint8)
            img[:] = base
        if s.distractors:
            self._draw_distractors(img, keep_out_px)
        return img

    def _draw_distractors(self, img: np.ndarray, keep_out_px: Any) -> None:
        rng = self._distractor_rng
        r = DISTRACTOR_SCALE * self.marker_radius_px
        keep = np.empty((0, 2)) if keep_out_px is None else np.asarray(keep_out_px, float)
        clearance = r + 3.0 * self.marker_radius_px
        placed = 0
        for _ in range(200 * self.spec.distractors):
            c = rng.uniform([r, r], [self.width - r, self.height - r])
            if keep.size and np.min(np.hypot(*(keep - c).T)) < clearance:
                continue
            color = self.marker_colors[placed % len(self.marker_colors)]
            if placed % 2:  # a box
                half = r * 0.9
                p0 = tuple(int(round(v)) for v in c - half)
                p1 = tuple(int(round(v)) for v in c + half)
                cv2.rectangle(img, p0, p1, color, -1, cv2.LINE_AA)
            else:  # a round object
                centre = tuple(int(round(v * 256)) for v in c)
                cv2.circle(img, centre, int(round(r * 256)), color, -1, cv2.LINE_AA, 8)
            placed += 1
            if placed == self.spec.distractors:
                return
        raise ValueError(
            f"imaging distractors={self.spec.distractors}: no room for them outside the "
            "markers' paths in this frame; use fewer"
        )

    # ------------------------------------------------------------------ per frame
    def render(
        self, renderer: Any, joints_at: Callable[[float], np.ndarray], time_s: float
    ) -> np.ndarray:
        """Frame at ``time_s`` (a new RGB array): ``renderer`` (a
        :class:`~vsensor_env.vision.render.FrameRenderer`) draws ``joints_at(offset_s)``,
        the joints (4, 2) px, or (m, 4, 2) over the exposure ending ``offset_s`` after the
        frame time; with a rolling shutter each band of rows is drawn at its own time."""
        if self.spec.readout_s > 0:
            frame = self._rolling(renderer, joints_at)
        else:
            frame = renderer.render(joints_at(0.0), copy=True)
        centre = np.asarray(joints_at(0.0), float)
        return self.process(frame, time_s, centre[-1] if centre.ndim == 3 else centre)

    def _rolling(self, renderer: Any, joints_at: Callable[[float], np.ndarray]) -> np.ndarray:
        # Bands of rows small enough that no joint moves more than 0.25 px between bands.
        h, readout = self.height, self.spec.readout_s
        a, b = (np.asarray(joints_at(t), float).reshape(-1, 4, 2)[-1] for t in (0.0, readout))
        speed = float(np.nanmax(np.hypot(*(b - a).T), initial=0.0)) / readout  # px/s
        band = int(np.clip(0.25 * h / (readout * max(speed, 1e-9)), 1, 32))
        frame = renderer.render(joints_at(0.0), copy=True)
        rows = self._drawn_rows(renderer, joints_at)
        for y0 in range(0, h, band):
            y1 = min(h, y0 + band)
            if rows is not None and (y1 <= rows[0] or y0 >= rows[1]):
                continue  # background only, at every time of the readout
            drawn = renderer.render(joints_at(readout * (0.5 * (y0 + y1)) / h))
            frame[y0:y1] = drawn[y0:y1]
        return frame

    def _drawn_rows(self, renderer: Any, joints_at: Callable[[float], np.ndarray]):
        """Rows ``(first, end)`` the linkage can cover during the readout, or None (behind a
        lens, where drawing and rows do not map simply)."""
        if getattr(renderer, "_warp", None) is not None:
            return None
        times = np.linspace(0.0, self.spec.readout_s, 9)
        v = np.concatenate([np.asarray(joints_at(t), float)[..., 1].ravel() for t in times])
        v = v[np.isfinite(v)]
        if v.size == 0:
            return (0, 0)
        grow = max(renderer.marker_radius_px, renderer.pivot_radius_px) + renderer.link_width_px
        grow += 4.0 + 0.5 * np.ptp(v) / 8  # anti-aliasing, and motion between the samples
        return (int(v.min() - grow), int(math.ceil(v.max() + grow)))

    def process(self, frame: np.ndarray, time_s: float, joints_px: Any) -> np.ndarray:
        """The effects after drawing, on an RGB uint8 frame of the joints ``joints_px``
        (4, 2) at ``time_s`` [s]; returns a new array (``frame`` is not changed)."""
        s = self.spec
        out = np.array(frame, dtype=np.uint8, copy=True)
        pts = np.asarray(joints_px, float).reshape(-1, 2)[:3]
        if s.shading > 0:
            self._shade_markers(out, pts)
        if s.occlusion_marker is not None and s.occlusion_s > 0:
            if s.occlusion_start_s <= time_s < s.occlusion_start_s + s.occlusion_s:
                c = pts[MARKER_NAMES.index(s.occlusion_marker)]
                if np.all(np.isfinite(c)):
                    r = OCCLUDER_SCALE * self.marker_radius_px
                    centre = tuple(int(round((v - 0.5) * 256)) for v in c)
                    cv2.circle(out, centre, int(round(r * 256)), OCCLUDER_RGB, -1, cv2.LINE_AA, 8)
        if s.vibration_px > 0 or s.vibration_deg > 0:
            out = self._vibrate(out, time_s)
        if self._kernel is not None:
            out = cv2.filter2D(out, -1, self._kernel, borderType=cv2.BORDER_REFLECT)
        gain = self._gain(time_s)
        if isinstance(gain, tuple):  # one gain per channel: a diagonal colour transform
            out = cv2.transform(out, np.diag(np.array(gain, np.float32)))
        elif gain is not None:
            lit = out.astype(np.float32)
            cv2.multiply(lit, gain, dst=lit)
            out = cv2.convertScaleAbs(lit)  # rounded, saturated to 0..255
        if self._noise is not None:
            self._noise.add(out, out)
        if s.jpeg_quality > 0:
            out = self._jpeg(out)
        return out

    def _shade_markers(self, out: np.ndarray, pts: np.ndarray) -> None:
        """Each marker disc darkened linearly across it, from 0 to ``shading`` along the
        seeded light direction (only the disc's own coverage is shaded)."""
        r = self.marker_radius_px
        n = int(math.ceil(r)) + 2
        for c in pts:
            if not np.all(np.isfinite(c)):
                continue
            x0, y0 = int(math.floor(c[0])) - n, int(math.floor(c[1])) - n
            x1, y1 = x0 + 2 * n + 1, y0 + 2 * n + 1
            if x0 < 0 or y0 < 0 or x1 > self.width or y1 > self.height:
                continue
            mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
            centre = (round((c[0] - 0.5 - x0) * 256), round((c[1] - 0.5 - y0) * 256))
            cv2.circle(mask, centre, round(r * 256), 255, -1, cv2.LINE_AA, 8)
            yy, xx = np.mgrid[y0:y1, x0:x1] + 0.5
            along = (
                (xx - c[0]) * self.light_direction[0] + (yy - c[1]) * self.light_direction[1]
            ) / r
            loss = self.spec.shading * np.clip(0.5 + 0.5 * along, 0.0, 1.0)
            gain = 1.0 - loss * (mask / 255.0)
            patch = out[y0:y1, x0:x1]
            patch[:] = np.clip(patch * gain[..., None] + 0.5, 0, 255).astype(np.uint8)

    def vibration_at(self, time_s: float) -> tuple[float, float, float]:
        """The camera's image shift ``(du, dv)`` [px] and rotation [deg] at ``time_s``."""
        s = self.spec
        w = np.sin(2.0 * math.pi * self._vib_freq * time_s + self._vib_phase)
        return (s.vibration_px * w[0], s.vibration_px * w[1], s.vibration_deg * w[2])

    def _vibrate(self, out: np.ndarray, time_s: float) -> np.ndarray:
        du, dv, rot = self.vibration_at(time_s)
        m = cv2.getRotationMatrix2D((self.width / 2.0, self.height / 2.0), rot, 1.0)
        m[:, 2] += (du, dv)
        return cv2.warpAffine(
            out, m, (self.width, self.height), flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REFLECT101,
        )  # fmt: skip

    def _next_step(self, t: float) -> float:
        rate = self.spec.exposure_step_hz
        if self.spec.exposure_step <= 0 or rate <= 0:
            return math.inf
        return t + float(self._ae_rng.exponential(1.0 / rate))

    def _gain(self, time_s: float) -> np.ndarray | tuple[float, float, float] | None:
        """The light's gain: per pixel and channel (H, W, 3) float32 with a gradient, else
        one per channel (R, G, B), or None when the light is ideal."""
        s = self.spec
        scalar = 1.0
        if s.flicker > 0:
            scalar *= 1.0 + s.flicker * math.sin(
                2.0 * math.pi * s.flicker_hz * time_s + self._flicker_phase
            )
        while time_s >= self._ae_next:  # auto-exposure steps, up or down, kept in [0.5, 2]
            up = self._ae_rng.random() < 0.5
            factor = (1.0 + s.exposure_step) if up else 1.0 / (1.0 + s.exposure_step)
            self._ae_gain = float(np.clip(self._ae_gain * factor, 0.5, 2.0))
            self._ae_next = self._next_step(self._ae_next)
        scalar *= self._ae_gain
        channels = (s.red_gain * scalar, scalar, s.blue_gain * scalar)
        if s.gradient <= 0:
            return None if channels == (1.0, 1.0, 1.0) else channels
        if self._gain_field is None:
            yy, xx = np.mgrid[0 : self.height, 0 : self.width].astype(np.float32) + 0.5
            cx, cy = self.width / 2.0, self.height / 2.0
            half = 0.5 * math.hypot(self.width, self.height)
            a = self._gradient_angle
            along = ((xx - cx) * math.cos(a) + (yy - cy) * math.sin(a)) / half
            field = (1.0 + s.gradient * along).astype(np.float32)
            self._gain_field = cv2.merge([field, field, field])
        if channels == (1.0, 1.0, 1.0):
            return self._gain_field
        return cv2.multiply(self._gain_field, (*channels, 0.0))

    def _jpeg(self, out: np.ndarray) -> np.ndarray:
        s = self.spec
        params = [
            cv2.IMWRITE_JPEG_QUALITY, int(s.jpeg_quality),
            cv2.IMWRITE_JPEG_SAMPLING_FACTOR, CHROMA_MODES[s.chroma],
        ]  # fmt: skip
        # JPEG's YCbCr weights expect BGR order.
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(out, cv2.COLOR_RGB2BGR), params)
        if not ok:
            raise RuntimeError("cv2.imencode failed to JPEG-encode a frame")
        return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
