"""The marker tracker a camera's frames get: one construction for ``vsensor track``
(:func:`~vsensor_env.apps.video.track_video`), ``vsensor watch``
(:class:`~vsensor_env.live.LiveSensor`) and the env's pixels mode with an imaging model
(:class:`~vsensor_env.envs.fourbar_v0.FourBarVisionEnv`), so that the same footage is tracked
the same way by each.

Colour discs get :class:`~vsensor_env.vision.tracking.FootageTracker` (a colour model learnt
from the footage, search gated by the linkage, a per-marker confidence), from the nominal hues
or from a marker model (``vsensor calibrate-markers``); printed fiducials get
:class:`~vsensor_env.vision.tracking.FiducialTracker`, told the exposure for the motion blur.
Decoded video is BGR (``bgr=True``); the env renders RGB.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env.physics.mechanism import FourBarMechanism

__all__ = [
    "FOOTAGE_HUE_TOL_DEG",
    "FOOTAGE_MIN_CHROMA",
    "MARKER_MODEL_FORMAT",
    "as_fiducials",
    "camera_tracker",
    "footage_colors",
    "marker_model_colors",
    "p1_p2_length",
    "video_tracker",
]

#: The colour gates real footage is tracked with (``vsensor track``'s defaults): the least
#: chroma is higher than for ideal renders because compression smears colour into the grey.
FOOTAGE_HUE_TOL_DEG = 25.0
FOOTAGE_MIN_CHROMA = 40.0
#: ``format`` of a marker-model file (``vsensor calibrate-markers``).
MARKER_MODEL_FORMAT = "fourbarvision-marker-model"
_MARKERS = FourBarMechanism.marker_names


def p1_p2_length(mechanism: Any) -> float:
    """The link between the markers P1 and P2 [m] (a four-bar's coupler, a slider-crank's rod)."""
    p = mechanism.joint_positions(0.0)
    return float(np.hypot(*(p[2] - p[1])))


def as_fiducials(value: Any, machine: Any):
    """The printed markers to track: ``value`` (a FiducialMarkers, ``"aruco"`` or ``"color"``
    for discs), else the machine's ``[markers]``; None: colour discs."""
    from vsensor_env.vision.markers import FiducialMarkers

    if value is None:
        return None if machine is None else machine.fiducials
    if machine is not None:
        raise ValueError(
            f"the machine {machine.source!r} sets the markers; do not also give fiducials "
            '(set [markers] type = "aruco" in the machine file instead)'
        )
    if isinstance(value, FiducialMarkers):
        return value
    if value == "aruco":
        return FiducialMarkers()
    if value == "color":
        return None
    raise ValueError(f"fiducials={value!r} must be a FiducialMarkers, 'aruco' or 'color'")


def footage_colors(
    hues_deg: Sequence[float], hue_tol_deg: float, min_chroma: float, *, bgr: bool = True
):
    """The three MarkerColor of markers of hues ``hues_deg`` (P0, P1, P2), for BGR frames
    when ``bgr``."""
    from vsensor_env.vision.tracking import MarkerColor

    # OpenCV decodes to BGR. Reading BGR as RGB swaps R and B, which maps hue h to 240 - h and
    # keeps chroma, S and V: tracking the BGR frame with mapped hues saves a full-frame
    # conversion (about 3 ms at 2240 x 1200) per frame.
    hues = [((240.0 - h) if bgr else h) % 360.0 for h in hues_deg]
    return tuple(
        MarkerColor(name, h, hue_tol_deg=hue_tol_deg, min_chroma=min_chroma)
        for name, h in zip(_MARKERS, hues)
    )


def marker_model_colors(model: Any, *, bgr: bool) -> tuple:
    """The three MarkerColor of a marker model (a dict or a JSON file), hues for BGR frames
    when ``bgr`` (see :func:`footage_colors`)."""
    from vsensor_env.vision.tracking import MarkerColor

    source = "the marker model"
    if isinstance(model, str | Path):
        source = repr(str(model))
        try:
            model = json.loads(Path(model).read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"marker model {source} cannot be read as JSON: {exc}") from None
    if not isinstance(model, dict) or model.get("format") != MARKER_MODEL_FORMAT:
        raise ValueError(
            f"{source} is not a marker model (format {MARKER_MODEL_FORMAT!r}); make one with "
            "vsensor calibrate-markers CLIP --out markers.json"
        )
    out = []
    for name in _MARKERS:
        entry = model.get("markers", {}).get(name)
        try:
            hue = float(entry["hue_deg"])
            color = MarkerColor(name, ((240.0 - hue) if bgr else hue) % 360.0,
                                hue_tol_deg=float(entry["hue_tol_deg"]),
                                min_chroma=float(entry["min_chroma"]))  # fmt: skip
        except (TypeError, KeyError, ValueError) as exc:
            raise ValueError(
                f"{source}: markers.{name} needs hue_deg, hue_tol_deg and min_chroma ({exc})"
            ) from None
        out.append(color)
    return tuple(out)


def video_tracker(
    hues_deg: Sequence[float],
    hue_tol_deg: float,
    min_chroma: float,
    mechanism: Any,
    *,
    fiducials: Any = None,
    marker_model: Any = None,
    exposure_fraction: float = 0.0,
    bgr: bool = True,
) -> Any:
    """The marker tracker of a camera's frames (BGR when ``bgr``; module docstring). With
    ``fiducials`` (:class:`~vsensor_env.vision.markers.FiducialMarkers`) the printed markers
    are found by id (:class:`~vsensor_env.vision.tracking.FiducialTracker`, told the
    camera's ``exposure_fraction``: exposure time over frame period, for the motion blur, and
    the crank length in marker sides, where to look for a crank marker too smeared to detect)."""
    from vsensor_env.vision.tracking import FiducialTracker, FootageTracker

    if fiducials is not None:
        return FiducialTracker(
            fiducials, bgr=bgr, exposure_fraction=exposure_fraction,
            crank_sides=mechanism.crank_length * 1e3 / fiducials.size_mm,
        )  # fmt: skip
    colors = footage_colors(hues_deg, hue_tol_deg, min_chroma, bgr=bgr)
    if marker_model is not None:
        colors = marker_model_colors(marker_model, bgr=bgr)
    return FootageTracker(
        colors=colors,
        coupler_to_crank=p1_p2_length(mechanism) / mechanism.crank_length,
    )


def camera_tracker(
    hues_deg: Sequence[float],
    hue_tol_deg: float,
    min_chroma: float,
    mechanism: Any,
    *,
    machine: Any = None,
    fiducials: Any = None,
    marker_model: Any = None,
    exposure_s: float = 0.0,
    frame_rate: float,
    bgr: bool = True,
) -> Any:
    """The tracker ``vsensor track``, ``vsensor watch`` and the env's pixels mode build for a
    camera: the markers given (``fiducials``: ``"aruco"``, ``"color"`` or a FiducialMarkers),
    else the machine's ``[markers]``; a colour ``marker_model``; the exposure as a fraction of
    the frame period (:func:`video_tracker`). One construction, so a live stream and the env
    track as a recording."""
    return video_tracker(
        hues_deg, hue_tol_deg, min_chroma, mechanism,
        fiducials=as_fiducials(fiducials, machine), marker_model=marker_model,
        exposure_fraction=min(1.0, exposure_s * frame_rate), bgr=bgr,
    )  # fmt: skip
