"""Camera calibration from checkerboard footage, and rendered checkerboard footage to test it.

``vsensor render --checkerboard`` calls :func:`render_checkerboard` (a video, one board pose
per frame, or a folder of PNG images, plus a JSON file with the true camera and the poses);
``vsensor calibrate-camera`` calls :func:`calibrate_source` on a video or a folder of images
and writes the result into the machine file (:func:`calibrated_machine`). The calibration is
OpenCV's (:func:`vsensor_env.vision.checkerboard.calibrate`).
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env.vision.checkerboard import (
    CalibrationResult,
    Checkerboard,
    board_views,
    calibrate,
    render_board,
)

__all__ = [
    "IMAGE_SUFFIXES",
    "CheckerboardReport",
    "calibrate_source",
    "calibrated_machine",
    "default_board",
    "read_images",
    "render_checkerboard",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")


def default_board(camera: Any, cols: int = 9, rows: int = 6) -> Checkerboard:
    """A ``cols`` x ``rows`` board whose squares make it about 40 % of the view wide at 70 %
    of the camera-target distance (whole mm)."""
    width_mm = camera.width / camera.focal_px * 0.7 * camera.distance_mm
    return Checkerboard(cols, rows, float(max(1, round(0.4 * width_mm / (cols + 3)))))


@dataclass(frozen=True)
class CheckerboardReport:
    out: Path
    meta_json: Path
    views: int
    board: Checkerboard
    wall_s: float


def render_checkerboard(
    out: str | Path,
    camera: Any,
    *,
    board: Checkerboard | None = None,
    views: int = 20,
    seed: int = 0,
    fps: float = 30.0,
    progress: bool = False,
) -> CheckerboardReport:
    """Checkerboard views as ``camera`` sees them (lens included), for ``calibrate-camera``.

    ``out`` is a video (``.mp4``, ``.avi``, ``.mkv``: one view per frame) or a folder (PNG
    images ``view_000.png`` ...; lossless, the better test). A JSON file next to it
    (``<stem>_meta.json``, or ``board_meta.json`` in the folder) holds the true camera, in the
    machine file's terms, the board and its poses. ``progress``: a bar over the views on
    stderr (:mod:`vsensor_env._progress`).
    """
    import cv2

    from vsensor_env._progress import progress_bar
    from vsensor_env.vision.camera import PinholeCamera

    if not isinstance(camera, PinholeCamera):
        raise ValueError(
            "a checkerboard calibration needs a pinhole camera (camera.model = 'pinhole' in the "
            f"machine file); this one is {type(camera).__name__}"
        )
    start = time.perf_counter()
    board = default_board(camera) if board is None else board
    out = Path(out)
    poses = board_views(camera, board, views, seed=seed)
    as_video = out.suffix.lower() in _VIDEO_SUFFIXES
    if as_video:
        if not out.parent.is_dir():
            raise FileNotFoundError(f"output folder {str(out.parent)!r} does not exist")
        meta_json = out.with_name(out.stem + "_meta.json")
        writer = cv2.VideoWriter(
            str(out), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (camera.width, camera.height)
        )
        if not writer.isOpened():
            raise ValueError(f"OpenCV cannot write {str(out)!r} with the mp4v codec")
    else:
        if out.suffix:
            raise ValueError(
                f"{str(out)!r}: give a video ({', '.join(_VIDEO_SUFFIXES)}) or a folder"
            )
        out.mkdir(parents=True, exist_ok=True)
        meta_json = out / "board_meta.json"
        writer = None
    bar = progress_bar(len(poses), desc="render", unit="view", enabled=progress)
    try:
        for i, pose in enumerate(poses):
            bgr = cv2.cvtColor(render_board(camera, board, pose), cv2.COLOR_RGB2BGR)
            if writer is not None:
                writer.write(bgr)
            elif not cv2.imwrite(str(out / f"view_{i:03d}.png"), bgr):
                raise ValueError(f"OpenCV cannot write {str(out / f'view_{i:03d}.png')!r}")
            bar.update()
    finally:
        bar.close()
        if writer is not None:
            writer.release()
    cu, cv = camera.principal_px
    meta = {
        "views": len(poses),
        "board": board.to_list(),
        "true_camera": {
            "focal_px": camera.focal_px,
            "principal_px": [cu - 0.5, cv - 0.5],  # OpenCV's convention, as machine files
            "distortion": dict(zip(("k1", "k2", "p1", "p2", "k3"), camera.distortion)),
            "width": camera.width,
            "height": camera.height,
        },
        "poses": [p.to_dict() for p in poses],
        "seed": seed,
    }
    meta_json.write_text(json.dumps(meta, indent=2))
    return CheckerboardReport(out, meta_json, len(poses), board, time.perf_counter() - start)


def read_images(source: str | Path, *, every: int = 1) -> list[np.ndarray]:
    """BGR images from a video (every ``every``-th frame) or a folder of images (sorted)."""
    import cv2

    if isinstance(every, bool) or int(every) != every or every < 1:
        raise ValueError(f"every={every!r} must be a positive integer")
    path = Path(source)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"folder {str(path)!r} holds no {'/'.join(IMAGE_SUFFIXES)} images")
        images = []
        for f in files[::every]:
            image = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if image is None:
                raise ValueError(f"OpenCV cannot read the image {str(f)!r}")
            images.append(image)
        return images
    from vsensor_env.apps.video import open_video

    cap = open_video(path)
    images, k = [], 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            if k % every == 0:
                images.append(frame)
            k += 1
    finally:
        cap.release()
    if not images:
        raise ValueError(f"no frame could be decoded from {str(path)!r}")
    return images


def calibrate_source(
    source: str | Path,
    board: Checkerboard,
    *,
    every: int = 1,
    fix_k3: bool = True,
    log: Callable[[str], None] | None = None,
) -> CalibrationResult:
    """:func:`~vsensor_env.vision.checkerboard.calibrate` on a video or a folder of images;
    ``log`` gets a line per image (board found or not, and how long the search took)."""
    images = read_images(source, every=every)
    if log is None:
        return calibrate(images, board, fix_k3=fix_k3)
    t0 = [time.perf_counter()]

    def progress(i: int, found: bool) -> None:
        now = time.perf_counter()
        what = "board found" if found else "no board"
        log(f"image {i + 1}/{len(images)}: {what} ({now - t0[0]:.1f} s)")
        t0[0] = now

    return calibrate(images, board, fix_k3=fix_k3, progress=progress)


def calibrated_machine(machine: Any, result: CalibrationResult, board: Checkerboard, source: str):
    """``machine`` with the calibrated lens: ``focal_px``, ``principal_px``, the distortion and
    ``[camera.calibration]`` (what was measured, on which board, from where, when)."""
    from vsensor_env.machine import MachineFileError

    cam = machine.to_dict()["camera"]
    if cam["model"] != "pinhole":
        raise MachineFileError(
            f"{machine.source}: camera.model: {cam['model']!r}; allowed: 'pinhole' (a "
            "calibrated lens is a pinhole camera; set camera.model = 'pinhole' first)"
        )
    size = (cam["width"], cam["height"])
    if tuple(result.image_size) != size:
        raise MachineFileError(
            f"{machine.source}: camera.width, camera.height: {size[0]} x {size[1]} px, but the "
            f"calibration images are {result.image_size[0]} x {result.image_size[1]} px; "
            "allowed: the resolution the images were taken at"
        )
    created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    return machine.with_camera(
        focal_px=result.focal_px,
        principal_px=list(result.principal_px),
        distortion=result.distortion_dict(),
        calibration={
            "rms_px": result.rms_px,
            "views": result.views,
            "board": board.to_list(),
            "source": str(source),
            "created": created,
        },
    )
