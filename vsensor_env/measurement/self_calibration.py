"""Camera self-calibration from the known kinematics (our addition, not in the paper).

An orthographic camera maps the mechanism plane to the image by an affine map, and the
px -> mm calibration on the crank length only fixes its mean scale; camera roll and tilt
remain, so the measured crank angle is offset and distorted. The mechanism's known kinematics
fix the map: measured points are ``q = M p + t`` with ``p1`` on the crank circle and
``p2 = f(theta)`` given by the linkage, so :func:`fit_plane_calibration` estimates ``M``
(2 x 2) and ``t`` [mm] by least squares over a stretch of frames, and
:meth:`PlaneCalibration.to_mechanism` maps measured points back into the mechanism frame.
Online, the sensor pipeline's :class:`~vsensor_env.sensors.pipeline.SelfCalibration` step
refits on frames 0..k at a few frames k (``calibration_frames``) and then freezes, so it stays
causal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vsensor_env.physics.joints import moving_joints
from vsensor_env.physics.mechanism import FourBarMechanism

__all__ = [
    "DEFAULT_CALIBRATION_FRAMES",
    "IDENTITY",
    "PlaneCalibration",
    "fit_plane_calibration",
]

#: Frame counts after which the online self-calibration refits (then it freezes).
DEFAULT_CALIBRATION_FRAMES: tuple[int, ...] = (30, 60, 120, 240)
#: Centroid noise [mm] assumed by the calibration fit, which weighs the prior against the data.
_CAL_NOISE_MM = 1.5
#: Prior standard deviations of the calibration: matrix entries [-] and offset [mm]. They only
#: regularise fits on short stretches of data (a fraction of a revolution).
_CAL_PRIOR_STD = (0.2, 20.0)


def _as_points(points: Any) -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"points must have shape (n, 4) as [x1, y1, x2, y2] mm, got {arr.shape}")
    return arr


@dataclass(frozen=True)
class PlaneCalibration:
    """Affine map between mechanism-plane points and measured points, both in mm.

    ``measured = matrix @ true + offset``. The identity is "trust the camera" (the paper).
    """

    matrix: tuple[tuple[float, float], tuple[float, float]] = ((1.0, 0.0), (0.0, 1.0))
    offset: tuple[float, float] = (0.0, 0.0)

    @property
    def roll_deg(self) -> float:
        """Rotation part of the map [deg] (polar decomposition), positive counter-clockwise."""
        m = np.asarray(self.matrix)
        u, _, vt = np.linalg.svd(m)
        r = u @ vt
        return float(math.degrees(math.atan2(r[1, 0], r[0, 0])))

    def to_mechanism(self, points_mm: Any) -> np.ndarray:
        """Measured points (n, 4) [x1, y1, x2, y2] mm to the mechanism frame (n, 4) mm."""
        pts = _as_points(points_mm)
        inv = np.linalg.inv(np.asarray(self.matrix))
        t = np.asarray(self.offset)
        out = np.empty_like(pts)
        out[:, 0:2] = (pts[:, 0:2] - t) @ inv.T
        out[:, 2:4] = (pts[:, 2:4] - t) @ inv.T
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "matrix": [list(r) for r in self.matrix],
            "offset": list(self.offset),
            "roll_deg": self.roll_deg,
        }


IDENTITY = PlaneCalibration()


def fit_plane_calibration(
    points_mm: Any, mechanism: FourBarMechanism, initial: PlaneCalibration | None = None
) -> PlaneCalibration:
    """Fit the measured = M @ true + t map from tracked points and the linkage's kinematics.

    For given ``(M, t)`` the crank angle of each frame is that of ``M^-1 (q1 - t)``; the model
    then predicts both joints, ``M p1(theta) + t`` and ``M p2(theta) + t``, and the six numbers
    are found by least squares on both joints' residuals [mm] plus a weak prior around
    ``initial`` (identity by default). P1 alone leaves a rotation unresolved (a circle looks the
    same rotated); P2, whose path depends on where B is, resolves it. Rows with NaN are skipped.

    Raises:
        ValueError: when fewer than 8 finite frames are given.
    """
    pts = _as_points(points_mm)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] < 8:
        raise ValueError(f"need at least 8 finite frames to calibrate, got {pts.shape[0]}")
    init = IDENTITY if initial is None else initial
    p0 = np.concatenate([np.ravel(init.matrix), init.offset])
    prior_std = np.array([_CAL_PRIOR_STD[0]] * 4 + [_CAL_PRIOR_STD[1]] * 2)
    q1, q2 = pts[:, 0:2], pts[:, 2:4]

    def residuals(p: np.ndarray) -> np.ndarray:
        m = p[:4].reshape(2, 2)
        t = p[4:]
        u = np.linalg.solve(m, (q1 - t).T).T
        p1, p2 = moving_joints(mechanism, np.arctan2(u[:, 1], u[:, 0]))
        r1 = q1 - (1000.0 * p1 @ m.T + t)
        r2 = q2 - (1000.0 * p2 @ m.T + t)
        prior = (p - p0) / prior_std * _CAL_NOISE_MM
        return np.concatenate([r1.ravel(), r2.ravel(), prior])

    from scipy.optimize import least_squares  # here: scipy.optimize takes 0.7 s to import

    sol = least_squares(residuals, p0, x_scale=np.array([0.05] * 4 + [2.0] * 2), method="lm")
    m = sol.x[:4].reshape(2, 2)
    return PlaneCalibration(
        ((float(m[0, 0]), float(m[0, 1])), (float(m[1, 0]), float(m[1, 1]))),
        (float(sol.x[4]), float(sol.x[5])),
    )


def _check_schedule(frames: Sequence[int]) -> tuple[int, ...]:
    sched = tuple(int(f) for f in frames)
    if not sched or any(f < 8 for f in sched) or list(sched) != sorted(set(sched)):
        raise ValueError(
            f"calibration_frames={tuple(frames)!r} must be increasing frame counts >= 8"
        )
    return sched
