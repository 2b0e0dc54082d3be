"""The vision measurement chain (:mod:`~vsensor_env.measurement.chain`: true pixels -> centroid
noise -> visibility -> px -> mm relative to P0) and the camera self-calibration
(:mod:`~vsensor_env.measurement.self_calibration`)."""

from __future__ import annotations

import warnings
from typing import Any

from vsensor_env.measurement.chain import (
    CALIBRATION_SAMPLES,
    Measurement,
    calibrate_mm_per_px,
    measure,
    points_mm,
    px_to_points_mm,
    revolution_window,
    scale_from_revolution,
    stack_px,
    unstack_px,
)
from vsensor_env.measurement.self_calibration import (
    PlaneCalibration,
    fit_plane_calibration,
)

__all__ = [
    "CALIBRATION_SAMPLES",
    "Measurement",
    "PlaneCalibration",
    "calibrate_mm_per_px",
    "fit_plane_calibration",
    "measure",
    "points_mm",
    "px_to_points_mm",
    "revolution_window",
    "scale_from_revolution",
    "stack_px",
    "unstack_px",
]


def _in_frame(points_px: Any, width: int, height: int) -> Any:
    import numpy as np

    from vsensor_env.vision.camera import in_frame

    px = np.asarray(points_px, dtype=float)
    return in_frame(px[..., 0], px[..., 1], width, height)


def _joints_px(camera: Any, mechanism: Any, p1_m: Any, p2_m: Any) -> Any:
    from vsensor_env.vision.camera import joint_points_px

    return joint_points_px(camera, mechanism, p1_m, p2_m)[..., :3, :]


#: First-release names: old name -> (replacement, where it lives now).
_DEPRECATED = {
    "in_frame": (_in_frame, "vsensor_env.vision.camera.in_frame(u, v, width, height)"),
    "joints_px": (_joints_px, "vsensor_env.vision.camera.PlaneProjection.joints"),
}


def __getattr__(name: str) -> Any:
    if name in _DEPRECATED:
        func, where = _DEPRECATED[name]
        warnings.warn(
            f"vsensor_env.measurement.{name} is deprecated; use {where}",
            DeprecationWarning,
            stacklevel=2,
        )
        return func
    raise AttributeError(f"module 'vsensor_env.measurement' has no attribute {name!r}")
