"""The vision measurement chain (:mod:`~vsensor_env.measurement.chain`: true pixels -> centroid
noise -> visibility -> px -> mm relative to P0) and the camera self-calibration
(:mod:`~vsensor_env.measurement.self_calibration`)."""

from __future__ import annotations

from vsensor_env.measurement.chain import (
    CALIBRATION_SAMPLES,
    calibrate_mm_per_px,
    in_frame,
    joints_px,
    px_to_points_mm,
)
from vsensor_env.measurement.self_calibration import (
    PlaneCalibration,
    fit_plane_calibration,
    online_calibrations,
    self_calibrate_points,
)

__all__ = [
    "CALIBRATION_SAMPLES",
    "PlaneCalibration",
    "calibrate_mm_per_px",
    "fit_plane_calibration",
    "in_frame",
    "joints_px",
    "online_calibrations",
    "px_to_points_mm",
    "self_calibrate_points",
]
