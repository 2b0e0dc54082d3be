"""Camera rotation removed from tracked markers, using what is fixed on the machine.

A camera that vibrates moves and turns the whole image. The chain works relative to P0, the
crank's ground pivot, so the image's translation cancels; its rotation does not: it turns
P0 -> P1 and P0 -> P2 together, which reads as a crank-angle error at the vibration's
frequency, and the accelerations (so the forces) amplify it.

The rocker's ground pivot B is fixed on the machine too, and P2 stays on a circle about it.
B and the rocker's radius are the circle fitted to P2 relative to P0 over the run (the
vibration averages out of the fit). In each frame, the triangle P0, B, P2 has known sides
|P0 B| and |B P2| and the measured |P0 P2|, so the angle at P0 between B and P2 is known,
and the measured direction of P0 -> P2 gives the camera's rotation:
``delta = angle(P2 - P0) - angle(B) -+ acos((|P2|^2 + |B|^2 - r^2) / (2 |P2| |B|))``.

What of that angle follows the crank (an oblique camera turns the circle into an ellipse,
a lens bends it) is periodic in the crank angle: the part explained by a few harmonics of
the crank angle is removed first, so only the rotation that follows time, not the linkage,
is taken out, shrunk by the share of its variance that the tracking noise explains (the
centroid noise read from the crank radius |P1 - P0|, which no camera motion changes). It is
applied only to a camera that shakes (P0 moving by more than :data:`MIN_PIVOT_SHAKE_PX` in
the image) and turns (RMS above :data:`MIN_ROTATION_RMS_DEG` beyond the noise, and well
above the noise):
a still camera's video is returned unchanged, bit for bit (an oblique camera's view leaves
up to ~0.04 deg of the crank's higher harmonics in the estimate: not a rotation to remove).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "MIN_PIVOT_SHAKE_PX", "MIN_ROTATION_RMS_DEG", "camera_rotation", "pivot_shake_px",
    "RotationStabiliser", "remove_camera_rotation",
]  # fmt: skip

#: A camera rotation [deg RMS] below this is left alone (tracking noise gives ~0.015 deg).
MIN_ROTATION_RMS_DEG = 0.05
#: P0 shaking less than this [px RMS] is a still camera (tracking noise gives ~0.05 px).
MIN_PIVOT_SHAKE_PX = 0.2
#: Crank-angle harmonics taken as the camera's fixed view of the linkage, not its motion.
_HARMONICS = 2
#: The camera's rotation is removed only when its variance is this many times the noise's: a
#: weaker one, half noise, costs more than it gives (the phone preset's 0.1 deg: 0.48 -> 0.50 %).
_MIN_SNR = 4.0
#: Frames where the triangle P0, B, P2 is too flat to give the rotation (|sin| below this).
_MIN_SIN = 0.2


def _fit_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares circle (Kasa) through (m, 2) points: the rolling-shutter chain's centre
    of a marker's path, and the radius the same fit gives (RMS distance to that centre)."""
    from vsensor_env.measurement.rolling_shutter import _path_centre

    centre = _path_centre(points)
    return centre, float(np.sqrt(np.mean(np.sum((points - centre) ** 2, axis=1))))


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def camera_rotation(px: np.ndarray) -> np.ndarray:
    """(n,) the camera's rotation [rad] per frame (image axes), from (n, 3, 2) tracked P0, P1,
    P2 [px] (module docstring); 0 on frames that cannot give it (a marker lost, a flat
    triangle), and 0 everywhere when fewer than 30 frames can."""
    return _rotation(px)[0]


def _triangle_delta(rel2: np.ndarray, b: np.ndarray, radius: float, side: Any = None):
    """The rotation per frame from the triangle P0, B, P2 (P2 - P0 ``rel2`` (m, 2) [px], B's
    circle ``b``, ``radius``; ``side``: which side of the ground line P2 keeps, None: from
    the frames): ``(delta, usable, cos_p0, rho, dist_b, side)``."""
    dist_b = float(np.linalg.norm(b))
    rho = np.linalg.norm(rel2, axis=1)
    cos_p0 = (rho**2 + dist_b**2 - radius**2) / (2.0 * rho * dist_b)
    usable = np.abs(cos_p0) <= math.sqrt(1.0 - _MIN_SIN**2)
    psi = np.arctan2(rel2[:, 1], rel2[:, 0]) - math.atan2(b[1], b[0])
    if side is None:
        side = np.sign(np.median(_wrap(psi)))  # P2 keeps to one side of the ground line
    delta = np.where(usable, _wrap(psi - side * np.arccos(np.clip(cos_p0, -1.0, 1.0))), 0.0)
    return delta, usable, cos_p0, rho, dist_b, side


def _crank_basis(crank: np.ndarray) -> np.ndarray:
    """The crank-angle harmonics the camera's fixed view of the linkage is fitted on."""
    k = np.arange(1, _HARMONICS + 1)
    return np.column_stack(
        [np.ones(len(crank)), np.cos(np.outer(crank, k)), np.sin(np.outer(crank, k))]
    )


def _rotation(px: np.ndarray) -> tuple[np.ndarray, float, tuple | None]:
    """:func:`camera_rotation`, the mean variance [rad^2] the tracking noise gives it (the
    centroid noise from the frame-to-frame change of the crank radius |P1 - P0|, which no
    camera motion changes, through the triangle's sensitivity to |P0 P2| and P2's
    direction), and the fitted model ``(b, radius, side, coef)`` (None: no fit)."""
    px = np.asarray(px, float)
    n = px.shape[0]
    out = np.zeros(n)
    ok = np.isfinite(px).all(axis=(1, 2))
    if ok.sum() < 30:
        return out, 0.0, None
    rel1 = px[ok, 1] - px[ok, 0]
    rel2 = px[ok, 2] - px[ok, 0]
    crank = np.arctan2(rel1[:, 1], rel1[:, 0])
    delta = np.zeros(len(rel2))
    for _ in range(2):  # the fit, then again on the de-rotated points
        c, s = np.cos(delta), np.sin(delta)
        x, y = rel2[:, 0], rel2[:, 1]
        turned = np.column_stack([c * x + s * y, -s * x + c * y])
        b, radius = _fit_circle(turned)
        delta, usable, cos_p0, rho, dist_b, side = _triangle_delta(rel2, b, radius)
        if usable.sum() < 30:
            return out, 0.0, None
        # Remove what follows the crank angle (the camera's fixed view of the linkage).
        basis = _crank_basis(crank)
        coef, *_ = np.linalg.lstsq(basis[usable], delta[usable], rcond=None)
        delta = np.where(usable, delta - basis @ coef, 0.0)
    out[np.flatnonzero(ok)] = delta
    # Per-axis centroid noise: each radius change holds P0's and P1's radial noise, twice.
    sigma2 = float(np.var(np.diff(np.linalg.norm(rel1, axis=1)))) / 4.0
    sin_p0 = np.sqrt(np.maximum(1.0 - cos_p0**2, _MIN_SIN**2))
    d_cos = 1.0 / (2.0 * dist_b) - (dist_b**2 - radius**2) / (2.0 * rho**2 * dist_b)
    # delta = psi -+ acos(cos_p0): P2's direction (P0's and P2's perpendicular noise) and
    # |P0 P2| (their radial noise) through acos.
    var = 2.0 * sigma2 * (1.0 / rho**2 + (d_cos / sin_p0) ** 2)
    return out, float(np.mean(var[usable])), (b, radius, side, coef)


def pivot_shake_px(px: np.ndarray) -> float:
    """How much the fixed pivot P0 moves in the image [px RMS about its median]: a still
    camera's is the tracking noise; a vibrating camera's its shake (0 without 3 frames)."""
    p0 = np.asarray(px, float)[:, 0]
    p0 = p0[np.isfinite(p0).all(axis=1)]
    if len(p0) < 3:
        return 0.0
    return float(np.sqrt(np.mean(np.sum((p0 - np.median(p0, axis=0)) ** 2, axis=1))))


def _gain(px: np.ndarray) -> tuple[np.ndarray, float, tuple] | None:
    """``(delta, gain, model)`` of :func:`_rotation` when the camera shakes and turns
    significantly, None otherwise (module docstring)."""
    if pivot_shake_px(px) < MIN_PIVOT_SHAKE_PX:  # a still camera
        return None
    delta, noise_var, model = _rotation(px)
    moving = delta != 0.0
    if not moving.any():
        return None
    # What the tracking noise adds is not the camera's: keep the share of the estimate's
    # variance above it (a Wiener gain), and nothing when what is left is insignificant.
    total = float(np.mean(delta[moving] ** 2))
    signal = max(total - noise_var, 0.0)
    if math.degrees(math.sqrt(signal)) < MIN_ROTATION_RMS_DEG or signal < _MIN_SNR * noise_var:
        return None
    return delta, signal / total, model


def _derotate(px: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """(n, 3, 2) points with P1 and P2 turned by -``delta`` (n,) [rad] about P0. Where P0 is
    hidden they are lost with it: on a shaking camera the held P0 misses the frame's shake,
    and P1, P2 measured from it cost more than predicting through (a 0.5 s P0 occlusion under
    2 px / 0.2 deg of vibration: kalman 0.3 % worst force lost, 3.5 % kept)."""
    c, s = np.cos(delta)[:, None], np.sin(delta)[:, None]
    rel = px[:, 1:] - px[:, :1]
    out = px.copy()
    out[:, 1:, 0] = px[:, :1, 0] + c * rel[..., 0] + s * rel[..., 1]
    out[:, 1:, 1] = px[:, :1, 1] - s * rel[..., 0] + c * rel[..., 1]
    return out


def remove_camera_rotation(px: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``(px, rotation)``: (n, 3, 2) tracked P0, P1, P2 [px] with the camera's rotation about
    P0 removed, and the (n,) rotation taken out [rad]; the input itself and None when the
    camera is still (module docstring)."""
    px = np.asarray(px, float)
    fitted = _gain(px)
    if fitted is None:
        return px, None
    delta, gain, _ = fitted
    delta = delta * gain
    return _derotate(px, delta), delta


class RotationStabiliser:
    """A stream's :func:`remove_camera_rotation`, causal: B's circle, P2's side, the crank
    harmonics and the gain fitted on the stream's first frames (``vsensor watch``: the
    calibration revolution, :meth:`fit`), then each frame's rotation from its own triangle
    P0, B, P2 (:meth:`__call__`)."""

    def __init__(self, model: tuple, gain: float) -> None:
        self.b, self.radius, self.side, self.coef = model
        self.gain = float(gain)

    @classmethod
    def fit(cls, px: np.ndarray) -> RotationStabiliser | None:
        """Fitted on (n, 3, 2) frames [px]; None where :func:`remove_camera_rotation` would
        leave them as they are (a still camera, no significant rotation, too few frames)."""
        fitted = _gain(np.asarray(px, float))
        return None if fitted is None else cls(fitted[2], fitted[1])

    def __call__(self, px: np.ndarray) -> np.ndarray:
        """One frame's (3, 2) P0, P1, P2 [px] with the camera's rotation about P0 removed (as
        tracked where a marker is lost or the triangle is too flat)."""
        px = np.asarray(px, float)
        if not np.isfinite(px).all():
            return px
        rel1 = px[1] - px[0]
        delta, usable, *_ = _triangle_delta(px[None, 2] - px[None, 0], self.b, self.radius,
                                            self.side)  # fmt: skip
        basis = _crank_basis(np.array([math.atan2(rel1[1], rel1[0])]))
        delta = np.where(usable, delta - basis @ self.coef, 0.0) * self.gain
        return _derotate(px[None], delta)[0]
