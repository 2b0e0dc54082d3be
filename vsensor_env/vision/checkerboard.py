"""Checkerboard camera calibration: OpenCV's, and rendered boards to test it on.

:func:`calibrate` is OpenCV's calibration, nothing else: ``cv2.findChessboardCorners``, then
``cv2.cornerSubPix``, then ``cv2.calibrateCamera`` with square pixels (``CALIB_FIX_ASPECT_RATIO``)
and, by default, ``k3`` fixed at 0 (``CALIB_FIX_K3``: a third radial term is for wide-angle
lenses and is poorly conditioned otherwise). It returns the focal length, the principal point
in OpenCV's convention, the five distortion coefficients and the reprojection error.

:func:`board_views` and :func:`render_board` make a test for it: a flat checkerboard at
several poses in front of a pinhole camera, drawn as that camera sees it. The board is
rasterised for the ideal lens with 3 x 3 supersampling (the exact squares, box-filtered),
then taken through the lens by the renderer's :class:`~vsensor_env.vision.render.LensWarp`,
the same warp that draws the linkage.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from vsensor_env.vision.camera import DISTORTION_KEYS, PinholeCamera

__all__ = [
    "BoardPose",
    "CalibrationResult",
    "Checkerboard",
    "board_in_view",
    "board_views",
    "calibrate",
    "find_corners",
    "render_board",
]

#: Supersampling of the rendered board per axis (box filter).
_SUPERSAMPLE = 3
#: Grey levels of the board's dark and light squares and of the scene behind it.
_DARK, _LIGHT, _SCENE = 20, 235, 36


@dataclass(frozen=True)
class Checkerboard:
    """A flat checkerboard: ``cols`` x ``rows`` inner corners, squares of ``square_mm``, and a
    light margin one square wide around the squares (what the corner finder needs)."""

    cols: int = 9
    rows: int = 6
    square_mm: float = 40.0

    def __post_init__(self) -> None:
        for name in ("cols", "rows"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 2 <= value <= 64:
                raise ValueError(f"board {name}={value!r} inner corners must be in 2..64")
        if self.cols == self.rows:
            raise ValueError(
                f"board of {self.cols} x {self.rows} inner corners: use unequal counts, so "
                "that its orientation is unambiguous"
            )
        if not (math.isfinite(self.square_mm) and self.square_mm > 0):
            raise ValueError(f"board square_mm={self.square_mm!r} must be a positive size")

    @property
    def pattern(self) -> tuple[int, int]:
        """OpenCV's ``patternSize``: inner corners per row and per column."""
        return (self.cols, self.rows)

    @property
    def size_mm(self) -> tuple[float, float]:
        """Outer size [mm] of the board, margin included."""
        return ((self.cols + 3) * self.square_mm, (self.rows + 3) * self.square_mm)

    def outline_mm(self) -> np.ndarray:
        """The board's outer corners (4, 2) [mm] on the board, clockwise from the top left;
        the inner corners run from (0, 0) to ((cols - 1) s, (rows - 1) s)."""
        s = self.square_mm
        x0, y0, x1, y1 = -2.0 * s, -2.0 * s, (self.cols + 1) * s, (self.rows + 1) * s
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    def object_points(self) -> np.ndarray:
        """Inner corners (rows * cols, 3) [mm] on the board (z = 0), in OpenCV's order: row by
        row, x fastest, from the first inner corner."""
        y, x = np.mgrid[0 : self.rows, 0 : self.cols]
        pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], -1) * self.square_mm
        return pts.astype(np.float32)

    def to_list(self) -> list[float]:
        """``[cols, rows, square_mm]`` (the machine file's ``camera.calibration.board``)."""
        return [self.cols, self.rows, self.square_mm]


@dataclass(frozen=True)
class BoardPose:
    """Where a board is: ``origin_mm`` (3,) is its first inner corner in the world [mm],
    ``rotation`` (3, 3) has the board's x, y and normal axes as columns (world frame)."""

    origin_mm: np.ndarray
    rotation: np.ndarray

    def to_world(self, board_xy_mm: Any) -> np.ndarray:
        """Board-plane points (..., 2) [mm] -> world points (..., 3) [mm]."""
        xy = np.asarray(board_xy_mm, dtype=float)
        return (
            self.origin_mm + xy[..., :1] * self.rotation[:, 0] + xy[..., 1:2] * self.rotation[:, 1]
        )

    def to_dict(self) -> dict[str, list]:
        return {"origin_mm": self.origin_mm.tolist(), "rotation": self.rotation.tolist()}


def _rot(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, dtype=float) * angle_rad)[0]


def board_views(
    camera: PinholeCamera,
    board: Checkerboard,
    n: int = 20,
    *,
    seed: int = 0,
    tilt_deg: float = 35.0,
    margin_px: float = 12.0,
    max_attempts: int = 10000,
) -> list[BoardPose]:
    """``n`` board poses in front of ``camera`` that keep the whole board in the frame.

    The first view faces the camera at the image centre; the others put the board's centre
    anywhere in the middle 70 % of the frame (so its corners reach the frame's edges, where the
    lens distorts most), at 55-90 % of the camera-target distance, tilted up to ``tilt_deg``
    about both board axes and turned up to 20 deg in its plane.
    """
    if not isinstance(camera, PinholeCamera):
        raise ValueError(f"checkerboard views need a pinhole camera, got {type(camera).__name__}")
    if isinstance(n, bool) or int(n) != n or n < 1:
        raise ValueError(f"n={n!r} views must be a positive integer")
    rng = np.random.default_rng(seed)
    right, up, forward = camera.right, camera.up, camera.forward
    base = np.stack([right, -up, forward], -1)  # board x right, y down, normal away
    corners = board.outline_mm()
    centre_xy = np.array([(board.cols - 1) / 2.0, (board.rows - 1) / 2.0]) * board.square_mm
    d = camera.distance_mm
    cu, cv = camera.principal_px
    views: list[BoardPose] = []
    for _ in range(max_attempts):
        first = not views
        u = cu if first else rng.uniform(0.15, 0.85) * camera.width
        v = cv if first else rng.uniform(0.15, 0.85) * camera.height
        depth = d * (0.7 if first else rng.uniform(0.55, 0.9))
        a, b, c = (0.0, 0.0, 0.0) if first else np.radians(
            rng.uniform([-tilt_deg, -tilt_deg, -20.0], [tilt_deg, tilt_deg, 20.0])
        )  # fmt: skip
        rotation = base @ _rot([1, 0, 0], a) @ _rot([0, 1, 0], b) @ _rot([0, 0, 1], c)
        ray = ((u - cu) * right - (v - cv) * up) / camera.focal_px + forward
        centre = camera.pose.camera_mm + depth * ray
        origin = centre - rotation[:, :2] @ centre_xy
        pose = BoardPose(origin, rotation)
        px = camera.project(pose.to_world(corners))
        inside = np.isfinite(px).all() and (
            (px[:, 0] > margin_px).all() and (px[:, 0] < camera.width - margin_px).all()
            and (px[:, 1] > margin_px).all() and (px[:, 1] < camera.height - margin_px).all()
        )  # fmt: skip
        if inside:
            views.append(pose)
            if len(views) == n:
                return views
    raise ValueError(
        f"only {len(views)} of {n} board views fit the frame in {max_attempts} draws; use a "
        "smaller board (square_mm) or fewer views"
    )


def render_board(camera: PinholeCamera, board: Checkerboard, pose: BoardPose) -> np.ndarray:
    """The (H, W, 3) uint8 RGB frame ``camera`` sees of the board at ``pose`` (lens included)."""
    from vsensor_env.vision.render import lens_warp

    warp = lens_warp(camera)
    canvas_camera = camera if warp is None else warp.canvas_camera(camera)
    cw, ch = (camera.width, camera.height) if warp is None else warp.canvas_size
    s = board.square_mm
    outline = board.outline_mm()
    (bx0, by0), (bx1, by1) = outline[0], outline[2]
    px = canvas_camera.ideal.project(pose.to_world(outline))
    # Homography canvas px -> board mm (exact for a plane seen by an ideal pinhole).
    to_board = cv2.getPerspectiveTransform(px.astype(np.float32), outline.astype(np.float32))
    x0, y0 = (max(0, int(math.floor(v)) - 2) for v in px.min(0))
    x1, y1 = int(math.ceil(px[:, 0].max())) + 2, int(math.ceil(px[:, 1].max())) + 2
    x1, y1 = min(cw, x1), min(ch, y1)
    canvas = np.full((ch, cw), _SCENE, np.float32)
    if x0 < x1 and y0 < y1:
        k = _SUPERSAMPLE
        # Supersample centres of the canvas pixels in [x0, x1) x [y0, y1) (centres at +0.5).
        us = x0 + (np.arange((x1 - x0) * k) + 0.5) / k
        vs = y0 + (np.arange((y1 - y0) * k) + 0.5) / k
        uu, vv = np.meshgrid(us, vs)
        hmat = to_board
        den = hmat[2, 0] * uu + hmat[2, 1] * vv + hmat[2, 2]
        bx = (hmat[0, 0] * uu + hmat[0, 1] * vv + hmat[0, 2]) / den
        by = (hmat[1, 0] * uu + hmat[1, 1] * vv + hmat[1, 2]) / den
        on_board = (bx >= bx0) & (bx < bx1) & (by >= by0) & (by < by1)
        ix, iy = np.floor(bx / s), np.floor(by / s)
        in_squares = (ix >= -1) & (ix <= board.cols - 1) & (iy >= -1) & (iy <= board.rows - 1)
        dark = in_squares & ((ix + iy) % 2 == 0)
        value = np.where(on_board, np.where(dark, _DARK, _LIGHT), _SCENE).astype(np.float32)
        block = value.reshape(y1 - y0, k, x1 - x0, k).mean(axis=(1, 3))
        canvas[y0:y1, x0:x1] = block
    gray = np.clip(np.round(canvas), 0, 255).astype(np.uint8)
    if warp is not None:
        gray = warp.warp(gray)
    return np.repeat(gray[..., None], 3, axis=2)


# ---------------------------------------------------------------------- calibration
@dataclass
class CalibrationResult:
    """What :func:`calibrate` measured.

    ``focal_px`` (fx = fy), ``principal_px`` ``(cx, cy)`` in OpenCV's convention (pixel
    centres at integers, as the machine file stores it), ``distortion`` ``(k1, k2, p1, p2,
    k3)``, ``rms_px`` (``cv2.calibrateCamera``'s RMS reprojection error over all corners),
    ``view_rms_px`` per used view, ``views`` used and ``skipped`` (indices of images in which
    the board was not found), ``image_size`` ``(W, H)``.
    """

    focal_px: float
    principal_px: tuple[float, float]
    distortion: tuple[float, float, float, float, float]
    rms_px: float
    view_rms_px: list[float]
    views: int
    skipped: list[int] = field(default_factory=list)
    image_size: tuple[int, int] = (0, 0)

    def distortion_dict(self) -> dict[str, float]:
        return dict(zip(DISTORTION_KEYS, self.distortion))


#: Longest side [px] of the copy the quick board check looks at: the full search on a frame
#: without a board takes about 19 s at 2240 x 1200 px, the check on a half-size copy 0.25 s.
QUICK_CHECK_SIDE_PX = 1280


def board_in_view(gray: np.ndarray, board: Checkerboard) -> bool:
    """OpenCV's quick check (``CALIB_CB_FAST_CHECK``) for the board, on a copy scaled down by
    halves to at most :data:`QUICK_CHECK_SIDE_PX`: False means no full search is needed."""
    small = gray
    while max(small.shape) > QUICK_CHECK_SIDE_PX:
        small = cv2.resize(small, (small.shape[1] // 2, small.shape[0] // 2),
                           interpolation=cv2.INTER_AREA)  # fmt: skip
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    return bool(cv2.findChessboardCorners(small, board.pattern, flags=flags)[0])


def find_corners(image: np.ndarray, board: Checkerboard) -> np.ndarray | None:
    """The board's inner corners (rows * cols, 2) [px, OpenCV's convention] in an image, or
    None: :func:`board_in_view`, then ``cv2.findChessboardCorners`` and ``cv2.cornerSubPix``
    at full resolution."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    if not board_in_view(gray, board):
        return None
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, board.pattern, flags=flags)
    if not found:
        return None
    # Refine within a quarter of the smallest square seen (at least 3 px, at most 11 px).
    grid = corners.reshape(board.rows, board.cols, 2)
    step = min(np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
               np.linalg.norm(np.diff(grid, axis=1), axis=-1).min())  # fmt: skip
    win = int(max(3, min(11, step / 4)))
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    corners = cv2.cornerSubPix(gray, corners, (win, win), (-1, -1), criteria)
    return corners.reshape(-1, 2)


def calibrate(
    images: Iterable[np.ndarray],
    board: Checkerboard,
    *,
    fix_k3: bool = True,
    min_views: int = 5,
    progress: Callable[[int, bool], None] | None = None,
) -> CalibrationResult:
    """OpenCV's checkerboard calibration of a camera with square pixels (module docstring).

    Arguments:
        images: views of the board (BGR or grey, all of one size).
        board: the board's inner-corner counts and square size.
        fix_k3: keep ``k3 = 0`` (default); False estimates it too.
        min_views: the least views with the board found.
        progress: called after each image with its index and whether the board was found.

    Raises:
        ValueError: images of different sizes, or fewer than ``min_views`` usable views.
    """
    obj, img, skipped, size = [], [], [], None
    pattern = board.object_points()
    for i, image in enumerate(images):
        shape = (image.shape[1], image.shape[0])
        if size is None:
            size = shape
        elif shape != size:
            raise ValueError(
                f"image {i} is {shape[0]} x {shape[1]} px, the first {size[0]} x {size[1]}"
            )
        corners = find_corners(image, board)
        if progress is not None:
            progress(i, corners is not None)
        if corners is None:
            skipped.append(i)
            continue
        obj.append(pattern)
        img.append(corners.astype(np.float32).reshape(-1, 1, 2))
    if len(obj) < min_views:
        raise ValueError(
            f"the {board.cols} x {board.rows} board was found in {len(obj)} image(s) "
            f"(skipped {len(skipped)}); calibration needs at least {min_views} views"
        )
    flags = cv2.CALIB_FIX_ASPECT_RATIO | getattr(cv2, "CALIB_FIX_SKEW", 0)
    if fix_k3:
        flags |= cv2.CALIB_FIX_K3
    k0 = np.eye(3)  # with FIX_ASPECT_RATIO only fx / fy = 1 is read from it
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-12)
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
        obj, img, size, k0, None, flags=flags, criteria=criteria
    )
    dist = np.asarray(dist, dtype=float).ravel()
    view_rms = []
    for o, i, r, t in zip(obj, img, rvecs, tvecs):
        back, _ = cv2.projectPoints(o, r, t, k, dist)
        view_rms.append(float(np.sqrt(np.mean(np.sum((back - i) ** 2, axis=-1)))))
    coeffs = tuple(float(v) for v in (list(dist[:5]) + [0.0] * 5)[:5])
    return CalibrationResult(
        focal_px=float(k[0, 0]),
        principal_px=(float(k[0, 2]), float(k[1, 2])),
        distortion=coeffs,  # type: ignore[arg-type]
        rms_px=float(rms),
        view_rms_px=view_rms,
        views=len(obj),
        skipped=skipped,
        image_size=size,  # type: ignore[arg-type]
    )


def board_from_spec(spec: str | Sequence[Any], square_mm: float | None = None) -> Checkerboard:
    """A board from ``"9x6"`` (inner corners) and a square size [mm]."""
    if isinstance(spec, str):
        cols, sep, rows = spec.lower().partition("x")
        try:
            dims = (int(cols), int(rows))
        except ValueError:
            raise ValueError(f"board {spec!r} must be COLSxROWS inner corners, e.g. 9x6") from None
        if not sep:
            raise ValueError(f"board {spec!r} must be COLSxROWS inner corners, e.g. 9x6")
    else:
        dims = (int(spec[0]), int(spec[1]))
    return Checkerboard(dims[0], dims[1], 40.0 if square_mm is None else float(square_mm))
