"""Seeded random sources of the measurement uncertainty (the engines of the env wrappers).

* :class:`CameraPoseSource`: camera-pose deviations around a base pose, drawn per episode,
  with out-of-frame poses resampled (:func:`pose_in_frame`);
* :class:`CrankLengthSource`: the crank-length error dL [mm] of the px -> mm calibration;
* :class:`CentroidSource`: detected-centroid offsets (3, 2) [px] per frame;
* :class:`MarkerDropoutSource`: bursts of frames in which one marker is lost (occlusion,
  glare), drawn per frame.

**Seeding.** Each source has its own generator,
``np.random.default_rng(np.random.SeedSequence([seed, STREAM_KEYS[source]]))``, rebuilt whenever
it is seeded with an integer; ``seed(None)`` keeps the stream (a first unseeded use takes fresh
OS entropy). Every draw takes standard normals in a fixed order whatever the specs (six per
pose attempt, one for dL, six per frame for the centroids, three uniforms per frame for the
dropouts), so switching one source off or fixing it leaves the other sources' values unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import lru_cache
from typing import Any

import numpy as np

from vsensor_env.physics.joints import moving_joints
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.uncertainty.specs import (
    Fixed,
    Gaussian,
    Spec,
    SpecLike,
    _apply,
    as_spec,
    spec_to_dict,
)
from vsensor_env.uncertainty.tables import CENTROID_OFFSETS, POSE_OFFSETS
from vsensor_env.vision.camera import CameraPose, mechanism_to_world
from vsensor_env.vision.markers import DEFAULT_MARKER_RADIUS_MM

__all__ = [
    "FRAME_CHECK_SAMPLES",
    "OUT_OF_FRAME_POLICIES",
    "STREAM_KEYS",
    "CameraPoseSource",
    "CentroidSource",
    "CrankLengthSource",
    "MarkerDropoutSource",
    "dropout_spec",
    "pose_in_frame",
    "source_rng",
    "swept_marker_points_mm",
]

#: Per-source constants mixed with the reset seed: every source has its own stream.
STREAM_KEYS: dict[str, int] = {
    "camera_pose": 0xCA3E7A,
    "crank_length": 0x1E6C7A,
    "centroid": 0xCE7701,
    "dropout": 0xD20F07,
    "pixel_noise": 0x9A15E0,
}

OUT_OF_FRAME_POLICIES = ("resample", "keep")
#: Crank angles checked by :func:`pose_in_frame` over one revolution.
FRAME_CHECK_SAMPLES = 360


def source_rng(seed: int | None, source: str) -> np.random.Generator:
    """The generator of one source for a reset seed (``None``: fresh OS entropy)."""
    if seed is None:
        return np.random.default_rng()
    return np.random.default_rng(np.random.SeedSequence([_check_seed(seed), STREAM_KEYS[source]]))


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed={seed!r} must be None or a non-negative integer")
    return int(seed)


# --------------------------------------------------------------------------- frame check
@lru_cache(maxsize=16)
def _swept_cached(mechanism: FourBarMechanism, samples: int) -> np.ndarray:
    pts = swept_marker_points_mm(mechanism, samples)
    pts.flags.writeable = False
    return pts


def swept_marker_points_mm(
    mechanism: FourBarMechanism, samples: int = FRAME_CHECK_SAMPLES
) -> np.ndarray:
    """World points [mm] of P0, the P1 circle and the P2 arc over one crank revolution."""
    theta = np.linspace(0.0, 2.0 * np.pi, samples, endpoint=False)
    p1, p2 = moving_joints(mechanism, theta)
    pts = np.vstack([[[0.0, 0.0]], p1, p2])
    return mechanism_to_world(pts, mechanism)


def pose_in_frame(
    camera, mechanism: FourBarMechanism, margin_px: float | None = None, *, _swept=None
) -> bool:
    """True when every marker stays inside the frame over a whole crank revolution.

    ``margin_px`` defaults to the marker radius (the renderer's 9 mm at this camera's scale),
    so that a marker disc is never cut by the frame edge.
    """
    swept = swept_marker_points_mm(mechanism) if _swept is None else _swept
    margin = DEFAULT_MARKER_RADIUS_MM / camera.scale_mm_per_px if margin_px is None else margin_px
    px = camera.project(swept)
    return bool(np.all(camera.visible(px, margin)))


# ------------------------------------------------------------------------------- sources
class CameraPoseSource:
    """Draws camera-pose deviations around a base pose (the engine of the pose wrapper).

    Also used directly by :mod:`vsensor_env.datasets`, so that datasets and wrapped envs draw
    the same values for the same seed.
    """

    name = "camera_pose"

    def __init__(
        self,
        specs: Mapping[str, SpecLike],
        *,
        out_of_frame: str = "resample",
        margin_px: float | None = None,
        max_attempts: int = 1000,
    ) -> None:
        unknown = set(specs) - set(POSE_OFFSETS)
        if unknown:
            raise ValueError(f"unknown camera offsets {sorted(unknown)}; allowed: {POSE_OFFSETS}")
        self.specs: dict[str, Spec] = {k: as_spec(specs.get(k), k) for k in POSE_OFFSETS}
        if out_of_frame not in OUT_OF_FRAME_POLICIES:
            raise ValueError(
                f"out_of_frame={out_of_frame!r} must be one of {OUT_OF_FRAME_POLICIES}"
            )
        if margin_px is not None and not (math.isfinite(margin_px) and margin_px >= 0):
            raise ValueError(f"margin_px={margin_px!r} must be None or a finite number >= 0 px")
        if isinstance(max_attempts, bool) or int(max_attempts) != max_attempts or max_attempts < 1:
            raise ValueError(f"max_attempts={max_attempts!r} must be a positive integer")
        self.out_of_frame = out_of_frame
        self.margin_px = margin_px
        self.max_attempts = int(max_attempts)
        self.rng: np.random.Generator | None = None
        self._camera = None

    def bind(self, camera, mechanism: FourBarMechanism) -> None:
        """Deviations are taken around ``camera.pose``, with its intrinsics."""
        self._camera = camera
        self.base_pose: CameraPose = camera.pose
        self._mechanism = mechanism
        self._swept = _swept_cached(mechanism, FRAME_CHECK_SAMPLES)  # one per mechanism

    def seed(self, seed: int | None) -> None:
        if seed is not None or self.rng is None:
            self.rng = source_rng(seed, self.name)

    def draw(self) -> tuple[CameraPose, dict[str, float], int, bool]:
        """``(pose, offsets, resamples, in_frame)`` for one episode."""
        if self._camera is None:
            raise RuntimeError("CameraPoseSource.bind(camera, mechanism) must be called first")
        if self.rng is None:
            self.seed(None)
        random = any(s is not None and s.is_random for s in self.specs.values())
        for attempt in range(self.max_attempts):
            z = self.rng.standard_normal(len(POSE_OFFSETS))
            offsets = {k: float(_apply(self.specs[k], z[i])) for i, k in enumerate(POSE_OFFSETS)}
            pose = self.base_pose.offset(**offsets)
            try:
                camera = self._camera.with_pose(pose)
            except ValueError:  # degenerate pose (e.g. looking straight down)
                if self.out_of_frame == "keep" or not random:
                    raise
                continue
            inside = pose_in_frame(camera, self._mechanism, self.margin_px, _swept=self._swept)
            if inside or self.out_of_frame == "keep":
                return pose, offsets, attempt, inside
            if not random:
                raise ValueError(
                    f"the fixed camera offsets {offsets} put a marker out of the frame during a "
                    "crank revolution and cannot be resampled; pass out_of_frame='keep' to use "
                    "them anyway"
                )
        raise ValueError(
            f"no in-frame camera pose in {self.max_attempts} draws of "
            f"{ {k: spec_to_dict(s) for k, s in self.specs.items()} }; reduce the deviations, "
            "raise max_attempts, or pass out_of_frame='keep'"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            **{k: spec_to_dict(s) for k, s in self.specs.items()},
            "out_of_frame": self.out_of_frame,
            "margin_px": self.margin_px,
            "max_attempts": self.max_attempts,
        }


class CrankLengthSource:
    """Draws the error dL [mm] of the crank length assumed by the px -> mm calibration."""

    name = "crank_length"

    def __init__(self, spec: SpecLike) -> None:
        self.spec = as_spec(spec, "delta_L_mm")
        self.rng: np.random.Generator | None = None

    def seed(self, seed: int | None) -> None:
        if seed is not None or self.rng is None:
            self.rng = source_rng(seed, self.name)

    def draw(self) -> float:
        if self.rng is None:
            self.seed(None)
        return float(_apply(self.spec, self.rng.standard_normal()))

    def to_dict(self) -> dict[str, Any]:
        return {"delta_L_mm": spec_to_dict(self.spec)}


class CentroidSource:
    """Draws detected-centroid offsets (3, 2) [px] per frame: rows P0, P1, P2; columns du, dv."""

    name = "centroid"

    def __init__(self, spec: SpecLike | Mapping[str, SpecLike]) -> None:
        if isinstance(spec, Mapping) and "type" not in spec:
            unknown = set(spec) - set(CENTROID_OFFSETS)
            if unknown:
                raise ValueError(
                    f"unknown centroid offsets {sorted(unknown)}; allowed: {CENTROID_OFFSETS}"
                )
            specs = [as_spec(spec.get(k), k) for k in CENTROID_OFFSETS]
        else:
            specs = [as_spec(spec, "centroid")] * len(CENTROID_OFFSETS)
        self.specs: list[Spec] = specs
        # Vectorised spec application: value = mean + std * z, or the fixed value.
        self._scale = np.array([s.std if isinstance(s, Gaussian) else 0.0 for s in specs])
        self._shift = np.array(
            [
                s.mean if isinstance(s, Gaussian) else (s.value if isinstance(s, Fixed) else 0.0)
                for s in specs
            ]
        )
        self.rng: np.random.Generator | None = None

    def seed(self, seed: int | None) -> None:
        if seed is not None or self.rng is None:
            self.rng = source_rng(seed, self.name)

    def draw(self, n: int, *, out: np.ndarray | None = None) -> np.ndarray:
        """Offsets for the next ``n`` frames, (n, 3, 2) px (the same stream as n single draws).

        ``out``: a C-contiguous float64 (n, 3, 2) array to fill instead of a new one (the same
        numbers; the vector env refills its per-env blocks in place this way).
        """
        if self.rng is None:
            self.seed(None)
        if out is None:
            z = self.rng.standard_normal((n, len(CENTROID_OFFSETS)))
            return (self._shift + self._scale * z).reshape(n, 3, 2)
        z = out.view()
        z.shape = (n, len(CENTROID_OFFSETS))  # raises if out is not contiguous (no copy)
        self.rng.standard_normal(out=z)
        z *= self._scale
        z += self._shift  # shift + scale z, in place
        return out

    def to_dict(self) -> dict[str, Any]:
        return {k: spec_to_dict(s) for k, s in zip(CENTROID_OFFSETS, self.specs)}


#: Keys of a marker-dropout spec (:func:`dropout_spec`).
DROPOUT_KEYS = ("rate_hz", "mean_duration_s", "markers")


def dropout_spec(value: Any) -> dict[str, Any] | None:
    """Normalise a marker-dropout spec: None / ``"off"`` / ``{"type": "off"}`` is off, else a
    mapping ``{"rate_hz", "mean_duration_s"[, "markers"]}`` (see :class:`MarkerDropoutSource`)
    checked and returned as a JSON-able dict with ``"type": "bursts"``."""
    if value is None or value == "off":
        return None
    if isinstance(value, MarkerDropoutSource):
        return value.to_dict()
    if not isinstance(value, Mapping):
        raise ValueError(
            f"dropout={value!r} must be None, 'off' or a mapping with {list(DROPOUT_KEYS)}"
        )
    rest = {k: v for k, v in value.items() if k != "type"}
    if value.get("type", "bursts") == "off":
        return None
    if value.get("type", "bursts") != "bursts":
        raise ValueError(f"dropout type {value.get('type')!r} must be 'bursts' or 'off'")
    unknown = set(rest) - set(DROPOUT_KEYS)
    if unknown or not {"rate_hz", "mean_duration_s"} <= set(rest):
        raise ValueError(
            f"dropout={dict(value)!r} needs rate_hz and mean_duration_s (optional markers); "
            f"allowed keys: {list(DROPOUT_KEYS)}"
        )
    return MarkerDropoutSource(**rest).to_dict()


class MarkerDropoutSource:
    """Bursts of frames in which one marker is lost (NaN, as a marker the tracker misses).

    While no burst runs, a burst starts at each frame with probability ``rate_hz / fps``; it
    hides one marker, picked uniformly from ``markers`` (0 = P0, 1 = P1, 2 = P2; losing P0
    loses both points, which are relative to it), for a geometric number of frames of mean
    ``mean_duration_s * fps`` (at least one). Every frame takes three uniforms (start, marker,
    length) whether or not they are used, so the stream does not depend on the state. A reset
    (:meth:`seed`) ends the running burst. :meth:`bind` gives the frame rate [Hz].

    Arguments:
        rate_hz: burst starts per second of burst-free time [1/s], >= 0.
        mean_duration_s: mean burst length [s], > 0.
        markers: the markers that may be lost.
    """

    name = "dropout"

    def __init__(self, rate_hz: float, mean_duration_s: float, *, markers: Any = (0, 1, 2)) -> None:
        rate, mean = float(rate_hz), float(mean_duration_s)
        if not (math.isfinite(rate) and rate >= 0):
            raise ValueError(f"rate_hz={rate_hz!r} must be a finite number >= 0 bursts/s")
        if not (math.isfinite(mean) and mean > 0):
            raise ValueError(f"mean_duration_s={mean_duration_s!r} s must be positive")
        try:
            chosen = tuple(int(m) for m in markers)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"markers={markers!r} must be a sequence of 0, 1, 2") from exc
        if not chosen or any(m not in (0, 1, 2) for m in chosen) or len(set(chosen)) != len(chosen):
            raise ValueError(f"markers={markers!r} must be distinct marker indices among 0, 1, 2")
        self.rate_hz, self.mean_duration_s, self.markers = rate, mean, chosen
        self.rng: np.random.Generator | None = None
        self.frame_rate: float | None = None
        self._marker, self._left = 0, 0

    def bind(self, frame_rate: float) -> None:
        """The camera frame rate [Hz] the per-frame probabilities are taken at."""
        fps = float(frame_rate)
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"frame_rate={frame_rate!r} Hz must be positive")
        self.frame_rate = fps

    def seed(self, seed: int | None) -> None:
        if seed is not None or self.rng is None:
            self.rng = source_rng(seed, self.name)
        self._marker, self._left = 0, 0

    def draw(self, n: int) -> np.ndarray:
        """Lost-marker flags (n, 3) bool for the next ``n`` frames (the same as n single draws)."""
        if self.frame_rate is None:
            raise RuntimeError("MarkerDropoutSource.bind(frame_rate) must be called first")
        if self.rng is None:
            self.seed(None)
        u = self.rng.random((n, 3))
        p_start = min(1.0, self.rate_hz / self.frame_rate)
        q = min(1.0, 1.0 / (self.mean_duration_s * self.frame_rate))  # ends per frame
        lost = np.zeros((n, 3), dtype=bool)
        marker, left = self._marker, self._left
        for k in range(n):
            if left == 0 and u[k, 0] < p_start:
                marker = self.markers[min(int(u[k, 1] * len(self.markers)), len(self.markers) - 1)]
                # Geometric length >= 1 with mean 1 / q (inverse CDF of the uniform).
                left = 1 if q >= 1.0 else 1 + int(math.log1p(-u[k, 2]) / math.log1p(-q))
            if left > 0:
                lost[k, marker] = True
                left -= 1
        self._marker, self._left = marker, left
        return lost

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": "bursts",
            "rate_hz": self.rate_hz,
            "mean_duration_s": self.mean_duration_s,
            "markers": list(self.markers),
        }
