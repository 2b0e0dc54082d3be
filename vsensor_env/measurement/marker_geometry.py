"""Do the tracked markers move like this linkage? The check before any force is reported.

Swapped marker colours, a wrong crank length or a sensor made for another linkage give forces
that look plausible and are wrong. The tracked image points of a video are judged against the
linkage, with limits set by the video's own tracking noise:

1. **P0 is fixed**: the 95th percentile of its distance from its median, in crank lengths, is
   at most :data:`P0_MOTION_LIMIT`.
2. **P1 circles P0**: a camera sees the crank circle as an ellipse (an oblique view
   foreshortens it; a pinhole maps a circle to an ellipse too), so a general conic is fitted to
   ``P1 - P0`` (:func:`fit_ellipse`). It must be an ellipse centred on P0 (within
   :data:`CENTRE_LIMIT` of its mean radius, plus the noise) whose residuals are the tracking
   noise: their RMS (radial, in px) is the noise ``sigma`` every later limit is scaled by.
3. **P2 is where the linkage puts it.** The affine map that turns the crank ellipse into a
   circle of the crank length (``crank_length_mm``) rectifies the image into the mechanism
   plane up to a rotation and a mirror image, neither of which changes lengths. There the
   median |P2 - P1| must be the coupler length, and a circle fitted to P2's path must have the
   rocker's length as radius and lie the ground length from P0 (a four-bar; other linkages
   check the coupler only). Each is refused when it is off by more than
   :data:`LENGTH_TOLERANCE` plus ``LENGTH_SIGMAS`` times its own standard error from the noise.
   A rolling shutter or motion blur moves P2 along its path, not off it, and both checks look at
   the path, so neither refuses a legitimate video; a linkage 5 % wrong is refused.

With less than :data:`MIN_TURN_RAD` of crank turn tracked, the ellipse is poorly determined:
the crank is judged by the spread of |P1 - P0| and the coupler by a wide tolerance instead
(:data:`SHORT_RADIUS_SPREAD_LIMIT`, :data:`SHORT_COUPLER_TOLERANCE`).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from vsensor_env.vision.camera import second_pivot

__all__ = [
    "CENTRE_LIMIT",
    "LENGTH_SIGMAS",
    "LENGTH_TOLERANCE",
    "MIN_TURN_RAD",
    "P0_MOTION_LIMIT",
    "SHORT_COUPLER_TOLERANCE",
    "SHORT_RADIUS_SPREAD_LIMIT",
    "Ellipse",
    "fit_ellipse",
    "geometry_problem",
    "pivot_circle",
]

#: 95th-percentile distance of P0 from its median [crank lengths]; swapped colours: >= 0.3.
P0_MOTION_LIMIT = 0.1
#: Largest distance of the crank ellipse's centre from P0 [mean radii] (a pinhole view shifts it
#: by about 1 %); P1 and P2 swapped put it at B, several crank lengths away.
CENTRE_LIMIT = 0.05
#: Residual RMS of P1 about its ellipse above which it is not an ellipse [mean radii].
ELLIPSE_RESIDUAL_LIMIT = 0.03
#: Relative tolerance of the coupler, rocker and ground lengths, beside the noise's share
#: (Table 3 and 5 cameras, orthographic and pinhole, with blur and a rolling shutter: <= 1 %).
LENGTH_TOLERANCE = 0.025
#: Standard errors of a fitted length allowed on top of LENGTH_TOLERANCE.
LENGTH_SIGMAS = 6.0
#: Crank turn [rad] below which the ellipse is not fitted (the short-video rules apply).
MIN_TURN_RAD = 1.5 * math.pi
#: Short videos: (95th - 5th percentile) / median of |P1 - P0| (oblique views: up to 1/3).
SHORT_RADIUS_SPREAD_LIMIT = 0.4
#: Short videos: |P2 - P1| (5th and 95th percentiles) against the coupler length.
SHORT_COUPLER_TOLERANCE = 0.2
#: Tracked frames needed to judge at all.
MIN_FRAMES = 10


class Ellipse(NamedTuple):
    """``(x - centre)' shape (x - centre) = 1``, fitted to points; ``residual_px`` is the RMS
    geometric distance of the points from it [px]."""

    centre: np.ndarray
    shape: np.ndarray
    residual_px: float

    @property
    def mean_radius(self) -> float:
        return float(np.mean(1.0 / np.sqrt(np.linalg.eigvalsh(self.shape))))

    def circle_map(self, radius: float) -> np.ndarray:
        """The 2 x 2 matrix ``S`` with ``|S (x - centre)| = radius`` on the ellipse."""
        values, vectors = np.linalg.eigh(self.shape)
        return radius * (vectors * np.sqrt(values)) @ vectors.T


def fit_ellipse(points: Any) -> Ellipse | None:
    """Least-squares conic ``a x^2 + b xy + c y^2 + d x + e y = 1`` through ``points`` (n, 2),
    or None when it is not an ellipse. The points are centred and scaled first (conditioning);
    the origin of the input should lie inside the curve (e.g. ``P1 - P0``)."""
    p = np.asarray(points, dtype=float)
    p = p[np.isfinite(p).all(axis=1)]
    if p.shape[0] < 6:
        return None
    mid = p.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((p - mid) ** 2, axis=1))))
    if not scale > 0:
        return None
    q = (p - mid) / scale
    x, y = q[:, 0], q[:, 1]
    design = np.column_stack([x * x, x * y, y * y, x, y])
    coef, *_ = np.linalg.lstsq(design, np.ones(len(q)), rcond=None)
    a, b, c, d, e = coef
    m = np.array([[a, b / 2.0], [b / 2.0, c]])
    if np.linalg.det(m) <= 0:
        return None  # a hyperbola or a parabola: not a crank circle seen by a camera
    centre = -0.5 * np.linalg.solve(m, [d, e])
    k = 1.0 + centre @ m @ centre
    shape = m / k
    if k <= 0 or not (np.linalg.eigvalsh(shape) > 0).all():
        return None
    grad = 2.0 * q @ m + np.array([d, e])
    dist = (design @ coef - 1.0) / np.maximum(np.linalg.norm(grad, axis=1), 1e-12)
    dof = max(len(q) - 5, 1)
    residual = float(np.sqrt(np.sum(dist**2) / dof)) * scale
    return Ellipse(mid + scale * centre, shape / scale**2, residual)


def _circle_fit(points: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Kasa circle fit: centre, radius and the (3, 3) unscaled covariance ``(J'J)^-1`` of
    (centre x, centre y, radius) for unit noise."""
    x, y = points[:, 0], points[:, 1]
    design = np.column_stack([x, y, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(design, x * x + y * y, rcond=None)
    centre = coef[:2] / 2.0
    radius = float(math.sqrt(max(coef[2] + centre @ centre, 0.0)))
    # Geometric Jacobian at the solution: d|p - c| / d(c, r).
    diff = points - centre
    unit = diff / np.maximum(np.linalg.norm(diff, axis=1, keepdims=True), 1e-12)
    jac = np.column_stack([-unit, -np.ones(len(points))])
    return centre, radius, np.linalg.pinv(jac.T @ jac)


def _length_problem(name: str, got: float, want: float, std: float, what: str) -> str | None:
    limit = LENGTH_TOLERANCE * want + LENGTH_SIGMAS * std
    if abs(got - want) <= limit:
        return None
    return (
        f"{what} is {got:.4g} mm, but the {name} is {want:.4g} mm (off by "
        f"{100 * (got / want - 1):+.1f} %, limit {100 * limit / want:.1f} % at this video's "
        "tracking noise)"
    )


def pivot_circle(linkage: Any) -> tuple[tuple[float, float], float] | None:
    """``(B [m], radius [m])`` when the linkage's marker P2 turns on a circle about its second
    ground pivot B (:func:`~vsensor_env.vision.camera.second_pivot`: a four-bar's rocker
    pivot, so the radius is the rocker), from its joint positions over a revolution; None
    when P2 does not (a slider-crank's piston pin)."""
    b = np.array(second_pivot(linkage))
    p2 = np.asarray(linkage.joint_positions(np.linspace(0.0, 2.0 * np.pi, 64)))[:, 2]
    radius = np.hypot(*(p2 - b).T)
    if not np.ptp(radius) <= 1e-9 * max(float(radius.max()), 1e-12):
        return None
    return (float(b[0]), float(b[1])), float(np.median(radius))


def _crank_turn(v1: np.ndarray) -> float:
    angle = np.unwrap(np.arctan2(v1[:, 1], v1[:, 0]))
    return float(angle.max() - angle.min()) if angle.size else 0.0


def geometry_problem(
    points_px: Any, *, crank_length_mm: float, coupler_length_mm: float, linkage: Any = None
) -> str | None:
    """What is wrong with ``points_px`` (n, 3, 2) as P0, P1, P2 of the linkage (module
    docstring), or None. ``linkage``: the mechanism, for the rocker and ground checks where
    P2 turns about a pivot B (:func:`pivot_circle`); None checks the coupler only."""
    px = np.asarray(points_px, dtype=float)
    both = np.isfinite(px).all(axis=(1, 2))
    if both.sum() < MIN_FRAMES:
        return None  # too little to judge; the lost-marker messages say why
    p = px[both]
    v1, v2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    radius = np.linalg.norm(v1, axis=1)
    r_med = float(np.median(radius))
    if not r_med > 0:
        return "markers P0 and P1 are found at the same place"
    motion = np.linalg.norm(p[:, 0] - np.median(p[:, 0], axis=0), axis=1)
    moved = float(np.percentile(motion, 95)) / r_med
    if moved > P0_MOTION_LIMIT:
        return (
            f"marker P0 moves by {moved:.2f} crank lengths in the image, but P0 is the fixed "
            f"crank pivot (limit {P0_MOTION_LIMIT})"
        )
    if _crank_turn(v1) < MIN_TURN_RAD:
        return _short_video_problem(v1, v2, radius, r_med, crank_length_mm, coupler_length_mm)
    ellipse = fit_ellipse(v1)
    if ellipse is None:
        return "marker P1 does not circle P0: its path is not an ellipse about P0"
    mean_r = ellipse.mean_radius
    off = float(np.linalg.norm(ellipse.centre))
    sigma = ellipse.residual_px
    if ellipse.residual_px > ELLIPSE_RESIDUAL_LIMIT * mean_r:
        return (
            f"marker P1 does not circle P0: it strays {sigma:.3g} px RMS from the best ellipse "
            f"(limit {ELLIPSE_RESIDUAL_LIMIT * mean_r:.3g} px)"
        )
    if off > CENTRE_LIMIT * mean_r + 4.0 * sigma:
        return (
            f"marker P1 does not circle P0: its path is centred {off:.3g} px from P0 "
            f"({off / mean_r:.2f} crank radii, limit {CENTRE_LIMIT})"
        )
    # Rectify into the mechanism plane (mm, up to a rotation and a mirror image).
    s = ellipse.circle_map(crank_length_mm)
    q1, q2 = (v1 - ellipse.centre) @ s.T, (v2 - ellipse.centre) @ s.T
    sigma_mm = sigma * crank_length_mm / mean_r
    coupler = np.linalg.norm(q2 - q1, axis=1)
    # The median's standard error: 1.25 sigma / sqrt(n), with P1's and P2's noise.
    std = 1.25 * math.sqrt(2.0) * sigma_mm / math.sqrt(coupler.size)
    if _length_problem("coupler", float(np.median(coupler)), coupler_length_mm, std, ""):
        c_lo, c_hi = (float(v) for v in np.percentile(coupler, [5, 95]))
        limit = LENGTH_TOLERANCE + LENGTH_SIGMAS * std / coupler_length_mm
        return (
            f"marker P2 is {c_lo:.4g}-{c_hi:.4g} mm from P1 (5th-95th percentile, with the "
            f"px -> mm scale of the {crank_length_mm:.4g} mm crank), but the coupler is "
            f"{coupler_length_mm:.4g} mm (median off by "
            f"{100 * (np.median(coupler) / coupler_length_mm - 1):+.1f} %, limit "
            f"{100 * limit:.1f} % at this video's tracking noise)"
        )
    circle = None if linkage is None else pivot_circle(linkage)
    if circle is None:
        return None
    pivot_b, rocker_m = circle
    centre, rocker, cov = _circle_fit(q2)
    # P2's own scatter about its circle (camera shake shows there more than on the crank).
    resid = np.linalg.norm(q2 - centre, axis=1) - rocker
    sigma2 = max(sigma_mm, float(np.sqrt(np.sum(resid**2) / max(resid.size - 3, 1))))
    std = sigma2 * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    ground = float(np.linalg.norm(centre))
    ground_std = float(np.hypot(*(std[:2])))
    ground_m = math.hypot(*pivot_b)
    return _length_problem(
        "rocker", rocker, 1000.0 * rocker_m, float(std[2]),
        "the radius of marker P2's path about its pivot B",
    ) or (ground_m > 0 and _length_problem(
        "ground link", ground, 1000.0 * ground_m, ground_std,
        "the distance of P2's pivot B from P0",
    )) or None  # fmt: skip


def _short_video_problem(v1, v2, radius, r_med, crank_length_mm, coupler_length_mm):
    lo, hi = np.percentile(radius, [5, 95])
    spread = float(hi - lo) / r_med
    if spread > SHORT_RADIUS_SPREAD_LIMIT:
        return (
            f"marker P1 does not circle P0 at a constant radius: |P1 - P0| varies by "
            f"{100 * spread:.0f} % (limit {100 * SHORT_RADIUS_SPREAD_LIMIT:.0f} % for less than "
            "a revolution)"
        )
    mm_per_px = crank_length_mm / float(np.mean(radius))
    coupler = np.linalg.norm(v2 - v1, axis=1) * mm_per_px
    c_lo, c_hi = (float(v) for v in np.percentile(coupler, [5, 95]))
    tol = SHORT_COUPLER_TOLERANCE
    if c_lo < (1 - tol) * coupler_length_mm or c_hi > (1 + tol) * coupler_length_mm:
        return (
            f"marker P2 is {c_lo:.4g}-{c_hi:.4g} mm from P1 (with the px -> mm scale of the "
            f"{crank_length_mm:.4g} mm crank), but the coupler is {coupler_length_mm:.4g} mm "
            f"(tolerance {100 * tol:.0f} % for less than a revolution)"
        )
    return None
