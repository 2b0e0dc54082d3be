"""The vision measurement chain, vectorised over frames: pixels -> calibrated mm.

Shared by the environment (one frame at a time) and by dataset generation (whole runs at once),
so that both produce the same numbers. The chain is the paper's section 2.3:

1. project P0, P1, P2 with the camera (true pixel centroids);
2. add the detected-centroid offsets (uncertainty sources Delta u, Delta v) in pixels;
3. convert px -> mm with the scale calibrated on the crank length (assumed length L + Delta L)
   and reference the points to the measured P0, with x right and y up.
"""

from __future__ import annotations

import numpy as np

from vsensor_env.physics.dynamics import kinematics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.vision.camera import mechanism_to_world

#: Crank angles sampled for the px -> mm calibration revolution.
CALIBRATION_SAMPLES = 72


def calibrate_mm_per_px(
    camera, mechanism: FourBarMechanism, assumed_crank_length_m: float | None = None
) -> float:
    """Scale [mm/px] from a calibration revolution of the crank.

    P1 is swept over one turn (72 angles), projected, and the mean distance |P1 - P0| in px is
    set equal to the assumed crank length: ``mm_per_px = L_assumed / mean|P1 - P0|_px``. An error
    Delta L in the assumed length therefore scales every measured point by ``(L + dL) / L``.
    """
    length = mechanism.crank_length if assumed_crank_length_m is None else assumed_crank_length_m
    if not (np.isfinite(length) and length > 0):
        raise ValueError(f"assumed_crank_length_m={length!r} must be positive and finite")
    angles = np.linspace(0.0, 2.0 * np.pi, CALIBRATION_SAMPLES, endpoint=False)
    p1 = kinematics(mechanism, angles).p1
    px = np.asarray(camera.project(mechanism_to_world(np.vstack([[0.0, 0.0], p1]), mechanism)))
    radius_px = float(np.mean(np.hypot(*(px[1:] - px[0]).T)))
    return float(length) * 1000.0 / radius_px


def joints_px(camera, mechanism: FourBarMechanism, p1_m, p2_m) -> np.ndarray:
    """True pixel positions (n, 3, 2) of P0, P1, P2 from joint positions (n, 2) [m]."""
    p1 = np.atleast_2d(np.asarray(p1_m, dtype=float))
    p2 = np.atleast_2d(np.asarray(p2_m, dtype=float))
    if p1.shape != p2.shape or p1.shape[-1] != 2:
        raise ValueError(f"p1_m and p2_m must both be (n, 2), got {p1.shape} and {p2.shape}")
    n = p1.shape[0]
    pts = np.stack([np.zeros((n, 2)), p1, p2], axis=1).reshape(-1, 2)
    return np.asarray(camera.project(mechanism_to_world(pts, mechanism))).reshape(n, 3, 2)


def px_to_points_mm(measured_px, mm_per_px: float) -> np.ndarray:
    """(n, 3, 2) measured P0, P1, P2 in px -> (n, 4) [x1, y1, x2, y2] mm relative to P0.

    Image v runs down, so y = -(v - v0) * scale. NaN pixels (lost markers) stay NaN.
    """
    px = np.asarray(measured_px, dtype=float)
    if px.ndim != 3 or px.shape[1:] != (3, 2):
        raise ValueError(f"measured_px must have shape (n, 3, 2), got {px.shape}")
    rel = (px[:, 1:, :] - px[:, :1, :]) * mm_per_px
    rel[..., 1] *= -1.0
    return rel.reshape(-1, 4)


def in_frame(points_px, width: int, height: int) -> np.ndarray:
    """Boolean (..., 3): which pixel positions lie inside the [0, W) x [0, H) frame."""
    px = np.asarray(points_px, dtype=float)
    return (px[..., 0] >= 0) & (px[..., 0] < width) & (px[..., 1] >= 0) & (px[..., 1] < height)
