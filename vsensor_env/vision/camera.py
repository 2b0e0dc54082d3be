"""Camera models of the paper's section 2.2: world points (mm) to pixels and back.

The paper replicates Autodesk Inventor Studio's *orthographic* camera: the camera looks from
``C = (Xc, Yc, Zc)`` at the target ``T = (Xt, Yt, Zt)``; the image plane is orthogonal to the
line C -> T and centred on T; a world point is projected orthogonally onto that plane. The
horizontal angular field of view (AFOV) fixes the visible width ``2 d tan(AFOV / 2)`` at the
target distance ``d = |T - C|``, so moving the camera away zooms out even though the projection
is orthographic. At the Table 1 pose the view is about 1.52 m wide (about 0.68 mm/px).

Conventions (used by :mod:`vsensor_env.vision.render` and :mod:`vsensor_env.vision.tracking` too):

* World frame: X right, Y away from the standard camera (into the scene), **Z up**; mm.
* The mechanism plane (x right, y up, metres, A at the origin) maps to the world plane
  ``Y = Yt = 15 mm`` with X = X0 + 1000 x and Z = Z0 + 1000 y (see :func:`mechanism_to_world`).
* Pixels: u runs right, v runs down, the origin is the **top-left corner of the image**, and
  the pixel in row ``i``, column ``j`` covers ``[j, j + 1) x [i, i + 1)``, so **pixel centres
  are at half-integer coordinates** ``(j + 0.5, i + 0.5)``. The image spans ``[0, W] x [0, H]``
  and the target projects to the exact image centre ``(W / 2, H / 2)``. (OpenCV draws and
  measures with pixel centres at integers; render and tracking convert with a 0.5 px shift.)
* Camera axes: ``forward = normalize(T - C)``, ``right = normalize(forward x Z)``,
  ``up = right x forward``. The standard camera looks along +Y, so right = +X and up = +Z.
  A view along +-Z has no defined right vector and raises ``ValueError``.
* Roll (degrees): a **positive roll turns the camera counter-clockwise about its viewing axis**,
  as seen by someone standing behind the camera and looking along ``forward`` (a right-handed
  rotation about ``-forward``). The image content therefore appears rotated **clockwise**: at
  roll = +90 deg a point to the world's +X of the target appears *below* the image centre.
* Lens distortion (pinhole only, :class:`Lens`): OpenCV's radial-tangential model with the
  coefficients ``k1, k2, p1, p2, k3``, applied in normalised coordinates
  ``x = (u - cu) / f, y = (v - cv) / f`` after the ideal projection, by one function
  (:func:`distort_normalized`) that both :meth:`PinholeCamera.project` and
  :class:`PlaneProjection` call. Its inverse is OpenCV's ``cv2.undistortPoints``
  (:meth:`Lens.undistort`). OpenCV's principal point ``(cx, cy)`` is ours minus 0.5 px, since
  OpenCV puts pixel centres at integers; the normalised coordinates are the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property, lru_cache
from typing import Any

import numpy as np

from vsensor_env.physics.linkage import Linkage
from vsensor_env.physics.mechanism import FourBarMechanism

__all__ = [
    "CAMERA_MODELS",
    "DISTORTION_KEYS",
    "MECHANISM_PLANE_Y_MM",
    "POSE_KEYS",
    "STANDARD_POSE",
    "Camera",
    "CameraPose",
    "Lens",
    "OrthographicCamera",
    "PinholeCamera",
    "PlaneProjection",
    "camera_basis",
    "distort_normalized",
    "in_frame",
    "joint_points_px",
    "make_camera",
    "markers_visible",
    "mechanism_to_world",
    "placement_origin_mm",
    "second_pivot",
    "swept_bounds_m",
    "world_to_mechanism",
]

#: World Y of the mechanism plane [mm] (Table 1's target Y: the target lies in that plane).
MECHANISM_PLANE_Y_MM = 15.0
#: OpenCV's names of the distortion coefficients, in its order.
DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")

#: The camera pose's fields, in order (Table 1): the one list of them in the package.
POSE_KEYS = ("Xc", "Yc", "Zc", "roll", "Xt", "Yt", "Zt")


@dataclass(frozen=True)
class CameraPose:
    """Camera position, target and roll, as Inventor Studio defines them (Table 1).

    Positions in mm in the world frame, ``roll`` in degrees (sign: see the module docstring).
    """

    Xc: float
    Yc: float
    Zc: float
    roll: float
    Xt: float
    Yt: float
    Zt: float

    def __post_init__(self) -> None:
        for key in POSE_KEYS:
            value = getattr(self, key)
            try:
                number = float(value)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"CameraPose.{key}={value!r} must be a number") from exc
            if not math.isfinite(number):
                unit = "deg" if key == "roll" else "mm"
                raise ValueError(f"CameraPose.{key}={value!r} {unit} must be finite")
            object.__setattr__(self, key, number)

    def to_dict(self) -> dict[str, float]:
        """``{"Xc", "Yc", "Zc", "roll", "Xt", "Yt", "Zt"}`` in mm and degrees."""
        return {key: getattr(self, key) for key in POSE_KEYS}  # asdict() deep-copies: slow

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraPose:
        missing = [k for k in POSE_KEYS if k not in data]
        extra = [k for k in data if k not in POSE_KEYS]
        if missing or extra:
            raise ValueError(
                f"camera pose dict needs exactly the keys {list(POSE_KEYS)}; "
                f"missing {missing}, unexpected {extra}"
            )
        return cls(**{k: data[k] for k in POSE_KEYS})

    def offset(
        self,
        dXc: float = 0.0,
        dYc: float = 0.0,
        dZc: float = 0.0,
        droll: float = 0.0,
        dXt: float = 0.0,
        dZt: float = 0.0,
    ) -> CameraPose:
        """This pose moved by the paper's six deviations (mm, degrees).

        The target moves only in X and Z: the paper keeps it in the mechanism plane.
        """
        return replace(
            self,
            Xc=self.Xc + dXc,
            Yc=self.Yc + dYc,
            Zc=self.Zc + dZc,
            roll=self.roll + droll,
            Xt=self.Xt + dXt,
            Zt=self.Zt + dZt,
        )

    @property
    def camera_mm(self) -> np.ndarray:
        return np.array([self.Xc, self.Yc, self.Zc])

    @property
    def target_mm(self) -> np.ndarray:
        return np.array([self.Xt, self.Yt, self.Zt])


#: Table 1: the standard configuration of the camera.
STANDARD_POSE = CameraPose(
    Xc=45.55, Yc=-3041.43, Zc=80.14, roll=0.0, Xt=45.55, Yt=MECHANISM_PLANE_Y_MM, Zt=80.14
)


def camera_basis(pose: CameraPose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(right, up, forward)`` unit vectors of the camera in the world, roll applied.

    Raises:
        ValueError: when the camera sits on its target or looks straight up or down (the right
            vector ``forward x Z`` is undefined).
    """
    delta = pose.target_mm - pose.camera_mm
    dist = float(np.linalg.norm(delta))
    if not dist > 1e-6:
        raise ValueError(
            f"camera position ({pose.Xc}, {pose.Yc}, {pose.Zc}) mm coincides with the target "
            f"({pose.Xt}, {pose.Yt}, {pose.Zt}) mm: the viewing direction is undefined"
        )
    forward = delta / dist
    # Cross products written out (np.cross costs ~20 us a call; the vector env resets cameras
    # by the thousand): right = forward x Z, up = right x forward.
    fx, fy, fz = (float(v) for v in forward)
    right = np.array([fy, -fx, 0.0])
    norm = float(np.linalg.norm(right))
    if norm < 1e-9:
        raise ValueError(
            f"the camera looks along the world Z axis (forward={forward.round(6).tolist()}): "
            "its right vector forward x Z is undefined; tilt the camera off vertical"
        )
    right /= norm
    rx, ry, rz = (float(v) for v in right)
    up = np.array([ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx])
    # Camera turned counter-clockwise (seen from behind) by roll: right tilts towards up.
    th = math.radians(pose.roll)
    c, s = math.cos(th), math.sin(th)
    return c * right + s * up, -s * right + c * up, forward


def _points(array: Any, size: int, name: str) -> np.ndarray:
    pts = np.asarray(array, dtype=float)
    if pts.ndim == 0 or pts.shape[-1] != size:
        raise ValueError(f"{name} must have shape ({size},) or (..., {size}); got {pts.shape}")
    return pts


def _check_resolution(width: int, height: int) -> tuple[int, int]:
    out = []
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ValueError(f"{name}={value!r} px must be a positive integer")
        out.append(int(value))
    return out[0], out[1]


def distort_normalized(x: Any, y: Any, k1: float, k2: float, p1: float, p2: float, k3: float):
    """OpenCV's radial-tangential distortion of normalised image coordinates.

    ``(x, y)`` are ideal coordinates ``((u - cu) / f, (v - cv) / f)`` (v down, as OpenCV's);
    returns the distorted ones. Plain arithmetic: floats give floats, arrays give arrays. The
    one distortion function of the package (the camera and the plane projection call it).
    """
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xy2 = 2.0 * x * y
    return (
        x * radial + p1 * xy2 + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + p2 * xy2,
    )


#: Iterations and tolerance of cv2.undistortPoints: its default (5 iterations, no check)
#: leaves about 4e-4 px at k1 = -0.2; iterating to 1e-12 costs 11 us for three points.
_UNDISTORT_CRITERIA = (3, 100, 1e-12)  # cv2.TERM_CRITERIA_COUNT | EPS, count, eps


@dataclass(frozen=True)
class Lens:
    """A pinhole camera's intrinsics and lens distortion (OpenCV's model, module docstring).

    Arguments:
        focal_px: focal length [px] (square pixels).
        principal_px: principal point ``(cu, cv)`` [px] in this package's convention (pixel
            centres at half-integers): OpenCV's ``(cx + 0.5, cy + 0.5)``.
        k1, k2, p1, p2, k3: distortion coefficients in OpenCV's order and meaning.
    """

    focal_px: float
    principal_px: tuple[float, float]
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self) -> None:
        for key in ("focal_px", *DISTORTION_KEYS):
            value = float(getattr(self, key))
            if not math.isfinite(value):
                raise ValueError(f"Lens.{key}={getattr(self, key)!r} must be finite")
            object.__setattr__(self, key, value)
        if not self.focal_px > 0:
            raise ValueError(f"Lens.focal_px={self.focal_px!r} must be positive")
        cu, cv = (float(v) for v in self.principal_px)
        object.__setattr__(self, "principal_px", (cu, cv))

    @property
    def coefficients(self) -> tuple[float, float, float, float, float]:
        """``(k1, k2, p1, p2, k3)``, OpenCV's ``distCoeffs``."""
        return (self.k1, self.k2, self.p1, self.p2, self.k3)

    @property
    def is_ideal(self) -> bool:
        """True when every coefficient is zero (no distortion)."""
        return not any(self.coefficients)

    def opencv_matrix(self) -> np.ndarray:
        """OpenCV's camera matrix ``K`` (its principal point is ours minus 0.5 px)."""
        cu, cv = self.principal_px
        f = self.focal_px
        return np.array([[f, 0.0, cu - 0.5], [0.0, f, cv - 0.5], [0.0, 0.0, 1.0]])

    def distort(self, u: Any, v: Any) -> tuple[Any, Any]:
        """Ideal pixels ``(u, v)`` -> the pixels the lens shows them at (floats or arrays)."""
        cu, cv = self.principal_px
        f = self.focal_px
        xd, yd = distort_normalized((u - cu) / f, (v - cv) / f, *self.coefficients)
        return cu + f * xd, cv + f * yd

    @cached_property
    def _opencv(self) -> tuple[np.ndarray, np.ndarray]:
        return self.opencv_matrix(), np.array(self.coefficients)

    def undistort_flat(self, src_px: np.ndarray) -> np.ndarray:
        """Finite image pixels (n, 2) -> ideal-lens pixels (n, 2): one ``cv2.undistortPoints``
        call (with OpenCV's pixel centres at integers: our coordinates minus 0.5)."""
        import cv2

        k, d = self._opencv
        src = np.ascontiguousarray(src_px, dtype=np.float64).reshape(-1, 1, 2) - 0.5
        dst = cv2.undistortPoints(src, k, d, P=k, criteria=_UNDISTORT_CRITERIA)
        return dst.reshape(-1, 2) + 0.5

    def undistort(self, u: Any, v: Any) -> tuple[Any, Any]:
        """Inverse of :meth:`distort` by ``cv2.undistortPoints`` (floats give floats; NaN stays
        NaN): the pixels of the ideal camera with the same focal length and principal point."""
        scalar = not isinstance(u, np.ndarray) and not isinstance(v, np.ndarray)
        uu, vv = np.broadcast_arrays(np.asarray(u, dtype=float), np.asarray(v, dtype=float))
        out_u, out_v = np.full(uu.shape, np.nan), np.full(uu.shape, np.nan)
        ok = np.isfinite(uu) & np.isfinite(vv)
        if ok.any():
            dst = self.undistort_flat(np.stack([uu[ok], vv[ok]], -1))
            out_u[ok], out_v[ok] = dst[:, 0], dst[:, 1]
        if scalar:
            return float(out_u), float(out_v)
        return out_u, out_v

    def to_dict(self) -> dict[str, Any]:
        return {
            "focal_px": self.focal_px,
            "principal_px": list(self.principal_px),
            **dict(zip(DISTORTION_KEYS, self.coefficients)),
        }


class _Camera:
    """Shared pose handling: basis, resolution, image-plane coordinates."""

    pose: CameraPose
    width: int
    height: int
    #: Lens distortion (pinhole cameras only); None for an ideal lens.
    lens: Lens | None = None

    @property
    def ideal(self) -> _Camera:
        """The same camera with an ideal lens (itself when it has no distortion)."""
        return self

    def _setup(self, pose: CameraPose, width: int, height: int) -> None:
        if not isinstance(pose, CameraPose):
            raise ValueError(f"pose={pose!r} must be a CameraPose")
        self.pose = pose
        self.width, self.height = _check_resolution(width, height)
        self.right, self.up, self.forward = camera_basis(pose)
        self._target = pose.target_mm
        self._camera = pose.camera_mm
        # Rows: right, up, forward; plane coordinates of p are _rot @ (p - origin).
        self._rot = np.stack([self.right, self.up, self.forward])

    @property
    def distance_mm(self) -> float:
        """Camera-target distance d [mm]."""
        return float(np.linalg.norm(self._target - self._camera))

    @property
    def image_centre_px(self) -> tuple[float, float]:
        """``(W / 2, H / 2)``: where the target projects."""
        return (self.width / 2.0, self.height / 2.0)

    def _plane_to_px(self, x_mm: np.ndarray, y_mm: np.ndarray, scale: float) -> np.ndarray:
        return np.stack([self.width / 2.0 + x_mm / scale, self.height / 2.0 - y_mm / scale], -1)

    def _px_to_plane(self, points_px: Any) -> tuple[np.ndarray, np.ndarray]:
        px = _points(points_px, 2, "points_px")
        return px[..., 0] - self.width / 2.0, self.height / 2.0 - px[..., 1]

    def _intersect_plane(
        self, origin: np.ndarray, direction: np.ndarray, plane_y_mm: float
    ) -> np.ndarray:
        if not math.isfinite(plane_y_mm):
            raise ValueError(f"plane_y_mm={plane_y_mm!r} must be finite")
        dy = direction[..., 1]
        if np.any(np.abs(dy) < 1e-12):
            raise ValueError(
                "the viewing ray is parallel to the plane Y = "
                f"{plane_y_mm} mm (forward={self.forward.round(6).tolist()}): no intersection"
            )
        t = (plane_y_mm - origin[..., 1]) / dy
        return origin + t[..., None] * direction

    def visible(self, points_px: Any, margin_px: float = 0.0) -> np.ndarray:
        """See :func:`markers_visible`."""
        return markers_visible(self, points_px, margin_px=margin_px)

    def plane_projection(
        self, mechanism: FourBarMechanism, *, origin_mm: tuple[float, float] | None = None
    ) -> PlaneProjection:
        """See :class:`PlaneProjection`."""
        return PlaneProjection.of(self, mechanism, origin_mm=origin_mm)


class OrthographicCamera(_Camera):
    """Inventor Studio's orthographic camera (paper section 2.2).

    Arguments:
        pose: camera position, target and roll (mm, degrees).
        afov_deg: horizontal angular field of view [deg], in (0, 180).
        width, height: resolution [px]. Pixels are square: the vertical extent is
            ``height * scale_mm_per_px``.

    Raises:
        ValueError: for a non-positive resolution, an AFOV outside (0, 180) deg, or a
            degenerate pose (camera on the target, or looking along Z).
    """

    def __init__(
        self,
        pose: CameraPose = STANDARD_POSE,
        *,
        afov_deg: float = 28.0,
        width: int = 2240,
        height: int = 1200,
    ) -> None:
        afov = float(afov_deg)
        if not 0.0 < afov < 180.0:
            raise ValueError(f"afov_deg={afov_deg!r} must lie in (0, 180) degrees")
        self.afov_deg = afov
        self._setup(pose, width, height)
        self._scale = self.visible_width_mm / self.width

    def __repr__(self) -> str:
        return (
            f"OrthographicCamera(pose={self.pose!r}, afov_deg={self.afov_deg}, "
            f"width={self.width}, height={self.height})"
        )

    @property
    def visible_width_mm(self) -> float:
        """``2 d tan(AFOV / 2)`` [mm], the width of the image plane that fills the frame."""
        return 2.0 * self.distance_mm * math.tan(math.radians(self.afov_deg) / 2.0)

    @property
    def visible_height_mm(self) -> float:
        return self.height * self._scale

    @property
    def scale_mm_per_px(self) -> float:
        """Size of one (square) pixel on the image plane [mm/px]."""
        return self._scale

    def with_pose(self, pose: CameraPose) -> OrthographicCamera:
        """The same intrinsics (AFOV, resolution) at another pose."""
        return OrthographicCamera(
            pose, afov_deg=self.afov_deg, width=self.width, height=self.height
        )

    def pixel_scaled(self, width: int, height: int) -> OrthographicCamera:
        """The same pose and AFOV at another resolution (e.g. for fast low-resolution frames).

        The visible width is kept; the scale becomes ``visible_width_mm / width``.
        """
        return OrthographicCamera(self.pose, afov_deg=self.afov_deg, width=width, height=height)

    def project(self, points_world_mm: Any) -> np.ndarray:
        """World points [mm], shape (3,) or (..., 3), to pixels (u, v), shape (2,) or (..., 2)."""
        pts = _points(points_world_mm, 3, "points_world_mm")
        rel = pts - self._target
        x = rel @ self.right
        y = rel @ self.up
        return self._plane_to_px(x, y, self._scale)

    def unproject_to_plane(self, points_px: Any, plane_y_mm: float = MECHANISM_PLANE_Y_MM):
        """Pixels (..., 2) to the world points (..., 3) [mm] they show in the plane Y = plane_y.

        The pixel's point on the image plane is moved along the viewing direction until it meets
        the plane: the exact inverse of :meth:`project` for points in that plane.
        """
        x, y = self._px_to_plane(points_px)
        x, y = x * self._scale, y * self._scale
        on_image_plane = self._target + x[..., None] * self.right + y[..., None] * self.up
        return self._intersect_plane(on_image_plane, self.forward, float(plane_y_mm))


def _distortion_coefficients(distortion: Any) -> tuple[float, ...]:
    """``(k1, k2, p1, p2, k3)`` from None, a sequence of 4 or 5 numbers or a mapping."""
    if distortion is None:
        return (0.0,) * 5
    if isinstance(distortion, Lens):
        return distortion.coefficients
    if isinstance(distortion, dict):
        unknown = sorted(set(distortion) - set(DISTORTION_KEYS))
        if unknown:
            raise ValueError(f"distortion has unknown keys {unknown}; allowed: {DISTORTION_KEYS}")
        values = [distortion.get(k, 0.0) for k in DISTORTION_KEYS]
    else:
        values = list(np.asarray(distortion, dtype=float).ravel())
        if len(values) not in (4, 5):
            raise ValueError(
                f"distortion={distortion!r} must hold 4 or 5 coefficients (k1, k2, p1, p2[, k3])"
            )
    out = tuple(float(v) for v in values) + (0.0,) * (5 - len(values))
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"distortion={distortion!r} must be finite")
    return out


class PinholeCamera(_Camera):
    """An ideal perspective (pinhole) camera with the same pose convention, for real footage.

    Arguments:
        pose: camera centre, target (on the optical axis) and roll (mm, degrees).
        focal_px: focal length in pixels; by default from ``afov_deg``:
            ``(width / 2) / tan(AFOV / 2)``.
        focal_mm, pixel_pitch_mm: alternatively a lens focal length and the sensor's pixel
            pitch, both in mm (``focal_px = focal_mm / pixel_pitch_mm``).
        afov_deg: horizontal field of view [deg] used when no focal length is given.
        width, height: resolution [px].
        principal_px: principal point (u, v) [px]; by default the image centre ``(W/2, H/2)``.
            This package's convention (pixel centres at half-integers): OpenCV's ``cx + 0.5``.
        distortion: lens distortion ``(k1, k2, p1, p2, k3)`` in OpenCV's order, or a mapping
            with those keys (missing ones are 0); None or all zero for an ideal lens.

    Points at or behind the camera project to NaN.
    """

    def __init__(
        self,
        pose: CameraPose = STANDARD_POSE,
        focal_px: float | None = None,
        *,
        focal_mm: float | None = None,
        pixel_pitch_mm: float | None = None,
        afov_deg: float = 28.0,
        width: int = 2240,
        height: int = 1200,
        principal_px: tuple[float, float] | None = None,
        distortion: Any = None,
    ) -> None:
        self._setup(pose, width, height)
        if focal_px is not None and focal_mm is not None:
            raise ValueError(f"give focal_px={focal_px!r} or focal_mm={focal_mm!r}, not both")
        if focal_mm is not None:
            if pixel_pitch_mm is None or not float(pixel_pitch_mm) > 0:
                raise ValueError(
                    f"pixel_pitch_mm={pixel_pitch_mm!r} must be a positive pitch in mm "
                    "when focal_mm is given"
                )
            focal_px = float(focal_mm) / float(pixel_pitch_mm)
        if focal_px is None:
            afov = float(afov_deg)
            if not 0.0 < afov < 180.0:
                raise ValueError(f"afov_deg={afov_deg!r} must lie in (0, 180) degrees")
            focal_px = (self.width / 2.0) / math.tan(math.radians(afov) / 2.0)
        focal_px = float(focal_px)
        if not (math.isfinite(focal_px) and focal_px > 0):
            raise ValueError(f"focal length {focal_px!r} px must be positive and finite")
        self.focal_px = focal_px
        if principal_px is None:
            principal_px = (self.width / 2.0, self.height / 2.0)
        cu, cv = (float(v) for v in principal_px)
        if not (math.isfinite(cu) and math.isfinite(cv)):
            raise ValueError(f"principal_px={principal_px!r} must be finite")
        self.principal_px = (cu, cv)
        lens = Lens(focal_px, (cu, cv), *_distortion_coefficients(distortion))
        self.lens = None if lens.is_ideal else lens

    def __repr__(self) -> str:
        lens = "" if self.lens is None else f", distortion={self.distortion}"
        return (
            f"PinholeCamera(pose={self.pose!r}, focal_px={self.focal_px:.6g}, "
            f"width={self.width}, height={self.height}, principal_px={self.principal_px}{lens})"
        )

    @property
    def distortion(self) -> tuple[float, float, float, float, float]:
        """``(k1, k2, p1, p2, k3)`` (all zero for an ideal lens)."""
        return (0.0,) * 5 if self.lens is None else self.lens.coefficients

    @property
    def ideal(self) -> PinholeCamera:
        """The same pose and intrinsics without lens distortion."""
        if self.lens is None:
            return self
        return PinholeCamera(
            self.pose, self.focal_px, width=self.width, height=self.height,
            principal_px=self.principal_px,
        )  # fmt: skip

    def undistort_px(self, points_px: Any) -> np.ndarray:
        """Image pixels (..., 2) -> the pixels of :attr:`ideal` (``cv2.undistortPoints``)."""
        px = _points(points_px, 2, "points_px")
        if self.lens is None:
            return px.copy()
        return np.stack(self.lens.undistort(px[..., 0], px[..., 1]), -1)

    @property
    def afov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / 2.0 / self.focal_px))

    @property
    def scale_mm_per_px(self) -> float:
        """Pixel footprint [mm/px] at the target distance (it varies with depth)."""
        return self.distance_mm / self.focal_px

    def with_pose(self, pose: CameraPose) -> PinholeCamera:
        """The same intrinsics and lens at another pose."""
        return PinholeCamera(
            pose, self.focal_px, width=self.width, height=self.height,
            principal_px=self.principal_px, distortion=self.distortion,
        )  # fmt: skip

    def pixel_scaled(self, width: int, height: int) -> PinholeCamera:
        """Same pose, field of view and lens at another resolution (focal and principal
        scaled; the distortion coefficients act on normalised coordinates and stay)."""
        width, height = _check_resolution(width, height)
        k = width / self.width
        return PinholeCamera(
            self.pose, self.focal_px * k, width=width, height=height,
            principal_px=(self.principal_px[0] * k, self.principal_px[1] * height / self.height),
            distortion=self.distortion,
        )  # fmt: skip

    def project(self, points_world_mm: Any) -> np.ndarray:
        """World points [mm] (..., 3) to pixels (..., 2); NaN for points not in front."""
        pts = _points(points_world_mm, 3, "points_world_mm")
        cam = (pts - self._camera) @ self._rot.T
        depth = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(depth > 1e-9, 1.0 / depth, np.nan)
        cu, cv = self.principal_px
        u = cu + self.focal_px * cam[..., 0] * inv
        v = cv - self.focal_px * cam[..., 1] * inv
        if self.lens is not None:
            u, v = self.lens.distort(u, v)
        return np.stack([u, v], -1)

    def unproject_to_plane(self, points_px: Any, plane_y_mm: float = MECHANISM_PLANE_Y_MM):
        """Pixels (..., 2) to world points (..., 3) [mm]: the pixel's ray met with Y = plane_y.

        Rays that meet the plane behind the camera give NaN. Distorted pixels are undistorted
        first (:meth:`undistort_px`).
        """
        px = self.undistort_px(points_px)
        cu, cv = self.principal_px
        x = (px[..., 0] - cu) / self.focal_px
        y = (cv - px[..., 1]) / self.focal_px
        direction = x[..., None] * self.right + y[..., None] * self.up + self.forward
        origin = np.broadcast_to(self._camera, direction.shape)
        hit = self._intersect_plane(origin, direction, float(plane_y_mm))
        behind = (plane_y_mm - self._camera[1]) / direction[..., 1] <= 0
        return np.where(behind[..., None], np.nan, hit)


Camera = OrthographicCamera | PinholeCamera
#: Camera models by name (env argument ``camera_model``, machine file ``camera.model``).
CAMERA_MODELS = ("orthographic", "pinhole")


def make_camera(
    model: str,
    pose: CameraPose = STANDARD_POSE,
    *,
    width: int = 2240,
    height: int = 1200,
    afov_deg: float = 28.0,
    focal_px: float | None = None,
    principal_px: tuple[float, float] | None = None,
    distortion: Any = None,
) -> Camera:
    """A camera by model name (the env and machine files build theirs here).

    ``focal_px``, ``principal_px`` and ``distortion`` are for the pinhole model only (see
    :class:`PinholeCamera`); the orthographic camera's view is set by ``afov_deg`` alone.
    """
    if model not in CAMERA_MODELS:
        raise ValueError(f"camera model {model!r} must be one of {CAMERA_MODELS}")
    if model == "orthographic":
        extra = {"focal_px": focal_px, "principal_px": principal_px, "distortion": distortion}
        given = [k for k, v in extra.items() if v is not None]
        if given:
            raise ValueError(f"{', '.join(given)} need the pinhole camera model")
        return OrthographicCamera(pose, afov_deg=afov_deg, width=width, height=height)
    return PinholeCamera(
        pose, focal_px, afov_deg=afov_deg, width=width, height=height,
        principal_px=principal_px, distortion=distortion,
    )  # fmt: skip


def in_frame(u: Any, v: Any, width: int, height: int, *, margin_px: float = 0.0) -> Any:
    """True where the pixel position ``(u, v)`` lies in ``[m, W - m) x [m, H - m)``.

    The one in-frame test of the package (the env, the datasets, the pose check and the video
    truth use it). Plain comparisons, so it takes Python floats (the env's per-step path) or
    numpy arrays of any shape; NaN counts as outside.
    """
    return (u >= margin_px) & (u < width - margin_px) & (v >= margin_px) & (v < height - margin_px)


def markers_visible(camera: _Camera, points_px: Any, *, margin_px: float = 0.0) -> np.ndarray:
    """:func:`in_frame` for pixel positions ``(..., 2)``; a bool array of the leading shape."""
    margin = float(margin_px)
    if not math.isfinite(margin) or margin < 0:
        raise ValueError(f"margin_px={margin_px!r} must be a non-negative finite number of px")
    px = _points(points_px, 2, "points_px")
    with np.errstate(invalid="ignore"):
        return np.asarray(
            in_frame(px[..., 0], px[..., 1], camera.width, camera.height, margin_px=margin)
        )


# ---------------------------------------------------------------------- mechanism placement
@lru_cache(maxsize=64)
def swept_bounds_m(mechanism: Linkage) -> tuple[float, ...]:
    """``(xmin, xmax, ymin, ymax)`` [m] of everything the linkage sweeps
    (:meth:`~vsensor_env.physics.linkage.Linkage.swept_bounds`, reordered)."""
    xmin, ymin, xmax, ymax = mechanism.swept_bounds()
    return (xmin, xmax, ymin, ymax)


def placement_origin_mm(
    mechanism: FourBarMechanism, target_mm: tuple[float, float] | None = None
) -> tuple[float, float]:
    """World ``(X0, Z0)`` [mm] of pivot A that centres the swept area on the target.

    The swept area's bounding box (see :func:`swept_bounds_m`) is centred on the standard
    target ``(Xt, Zt)`` of Table 1 unless ``target_mm = (X, Z)`` is given.
    """
    xmin, xmax, ymin, ymax = swept_bounds_m(mechanism)
    tx, tz = (STANDARD_POSE.Xt, STANDARD_POSE.Zt) if target_mm is None else target_mm
    return (tx - 500.0 * (xmin + xmax), tz - 500.0 * (ymin + ymax))


def mechanism_to_world(
    points_m: Any,
    mechanism: FourBarMechanism,
    *,
    origin_mm: tuple[float, float] | None = None,
    plane_y_mm: float = MECHANISM_PLANE_Y_MM,
) -> np.ndarray:
    """Mechanism-plane points [m], (2,) or (..., 2), to world points [mm], (3,) or (..., 3).

    x -> X = X0 + 1000 x, y -> Z = Z0 + 1000 y, Y = plane_y_mm. ``origin_mm = (X0, Z0)`` is the
    world position of pivot A, by default :func:`placement_origin_mm`.
    """
    pts = _points(points_m, 2, "points_m")
    x0, z0 = placement_origin_mm(mechanism) if origin_mm is None else origin_mm
    out = np.empty(pts.shape[:-1] + (3,))
    out[..., 0] = x0 + 1000.0 * pts[..., 0]
    out[..., 1] = plane_y_mm
    out[..., 2] = z0 + 1000.0 * pts[..., 1]
    return out


def world_to_mechanism(
    points_world_mm: Any,
    mechanism: FourBarMechanism,
    *,
    origin_mm: tuple[float, float] | None = None,
) -> np.ndarray:
    """Inverse of :func:`mechanism_to_world`: world (..., 3) [mm] to mechanism (..., 2) [m].

    World Y (the distance from the plane) is ignored.
    """
    pts = _points(points_world_mm, 3, "points_world_mm")
    x0, z0 = placement_origin_mm(mechanism) if origin_mm is None else origin_mm
    return np.stack([(pts[..., 0] - x0) / 1000.0, (pts[..., 2] - z0) / 1000.0], -1)


def second_pivot(mechanism: Any) -> tuple[float, float]:
    """The mechanism's second ground pivot B [m] where it has one (its ``pivot_b``: a
    four-bar's rocker pivot), else A, the origin: the fourth point of
    :func:`joint_points_px`."""
    bx, by = getattr(mechanism, "pivot_b", (0.0, 0.0))
    return (float(bx), float(by))


@dataclass(frozen=True)
class PlaneProjection:
    """Mechanism-plane points [m] to pixels [px] for one camera and one placement of the linkage.

    Both camera models map a plane to the image by a homography (the orthographic one by an
    affine map), so projecting the mechanism plane takes nine numbers. They are computed once
    from the camera's own :meth:`project` (see :meth:`of`), so this is the camera's projection
    restricted to the plane, not a second camera model. A lens with distortion is applied after
    the homography, which is fitted to the ideal (undistorted) projection, by the same
    :meth:`Lens.distort` as the camera's. :meth:`__call__` is plain arithmetic: it takes Python
    floats (the env, one frame per step) or numpy arrays of any shape (datasets, vector envs)
    and gives the same numbers for both.
    """

    h: tuple[float, float, float, float, float, float, float, float, float]
    width: int
    height: int
    pivot_b: tuple[float, float]
    lens: Lens | None = None

    @classmethod
    def of(
        cls,
        camera: _Camera,
        mechanism: FourBarMechanism,
        *,
        origin_mm: tuple[float, float] | None = None,
    ) -> PlaneProjection:
        """The projection of ``mechanism``'s plane, placed as :func:`mechanism_to_world` does."""
        src = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [0.1, 0.1]])
        world = mechanism_to_world(src, mechanism, origin_mm=origin_mm)
        dst = np.asarray(camera.ideal.project(world))
        if not np.all(np.isfinite(dst)):
            raise ValueError(
                f"the mechanism plane is not in front of the camera at pose {camera.pose}: "
                "its points project to NaN"
            )
        # Two rows per point correspondence, built with array operations (the same numbers as
        # row by row, in a tenth of the time: vector envs build one projection per env reset).
        x, y, u, v = src[:, 0], src[:, 1], dst[:, 0], dst[:, 1]
        one, zero = np.ones(4), np.zeros(4)
        rows = np.empty((8, 8))
        rows[0::2] = np.stack([x, y, one, zero, zero, zero, -u * x, -u * y], -1)
        rows[1::2] = np.stack([zero, zero, zero, x, y, one, -v * x, -v * y], -1)
        rhs = np.stack([u, v], -1).reshape(8)
        h = np.linalg.solve(rows, rhs)
        return cls(
            tuple(float(v) for v in h) + (1.0,),  # type: ignore[arg-type]
            camera.width,
            camera.height,
            second_pivot(mechanism),
            camera.lens,
        )

    def __call__(self, x: Any, y: Any) -> tuple[Any, Any]:
        """Pixels ``(u, v)`` of the plane point ``(x, y)`` [m] (floats or arrays)."""
        h = self.h
        w = h[6] * x + h[7] * y + h[8]
        u, v = (h[0] * x + h[1] * y + h[2]) / w, (h[3] * x + h[4] * y + h[5]) / w
        if self.lens is None:
            return u, v
        return self.lens.distort(u, v)

    @property
    def undistorted(self) -> PlaneProjection:
        """The projection of the same camera with an ideal lens (itself without distortion)."""
        return self if self.lens is None else replace(self, lens=None)

    def undistort(self, px: tuple[Any, ...]) -> tuple[Any, ...]:
        """Image pixels ``(u0, v0, u1, v1, ...)`` -> those of the ideal lens (floats or arrays;
        unchanged without distortion). The measurement chain calls it on measured centroids."""
        if self.lens is None:
            return tuple(px)
        if not any(isinstance(c, np.ndarray) for c in px):
            # The env's per-frame path: floats in, floats out, one cv2 call (~15 us).
            flat = np.array(px, dtype=float).reshape(-1, 2)
            if np.isfinite(flat).all():
                return tuple(self.lens.undistort_flat(flat).ravel().tolist())
        # One cv2 call for all the points.
        us = np.stack(np.broadcast_arrays(*(np.asarray(c, dtype=float) for c in px[0::2])))
        vs = np.stack(np.broadcast_arrays(*(np.asarray(c, dtype=float) for c in px[1::2])))
        uu, vv = self.lens.undistort(us, vs)
        scalar = not any(isinstance(c, np.ndarray) for c in px)
        out: list[Any] = []
        for i in range(us.shape[0]):
            out.extend((float(uu[i]), float(vv[i])) if scalar else (uu[i], vv[i]))
        return tuple(out)

    @cached_property
    def origin_px(self) -> tuple[Any, Any]:
        """Pixels of P0 (= A, the plane's origin), computed once per projection."""
        return self(0.0, 0.0)

    def joints(self, p1x: Any, p1y: Any, p2x: Any, p2y: Any) -> tuple[Any, ...]:
        """``(u0, v0, u1, v1, u2, v2)``: the true pixels of P0 (= A), P1 and P2."""
        u1, v1 = self(p1x, p1y)
        u2, v2 = self(p2x, p2y)
        u0, v0 = self.origin_px
        if isinstance(u1, np.ndarray) and np.shape(u0) != u1.shape:
            u0, v0 = np.full_like(u1, u0), np.full_like(v1, v0)
        return u0, v0, u1, v1, u2, v2

    @property
    def pivot_b_px(self) -> tuple[float, float]:
        """Pixels of the second ground pivot B (:func:`second_pivot`)."""
        return self(*self.pivot_b)


def joint_points_px(
    camera: _Camera,
    mechanism: FourBarMechanism,
    p1_m: Any,
    p2_m: Any,
    *,
    origin_mm: tuple[float, float] | None = None,
) -> np.ndarray:
    """Pixels of ``[P0 (= A), P1, P2, B]``, shape (..., 4, 2), from P1, P2 (..., 2) [m].

    The order is the one :meth:`vsensor_env.vision.render.FrameRenderer.render` takes.
    """
    p1 = _points(p1_m, 2, "p1_m")
    p2 = _points(p2_m, 2, "p2_m")
    p1, p2 = np.broadcast_arrays(p1, p2)
    proj = PlaneProjection.of(camera, mechanism, origin_mm=origin_mm)
    u0, v0, u1, v1, u2, v2 = proj.joints(p1[..., 0], p1[..., 1], p2[..., 0], p2[..., 1])
    ub, vb = proj.pivot_b_px
    out = np.empty(p1.shape[:-1] + (4, 2))
    out[..., 0, 0], out[..., 0, 1] = u0, v0
    out[..., 1, 0], out[..., 1, 1] = u1, v1
    out[..., 2, 0], out[..., 2, 1] = u2, v2
    out[..., 3, 0], out[..., 3, 1] = ub, vb
    return out
