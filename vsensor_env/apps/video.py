"""Video in and out: render the env to a compressed video, and measure forces from a video.

``render_video`` runs ``FourBarVision-v0`` along a crank-speed law, draws every frame with
:class:`~vsensor_env.vision.render.FrameRenderer` at the chosen camera, and writes

* ``<stem>.mp4`` (OpenCV ``VideoWriter``, ``mp4v`` codec: lossy, 4:2:0 chroma, like real footage),
* ``<stem>_truth.csv``: per frame the time, the true reactions, the crank state, the true pixel
  positions of P0, P1, P2 (and, behind a distorting lens, where an ideal lens would put them:
  ``u0_undist_px`` ...) and the ideal points in mm,
* ``<stem>_meta.json``: camera (model, pose, focal length, lens), law, mechanism, marker
  colours, and the machine description when rendered for one.

With ``machine=`` (a machine file, :mod:`vsensor_env.machine`) the video shows that machine:
its linkage, camera (lens distortion included: frames are drawn through the lens, see
:class:`~vsensor_env.vision.render.LensWarp`), frame rate and marker colours.

The three are written under temporary names and moved into place together at the end, so an
interrupted render leaves none of them half-written (and an existing set untouched).

``track_video`` reads a video with OpenCV, HSV-tracks the three markers
(:class:`~vsensor_env.vision.tracking.MarkerTracker`), calibrates px -> mm from the known crank
length, runs a sensor (:class:`~vsensor_env.sensors.pipeline.SensorPipeline`: a sensor file or a
built-in name) on the measured points, and returns everything in a :class:`TrackReport`.

**Lens.** With a machine whose lens distorts, the tracked centroids are undistorted
(``cv2.undistortPoints``, back to the pixels of the same camera with an ideal lens) before the
calibration and the px -> mm conversion: the chain then sees what the training data saw.

**Camera vibration.** The chain is relative to P0, so a shaking camera's translation cancels;
its rotation is taken out about P0 with the rocker pivot B's circle
(:mod:`~vsensor_env.measurement.stabilise`), only when the camera shakes and turns: a still
camera's centroids are used as tracked.

**Calibration rule.** ``mm_per_px = crank_length_mm / mean |P1 - P0|`` over the frames of the
first ``calibration_revolutions`` crank revolution(s) in which both markers are tracked (the end
of a revolution is where the unwrapped image angle of ``P1 - P0`` has turned by 2 pi). Averaging
over whole turns evens out the foreshortening of a tilted view. If the video holds less than
that, all tracked frames are used and a message says so. The one scale converts every frame,
the earlier ones included (offline processing; a live system would wait one revolution).

**Uncertainty in a video.** Of the paper's sources only the camera pose can be baked into
pixels: ``uncertainty="paper"`` draws a Table 3 pose (kept in frame), ``"paper_test"`` uses the
Table 5 pose. Centroid noise is what tracking a compressed video produces by itself, and the
crank-length error is whatever ``crank_length_mm`` the tracker is given.

**Failure handling.** A video that ends early or stops decoding, a marker that is lost for good
or never found: the frames read so far are processed, the affected forces are NaN, and
:attr:`TrackReport.messages` says what happened. Only a file that cannot be opened at all, or
that yields no frame, raises (``FileNotFoundError`` / ``ValueError``).
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vsensor_env._compat import renamed_argument
from vsensor_env._files import VIDEO_SUFFIXES, replace_on_success
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import REV_PER_S, MotionLaw, MultiSine, as_law
from vsensor_env.vision.camera import CAMERA_MODELS
from vsensor_env.vision.camera_tracking import (
    FOOTAGE_HUE_TOL_DEG,
    FOOTAGE_MIN_CHROMA,
    MARKER_MODEL_FORMAT,
    as_fiducials,
    camera_tracker,
    p1_p2_length,
    video_tracker,
)
from vsensor_env.vision.markers import marker_rgb, parse_marker_colors

if TYPE_CHECKING:  # loaded where a video is rendered: importing this module stays light
    from vsensor_env.vision.imaging import Imaging, ImagingModel
    from vsensor_env.vision.render import FrameRenderer

__all__ = [
    "FORCE_COLUMNS",
    "force_columns",
    "MARKERS",
    "MM_COLUMNS",
    "PX_COLUMNS",
    "UNCERTAINTIES",
    "UNDIST_PX_COLUMNS",
    "RenderReport",
    "TrackReport",
    "calibrate_scale",
    "forces_csv_header",
    "forces_csv_row",
    "open_video",
    "plot_forces",
    "read_csv_columns",
    "render_video",
    "track_video",
    "truth_paths",
    "video_sensor",
    "told_exposure",
    "calibrate_markers",
    "camera_exposure_s",
    "fits_exposure",
    "exposure_fit_message",
    "fitted_exposure_s",
    "camera_readout_s",
    "camera_tracker",
    "machine_defaults",
    "video_tracker",
    "write_forces_csv",
]

UNCERTAINTIES = ("none", "paper", "paper_test")
#: The default linkage's (the four-bar's) markers and force columns [N].
MARKERS = FourBarMechanism.marker_names
FORCE_COLUMNS = tuple(f"{name}_N" for name in FourBarMechanism.reaction_names)


def force_columns(names: Sequence[str] = FourBarMechanism.reaction_names) -> tuple[str, ...]:
    """CSV columns of a linkage's reactions (its ``reaction_names``): ``F_xA_N``, ...; the
    four-bar's are :data:`FORCE_COLUMNS`."""
    return tuple(f"{name}_N" for name in names)


#: 1-sigma std of each force [N], written after the forces for sensors that report one.
STD_COLUMNS = tuple(c.replace("_N", "_std_N") for c in FORCE_COLUMNS)
PX_COLUMNS = ("u0_px", "v0_px", "u1_px", "v1_px", "u2_px", "v2_px")
#: Pixels of the ideal lens (undistorted), written when the camera's lens distorts.
UNDIST_PX_COLUMNS = tuple(c.replace("_px", "_undist_px") for c in PX_COLUMNS)
MM_COLUMNS = ("x1_mm", "y1_mm", "x2_mm", "y2_mm")
#: Highest frame rate [Hz] and frame side [px] OpenCV's mp4v encoder accepts (a 16-bit time
#: base; 13-bit sizes).
MAX_VIDEO_FPS = 65535
#: Frame rates [Hz] a tracked video may have (decided in issue 26): below, the sensors' 3 Hz
#: filters and the crank tracking (up to 3 rev/s) cannot work; above, the mp4v limit, and a
#: rate no camera records (--fps 1e9 tried to allocate 75 GB).
TRACK_FPS_RANGE = (10.0, float(MAX_VIDEO_FPS))
MAX_VIDEO_SIDE_PX = 8191


class MarkerGeometryError(ValueError):
    """The tracked markers do not move like the linkage (swapped or wrong marker colours, or a
    crank length or mechanism that does not match the video): forces would be wrong."""


def truth_paths(video: str | Path) -> tuple[Path, Path]:
    """``(<stem>_truth.csv, <stem>_meta.json)`` next to a video."""
    video = Path(video)
    return (
        video.with_name(video.stem + "_truth.csv"),
        video.with_name(video.stem + "_meta.json"),
    )


# ====================================================================== rendering
@dataclass(frozen=True)
class RenderReport:
    video: Path
    truth_csv: Path
    meta_json: Path
    n_frames: int
    fps: float
    width: int
    height: int
    camera_model: str
    camera_pose: dict[str, float]
    wall_s: float


def _build_env(
    uncertainty: str, law: MotionLaw, seconds: float, machine: Any, camera: dict,
    exposure_s: float = 0.0,
):  # fmt: skip
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
    from vsensor_env.envs.wrappers import CameraPoseUncertainty, MotionLawFollower
    from vsensor_env.physics.motion import law_speed_bounds
    from vsensor_env.uncertainty.specs import Fixed
    from vsensor_env.uncertainty.tables import POSE_OFFSETS, TABLE5

    if machine is not None:
        machine.check_law(law, seconds)
        env = FourBarVisionEnv(control="speed", machine=machine, exposure_s=exposure_s)
    else:
        lo, hi = law_speed_bounds(law, 0.0, 3600.0, camera["frame_rate"])
        env = FourBarVisionEnv(
            control="speed",
            min_crank_speed=min(0.0, lo),
            max_crank_speed=max(4.0 * REV_PER_S, hi),
            exposure_s=exposure_s,
            **camera,
        )
    if uncertainty == "paper":
        env = CameraPoseUncertainty(env)
    elif uncertainty == "paper_test":
        fixed = {k: Fixed(TABLE5[k]) for k in POSE_OFFSETS}
        env = CameraPoseUncertainty(env, **fixed)
    return MotionLawFollower(env, law)


def render_video(
    out: str | Path,
    seconds: float,
    *,
    uncertainty: str = "none",
    camera: str | None = None,
    focal_length_px: float | None = None,
    width: int | None = None,
    height: int | None = None,
    frame_rate: float | None = None,
    seed: int = 0,
    law: MotionLaw | Any = None,
    marker_colors: Sequence[Any] | str | None = None,
    machine: Any = None,
    imaging: Any = None,
    fiducials: Any = None,
    fps: float | None = None,
    overwrite: bool = True,
    progress: bool = False,
) -> RenderReport:
    """Write a video of the env, its ground-truth CSV and its metadata (module docstring).

    Arguments:
        out: the video path (``.mp4``; OpenCV picks the container from the suffix).
        seconds: duration [s]; ``round(seconds * frame_rate)`` frames, frame k at
            ``t = k / frame_rate``.
        uncertainty: ``"none"``, ``"paper"`` (Table 3 camera pose) or ``"paper_test"`` (Table 5).
        camera: ``"orthographic"`` (default: the env's camera) or ``"pinhole"`` (perspective,
            same pose).
        focal_length_px: pinhole focal length [px]; default: a 28 deg horizontal field of view.
        width, height: resolution [px] (default 2240 x 1200). frame_rate: [Hz] (default
            60; ``fps`` is its deprecated old name); also the physics frame rate.
        seed: seeds the law (when ``law`` is None), the start angle and the pose draw.
        law: crank-speed law; default a random multi-sine (0.5 to 3 rev/s, the paper's kind).
        marker_colors: P0, P1, P2 colours: RGB triples, or names / ``#RRGGBB`` as in
            :func:`marker_rgb`; default red, green, blue.
        machine: a machine file or :class:`~vsensor_env.machine.Machine`: its linkage, camera,
            frame rate, drive range and marker colours (then leave the camera arguments out).
        imaging: what a real camera adds (:class:`~vsensor_env.vision.imaging.Imaging`, a
            spec string such as ``"background=coffee,noise=3,jpeg_quality=30"`` or a dict),
            seeded by ``seed``; None: the renderer's ideal frames, bit for bit. A machine's
            ``[camera] readout_s`` renders its rolling shutter, ``exposure_s`` its motion
            blur.
        fiducials: printed ArUco/AprilTag markers instead of colour discs
            (:class:`~vsensor_env.vision.markers.FiducialMarkers`, or ``"aruco"`` for the
            default ones); default: the machine's ``[markers] type``, else colour discs.
        overwrite: False: files that another run wrote meanwhile are never replaced
            (:class:`~vsensor_env._files.OutputExistsError`, none of the three is written).
        progress: a progress bar over the frames on stderr (:mod:`vsensor_env._progress`).
    """
    from vsensor_env.vision.imaging import as_imaging

    fps = renamed_argument(frame_rate, fps, name="frame_rate", old_name="fps", where="render_video")
    if uncertainty not in UNCERTAINTIES:
        raise ValueError(f"uncertainty={uncertainty!r} must be one of {UNCERTAINTIES}")
    given = {"camera": camera, "focal_length_px": focal_length_px, "width": width,
             "height": height, "frame_rate": fps, "marker_colors": marker_colors}  # fmt: skip
    machine, fps = _render_machine(machine, given, fps)
    camera = camera or "orthographic"
    fps = 60.0 if fps is None else fps
    _check_render_arguments(seconds, fps, camera, seed, width=width, height=height)
    out = _render_path(out)
    n_frames = max(1, int(round(seconds * fps)))
    imaging = as_imaging(imaging)
    fiducials = as_fiducials(fiducials, machine)
    imaging = _camera_imaging(imaging, machine, fps)
    law = _render_law(law, seed)
    start = time.perf_counter()
    env_camera = _env_camera(camera, focal_length_px, width, height, fps, marker_colors)
    exposure = 0.0 if imaging is None else imaging.exposure_s
    env = _build_env(uncertainty, law, float(seconds), machine, env_camera, exposure)
    base = env.unwrapped
    _, info = env.reset(seed=seed)
    # The env's camera (pose drawn by the wrapper at reset) and its crank-length calibration.
    pose, cam, mm_per_px = base.camera_pose, base.camera, base.mm_per_px
    renderer, model = _frame_renderer(base, imaging, fiducials, seed)
    _check_markers_apart(env, mm_per_px, renderer)
    truth_csv, meta_json = truth_paths(out)
    # Written under temporary names and moved into place only when complete: an interrupted
    # render (Ctrl-C) leaves neither a partial video nor a partial truth CSV.
    files = replace_on_success(out, truth_csv, meta_json, overwrite=overwrite)
    with files as (tmp_video, tmp_truth, tmp_meta):
        crf = 0 if imaging is None else imaging.h264_crf
        writer = _video_writer(tmp_video, out, float(fps), (base.width, base.height), crf)
        _render_frames(env, info, renderer, model, writer, tmp_truth, n_frames, progress=progress)
        _check_written_video(tmp_video, out, n_frames)
        meta = _render_meta(
            out, base, pose, cam, mm_per_px, renderer, n_frames=n_frames, fps=float(fps),
            crf=crf, machine=machine, uncertainty=uncertainty, seed=seed, law=law,
            fiducials=fiducials, imaging=imaging,
        )  # fmt: skip
        tmp_meta.write_text(json.dumps(meta, indent=2))
    return RenderReport(out, truth_csv, meta_json, n_frames, float(fps), base.width, base.height,
                        base.camera_model, pose.to_dict(), time.perf_counter() - start)  # fmt: skip


def _env_camera(
    camera: str,
    focal_length_px: float | None,
    width: int | None,
    height: int | None,
    fps: float,
    marker_colors: Sequence[Any] | str | None,
) -> dict[str, Any]:
    """The env's camera settings: model, focal length [px], frame size [px] (default
    2240 x 1200), frame rate [Hz] and marker colours (RGB; None: the env's)."""
    return {
        "width": 2240 if width is None else int(width),
        "height": 1200 if height is None else int(height),
        "frame_rate": float(fps),
        "camera_model": camera,
        "focal_length_px": focal_length_px,
        "marker_colors": None if marker_colors is None else marker_rgb(marker_colors),
    }


def _render_machine(machine: Any, given: dict[str, Any], fps: float | None) -> tuple[Any, Any]:
    """``(machine, frame rate [Hz])``: the machine loaded and its frame rate, refusing the
    camera arguments it sets; without a machine, none and ``fps`` as given."""
    if machine is None:
        return None, fps
    from vsensor_env.machine import as_machine

    machine = as_machine(machine)
    clash = [k for k, v in given.items() if v is not None]
    if clash:
        raise ValueError(
            f"the machine {machine.source!r} sets the camera; do not also give "
            f"{', '.join(clash)} (edit the machine file instead)"
        )
    return machine, machine.frame_rate


def _check_render_arguments(
    seconds: float, fps: float, camera: str, seed: Any, *, width: Any, height: Any
) -> None:
    """Refuse a camera model, duration, frame rate [Hz], seed or frame side [px] that cannot
    be rendered or that the mp4v encoder cannot take."""
    if camera not in CAMERA_MODELS:
        raise ValueError(f"camera={camera!r} must be one of {CAMERA_MODELS}")
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds={seconds!r} must be positive")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps={fps!r} Hz must be positive")
    if fps > MAX_VIDEO_FPS:
        raise ValueError(f"fps={fps!r} Hz: the mp4v encoder takes at most {MAX_VIDEO_FPS} Hz")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed={seed!r} must be a non-negative integer")
    for name, side in (("width", width), ("height", height)):
        if isinstance(side, int | np.integer) and side > MAX_VIDEO_SIDE_PX:
            raise ValueError(
                f"{name}={side} px: the mp4v encoder takes at most {MAX_VIDEO_SIDE_PX} px"
            )


def _render_path(out: str | Path) -> Path:
    """The video file to write, refused where it is not a video container's name, is a
    folder, or lies in a folder that does not exist."""
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(
            f"{str(out)!r}: videos are written as {', '.join(VIDEO_SUFFIXES)} (mp4v); "
            f"{out.suffix or 'no extension'} is not a video container"
        )
    if out.is_dir():
        raise ValueError(f"{str(out)!r} is a directory; give a video file name")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"output folder {str(out.parent)!r} does not exist")
    return out


def _camera_imaging(imaging: Imaging | None, machine: Any, fps: float) -> Imaging | None:
    """What the camera adds to the frames: ``imaging`` with the machine camera's rolling
    shutter and exposure [s], refused where it contradicts them or exposes longer than a
    frame."""
    from vsensor_env.vision.imaging import Imaging

    for key in ("readout_s", "exposure_s"):  # the machine's camera: its shutter and exposure
        stated = 0.0 if machine is None else getattr(machine, key)
        if stated > 0:
            given = 0.0 if imaging is None else getattr(imaging, key)
            if given not in (0.0, stated):
                raise ValueError(
                    f"imaging {key}={given:g} s contradicts the machine's camera "
                    f"(camera.{key} = {stated:g} s); edit the machine file instead"
                )
            imaging = replace(imaging or Imaging(), **{key: stated})
    if imaging is not None and imaging.exposure_s > 1.0 / fps:
        raise ValueError(
            f"imaging exposure_s={imaging.exposure_s:g} s is longer than a frame (1 / {fps:g} Hz)"
        )
    return imaging


def _render_law(law: MotionLaw | Any, seed: int) -> MotionLaw:
    """The crank-speed law to drive: as given, else a random multi-sine of 0.5 to 3 rev/s
    drawn with ``seed`` (the paper's kind)."""
    if law is None:
        return MultiSine.random(seed, min_speed=0.5 * REV_PER_S, max_speed=3.0 * REV_PER_S)
    return as_law(law)


def _frame_renderer(
    base: Any, imaging: Imaging | None, fiducials: Any, seed: int
) -> tuple[FrameRenderer, ImagingModel | None]:
    """``(renderer, model)``: what draws the env's frames at its camera (its markers, bars and
    any background scene), and what a real camera adds to them (None: ideal frames)."""
    from vsensor_env.vision.imaging import ImagingModel, marker_paths_px
    from vsensor_env.vision.render import FrameRenderer

    cam, mech = base.camera, base.mechanism
    colors = {} if base.marker_colors is None else {"marker_colors": base.marker_colors}
    if fiducials is not None:
        colors["fiducials"] = fiducials
    if imaging is not None and imaging.bar_in_front is not None:
        colors["front_bar"] = imaging.bar_in_front
    renderer = FrameRenderer(cam, mech, **colors)
    if imaging is None:
        return renderer, None
    model = ImagingModel(
        imaging, width=base.width, height=base.height,
        marker_radius_px=renderer.marker_radius_px, marker_colors=renderer.marker_colors,
        seed=seed,
    )  # fmt: skip
    if imaging.background is not None or imaging.distractors:
        scene = model.background(marker_paths_px(cam, mech), renderer.background_color)
        renderer = FrameRenderer(cam, mech, background=scene, **colors)
    return renderer, model


def _check_markers_apart(env: Any, mm_per_px: float, renderer: FrameRenderer) -> None:
    """Refuse (closing ``env``) a camera at which the crank [px] is shorter than two markers:
    P0 and P1 would overlap."""
    crank_px = 1000.0 * env.unwrapped.mechanism.crank_length / mm_per_px
    if crank_px < 2.0 * renderer.marker_radius_px + 2.0:
        env.close()
        raise ValueError(
            f"at this camera the crank is {crank_px:.3g} px long, less than two markers "
            f"({2 * renderer.marker_radius_px:.3g} px): P0 and P1 would overlap; use a longer "
            "focal length or a larger frame"
        )


def _truth_header(mech: Any, cam: Any) -> list[str]:
    """The truth CSV's columns: time, true reactions [N], crank state, marker pixels and
    points [mm], and an ideal lens's pixels behind a distorting one."""
    header = ["frame", "time_s", *force_columns(mech.reaction_names), "crank_angle_rad",
              "crank_speed_rad_s"]  # fmt: skip
    header += [*PX_COLUMNS, "in_frame_P0", "in_frame_P1", "in_frame_P2", *MM_COLUMNS]
    if cam.lens is not None:
        header += list(UNDIST_PX_COLUMNS)
    return header


def _truth_row(k: int, info: Mapping[str, Any], cam: Any) -> list[Any]:
    """Frame ``k``'s row of the truth CSV, from the env's ``info`` (columns of
    :func:`_truth_header`)."""
    crank = info["crank"]
    row = (
        [k, f"{info['time']:.6f}"]
        + [f"{v:.6f}" for v in info["reactions"]]
        + [f"{crank['angle']:.6f}", f"{crank['speed']:.6f}"]
        + [f"{v:.4f}" for v in info["points_px"].ravel()]
        + [int(v) for v in info["visible"]]
        + [_fmt(v, 4) for v in info["points"]]
    )
    if cam.lens is not None:  # where an ideal lens would show the markers
        row += [f"{v:.4f}" for v in cam.undistort_px(info["points_px"]).ravel()]
    return row


def _render_frames(
    env: Any,
    info: Mapping[str, Any],
    renderer: FrameRenderer,
    model: ImagingModel | None,
    writer: Any,
    truth_csv: Path,
    n_frames: int,
    *,
    progress: bool,
) -> None:
    """Step the env through ``n_frames`` frames from its reset (``info``): each drawn,
    encoded by ``writer`` and its ground truth written as a row of ``truth_csv``; the env
    closed and the writer released at the end."""
    import cv2

    from vsensor_env._progress import progress_bar

    base = env.unwrapped
    cam = base.camera
    bgr = np.empty((base.height, base.width, 3), np.uint8)
    bar = progress_bar(n_frames, desc="render", unit="frame", enabled=progress)
    try:
        with truth_csv.open("w", newline="") as fh:
            rows = csv.writer(fh)
            rows.writerow(_truth_header(base.mechanism, cam))
            for k in range(n_frames):
                if k:
                    _, _, _, _, info = env.step(None)
                # The env's own projection (P0, P1, P2, B) and its noise-free measurement.
                if model is None:
                    rgb = renderer.render(base.joint_pixels())
                else:
                    rgb = model.render(renderer, base.exposed_joint_pixels, info["time"])
                cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR, dst=bgr)
                writer.write(bgr)
                rows.writerow(_truth_row(k, info, cam))
                bar.update()
    finally:
        bar.close()
        writer.release()
        env.close()


def _render_meta(
    out: Path,
    base: Any,
    pose: Any,
    cam: Any,
    mm_per_px: float,
    renderer: FrameRenderer,
    *,
    n_frames: int,
    fps: float,
    crf: int,
    machine: Any,
    uncertainty: str,
    seed: int,
    law: MotionLaw,
    fiducials: Any,
    imaging: Imaging | None,
) -> dict[str, Any]:
    """The metadata JSON of a rendered video: camera (model, pose, focal length, lens), law,
    mechanism, markers, and what the camera added."""
    meta = {
        "video": out.name,
        "n_frames": n_frames,
        "fps": fps,
        "width": base.width,
        "height": base.height,
        "codec": "h264" if crf else "mp4v",
        "camera_model": base.camera_model,
        "camera_pose": pose.to_dict(),
        "focal_length_px": getattr(cam, "focal_px", None),
        "principal_px": getattr(cam, "principal_px", None),
        "distortion": None if cam.lens is None else list(cam.lens.coefficients),
        "machine": None if machine is None else machine.to_dict(),
        "uncertainty": uncertainty,
        "seed": seed,
        "law": law.to_dict(),
        "mechanism": base.mechanism.to_dict(),
        "crank_length_mm": base.mechanism.crank_length * 1000.0,
        "mm_per_px": mm_per_px,
        "marker_radius_px": renderer.marker_radius_px,
        "marker_colors_rgb": [list(c) for c in renderer.marker_colors],
        "pixel_convention": "pixel centres at half-integers, u right, v down",
    }
    if fiducials is not None:
        meta["markers"] = fiducials.to_dict()
    if imaging is not None:  # what the camera added, and its seed
        meta["imaging"] = imaging.to_dict()
    return meta


class _H264Writer:
    """``cv2.VideoWriter``'s ``write``/``release`` over PyAV's libx264 encoder (BGR frames in,
    4:2:0 H.264 at a constant rate factor out): OpenCV's pip wheel has no H.264 encoder."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int], crf: int) -> None:
        try:
            import av
        except ImportError:
            raise ValueError(
                "imaging h264_crf needs PyAV (the libx264 encoder): pip install "
                "'fourbarvision[video]' (or av)"
            ) from None
        from fractions import Fraction

        formats = {".mp4": "mp4", ".mkv": "matroska", ".mov": "mov"}
        if path.suffix.lower() not in formats:
            raise ValueError(f"H.264 video {str(path)!r} must be .mp4, .mkv or .mov")
        self._av = av
        self._container = av.open(str(path), "w", format=formats[path.suffix.lower()])
        rate = Fraction(fps).limit_denominator(1001)
        self._stream = self._container.add_stream("libx264", rate=rate)
        self._stream.width, self._stream.height = size
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": str(int(crf)), "preset": "veryfast", "threads": "1"}

    def write(self, bgr: np.ndarray) -> None:
        frame = self._av.VideoFrame.from_ndarray(bgr, format="bgr24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def release(self) -> None:
        if self._container is None:
            return
        try:
            for packet in self._stream.encode():  # flush the encoder's delayed frames
                self._container.mux(packet)
        finally:
            self._container.close()
            self._container = None


def _video_writer(tmp: Path, out: Path, fps: float, size: tuple[int, int], h264_crf: int):
    """The writer of a rendered video: OpenCV's mp4v, or libx264 for ``h264_crf`` > 0."""
    import cv2

    if h264_crf:
        return _H264Writer(tmp, fps, size, h264_crf)
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    if not writer.isOpened():
        writer.release()
        raise ValueError(
            f"OpenCV cannot write {str(out)!r} with the mp4v codec (use a .mp4, .mkv or .avi name)"
        )
    return writer


# ====================================================================== tracking
@dataclass
class TrackReport:
    """What :func:`track_video` measured; arrays have one row per decoded frame."""

    video: Path
    fps: float
    time_s: np.ndarray
    points_px: np.ndarray  # (n, 3, 2) tracked P0, P1, P2 in the image, NaN where lost
    visible: np.ndarray  # (n, 3) bool
    points_mm: np.ndarray  # (n, 4) [x1, y1, x2, y2] mm relative to P0
    forces: np.ndarray  # (n, 4) [F_xA, F_yA, F_xB, F_yB] N, NaN where no estimate
    mm_per_px: float
    calibration_frames: int
    expected_frames: int | None
    sensor: str
    messages: list[str] = field(default_factory=list)
    decode_track_s: float = math.nan
    #: CPU time of this process over the decoding and tracking [s] (other processes' load
    #: does not count; a single-threaded decoder and tracker make it their cost).
    decode_track_cpu_s: float = math.nan
    total_s: float = math.nan
    #: (n, 3, 2) the tracked centroids undistorted (pixels of an ideal lens), or None when
    #: the camera has no lens distortion; the forces come from these.
    undistorted_px: np.ndarray | None = None
    #: (n, 4) 1-sigma std of the forces [N] (NaN where none), or None when the sensor does not
    #: report one (``supports_std``).
    forces_std: np.ndarray | None = None
    #: (n, 3) the tracker's confidence in each marker [0, 1] (0 where lost); None: not known.
    confidence: np.ndarray | None = None
    #: The rolling-shutter readout time [s] the markers were resampled with (0: none).
    readout_s: float = 0.0
    #: The exposure [s] the tracker and the sensor modelled, stated or fitted (0: none).
    exposure_s: float = 0.0
    #: (n,) the vibrating camera's rotation [rad, image axes] removed from the points about P0
    #: (:mod:`~vsensor_env.measurement.stabilise`); None: a still camera, nothing removed.
    camera_rotation_rad: np.ndarray | None = None
    #: (n, 3) when each marker was seen after its frame's time [s] (a rolling shutter's row
    #: offset; ``points_mm`` are resampled to the frame times); None: a global shutter.
    marker_time_s: np.ndarray | None = None
    #: Names of the columns of ``forces`` (the sensor's linkage's ``reaction_names``).
    force_names: tuple[str, ...] = FourBarMechanism.reaction_names

    @property
    def n_frames(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def complete(self) -> bool:
        """All expected frames were decoded and every marker was tracked in every frame."""
        ended_early = self.expected_frames is not None and self.n_frames < self.expected_frames
        return not ended_early and bool(self.visible.all())


def _check_track_fps(fps: float, *, stated: bool) -> None:
    """Refuse a frame rate outside :data:`TRACK_FPS_RANGE` (``stated``: the container's)."""
    lo, hi = TRACK_FPS_RANGE
    if not lo <= fps <= hi:
        where = "the video's container says" if stated else "the frame rate is"
        fix = "; pass the true rate with --frame-rate" if stated else ""
        raise ValueError(
            f"{where} {fps:g} Hz; a tracked video must be between {lo:g} and {hi:g} fps{fix}"
        )


def check_not_mirrored(points_mm: np.ndarray, mechanism: Any) -> None:
    """Raise :class:`MarkerGeometryError` when the tracked points fit the linkage only flipped
    left-right or upside down (a mirrored video, or a camera mounted behind the machine):
    P2 must stay at the rocker length from B, and a mirror image moves B (decided in issue
    26: refused, since the forces of the mirrored linkage are not the machine's)."""
    from vsensor_env.measurement.marker_geometry import MIN_FRAMES, pivot_circle

    circle = pivot_circle(mechanism)
    pts = np.asarray(points_mm, float)
    ok = np.isfinite(pts).all(axis=1)
    if circle is None or ok.sum() < MIN_FRAMES:
        return
    rocker = circle[1]
    b = 1000.0 * np.asarray(circle[0], float)
    p2 = pts[ok, 2:4]

    def misfit(flip: np.ndarray) -> float:
        dist = np.linalg.norm(p2 * flip - b, axis=1)
        return float(np.median(np.abs(dist / (1000.0 * rocker) - 1.0)))

    direct = misfit(np.array([1.0, 1.0]))
    for flip, how in (((-1.0, 1.0), "left-right"), ((1.0, -1.0), "upside down")):
        flipped = misfit(np.array(flip))
        if direct > 0.15 and flipped < 0.05:
            raise MarkerGeometryError(
                f"the video looks mirrored {how}: P2 keeps the {1000 * rocker:.4g} mm rocker "
                f"length from B only in the mirror image (median misfit {100 * flipped:.1f} %, "
                f"{100 * direct:.0f} % as recorded); un-mirror the video (e.g. ffmpeg -vf "
                f"{'hflip' if how == 'left-right' else 'vflip'}) or view the machine from the "
                "front; no forces are reported (--no-geometry-check skips this test)"
            )


def _check_written_video(path: Path, shown: Path, n_frames: int) -> None:
    """Re-open the encoded video and check that it holds ``n_frames`` readable frames, the
    last one included: OpenCV's writer reports no write error (a full disk or a file-size
    limit leaves a file with fewer frames, or none readable)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        counted = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
        last_ok = False
        if counted == n_frames:
            cap.set(cv2.CAP_PROP_POS_FRAMES, n_frames - 1)
            last_ok = cap.read()[0]
    finally:
        cap.release()
    if counted != n_frames or not last_ok:
        size = path.stat().st_size if path.exists() else 0
        found = (
            f"{counted} of {n_frames} frames" if counted != n_frames
            else f"its last frame ({n_frames - 1}) unreadable"
        )  # fmt: skip
        raise OSError(
            f"the video {str(shown)!r} could not be written whole: it reads back with {found} "
            f"({size:,} bytes written; is the disk full, or a file-size limit set?); nothing "
            "was kept"
        )


def camera_exposure_s(exposure_s: float | None, machine: Any) -> float:
    """The camera's exposure [s] as track and watch take it: as given, else the machine's
    ``camera.exposure_s``, else 0 (not modelled)."""
    if exposure_s is None:
        return 0.0 if machine is None else float(machine.exposure_s)
    return float(exposure_s)


def fits_exposure(exposure_s: float | str | None, machine: Any) -> bool:
    """Whether ``vsensor track`` fits the exposure from the video (:func:`fitted_exposure_s`):
    asked (``"fit"``), or stated nowhere (neither given nor in the machine file's
    ``[camera]``). Any other string is refused."""
    if isinstance(exposure_s, str):
        if exposure_s != "fit":
            raise ValueError(f"exposure_s={exposure_s!r} must be a time [s] or 'fit'")
        return True
    return exposure_s is None and (machine is None or not machine.exposure_stated)


def fitted_exposure_s(video: str | Path, make_tracker: Any, frame_rate: float, max_frames: int):
    """``(exposure_s, n)``: the exposure [s] fitted from how the markers (printed fiducials
    or colour discs) in the first ``max_frames`` frames of ``video`` are smeared by their own
    motion (:func:`~vsensor_env.vision.tracking.fit_exposure_fraction`, tracked by
    ``make_tracker()``, a fresh tracker told no exposure), and the marker-frames it rests
    on; 0 on sharp footage, or where no marker moved enough (n = 0)."""
    from vsensor_env.vision.tracking import fit_exposure_fraction

    cap = open_video(video)

    def frames():
        for _ in range(max_frames):
            ok, frame = cap.read()
            if not ok or frame is None:
                return
            yield frame

    try:
        fraction, n = fit_exposure_fraction(make_tracker(), frames())
    finally:
        cap.release()
    return fraction / frame_rate, n


#: Seconds at the start of a video over which ``vsensor track`` fits an unstated exposure
#: (it stops as soon as enough markers moved: about 10 frames of a running machine).
EXPOSURE_FIT_SECONDS = 2.0


def camera_readout_s(readout_s: float | str | None, machine: Any) -> float | str:
    """The camera's rolling-shutter readout [s] as track and watch take it: as given (a time
    or ``"fit"``), else the machine's ``camera.readout_s``, else 0 (a global shutter)."""
    if isinstance(readout_s, str):
        if readout_s != "fit":
            raise ValueError(f"readout_s={readout_s!r} must be a time [s] or 'fit'")
        return readout_s
    if readout_s is None:
        return 0.0 if machine is None else float(machine.readout_s)
    return float(readout_s)


def calibrate_markers(
    clip: str | Path,
    *,
    marker_colors: str | Sequence[Any] | None = None,
    machine: Any = None,
    max_frames: int = 120,
    hue_tol_deg: float = FOOTAGE_HUE_TOL_DEG,
    min_chroma: float = FOOTAGE_MIN_CHROMA,
    progress: bool = False,
) -> dict[str, Any]:
    """The colour model of the three markers learnt from a short clip of the machine running
    (the footage tracker's learnt hues, hue gates and chroma floors), as a marker-model dict
    for ``track_video(marker_model=...)`` / ``vsensor track --marker-model``.

    Raises ``ValueError`` when a marker is located on fewer than 90 % of the clip's frames
    (the model would be learnt from too little). ``progress``: a bar over the frames on stderr.
    """
    import cv2

    from vsensor_env._progress import progress_bar
    from vsensor_env.physics.mechanism import FourBarMechanism

    if isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 10:
        raise ValueError(f"max_frames={max_frames!r} must be an integer >= 10")
    machine, _, marker_colors = machine_defaults(machine, marker_colors)
    mechanism = FourBarMechanism() if machine is None else machine.mechanism
    hues = parse_marker_colors(marker_colors)
    tracker = video_tracker(hues, hue_tol_deg, min_chroma, mechanism)
    cap = open_video(clip)
    seen, frame = [], None
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    total = min(count, max_frames) if count > 0 else max_frames
    bar = progress_bar(total, desc="calibrate-markers", unit="frame", enabled=progress)
    try:
        while len(seen) < max_frames:
            ok, frame = cap.read(frame)
            if not ok or frame is None:
                break
            seen.append(tracker.track(frame).visible)
            bar.update()
    finally:
        bar.close()
        cap.release()
    if not seen:
        raise ValueError(f"no frame could be decoded from {str(clip)!r}")
    located = np.mean(seen, axis=0)
    if (located < 0.9).any():
        worst = int(np.argmin(located))
        raise ValueError(
            f"marker {MARKERS[worst]} is located on only {100 * located[worst]:.0f} % of the "
            f"{len(seen)} frames of {str(clip)!r} (90 % needed): check --marker-colors and the "
            "light, or film the clip again"
        )
    markers = {}
    for name, color in zip(MARKERS, tracker.learnt_colors()):
        hue = round((240.0 - color.hue_deg) % 360.0, 2)  # back from the BGR frames' hues
        markers[name] = {"hue_deg": hue, "hue_tol_deg": color.hue_tol_deg,
                         "min_chroma": color.min_chroma}  # fmt: skip
    return {"format": MARKER_MODEL_FORMAT, "version": 1, "clip": Path(clip).name,
            "frames": len(seen), "located": [round(float(v), 4) for v in located],
            "markers": markers}  # fmt: skip


def open_video(video: str | Path):
    import cv2

    text = str(video)
    if text.isdigit() or "://" in text:  # Path() would mangle rtsp://host into rtsp:/host
        what = "a camera index" if text.isdigit() else "a stream URL"
        raise ValueError(
            f"video {text!r} is {what}: vsensor track reads recorded files; vsensor watch "
            f"{text} --sensor ... --csv forces.csv reads cameras and streams live"
        )
    path = Path(video)
    if path.is_dir():
        raise ValueError(
            f"video {str(path)!r} is a directory; give a video file (vsensor watch reads a "
            "folder of images)"
        )
    if not path.is_file():
        raise FileNotFoundError(f"video {str(path)!r} does not exist")
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG, [cv2.CAP_PROP_N_THREADS, 1])
    if not cap.isOpened():
        cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(
            f"OpenCV cannot open {str(path)!r} as a video (a truncated .mp4 loses its index, "
            "the moov atom, and cannot be read at all; .mkv and .avi recordings stay readable "
            "up to the cut)"
        )
    return cap


def video_sensor(
    sensor: Any,
    *,
    frame_rate: float,
    machine: Any = None,
    preprocess: str | None = None,
    offline: bool = False,
    source: str,
    messages: list[str],
    exposure_s: float = 0.0,
) -> tuple[Any, str]:
    """``(pipeline, name)``: the sensor for footage at ``frame_rate`` [Hz] of ``machine`` (None: the
    default linkage), its offline form if asked, checked to need nothing but the points; a
    machine mismatch worth knowing is appended to ``messages``. With ``exposure_s`` > 0 [s]
    (the camera's exposure: motion blur) a sensor that models it is told it
    (:func:`~vsensor_env.sensors.registry.with_exposure`); one that does not gets a message."""
    from vsensor_env.sensors.registry import load_sensor

    if not (math.isfinite(exposure_s) and 0.0 <= exposure_s <= 1.0 / frame_rate):
        raise ValueError(
            f"exposure_s={exposure_s!r} s must lie in [0, 1 / frame_rate = "
            f"{1.0 / frame_rate:.6g}] s (a frame is exposed at most for as long as it lasts)"
        )
    pipeline = load_sensor(
        sensor, frame_rate=frame_rate, source=source, preprocess=preprocess,
        mechanism=None if machine is None else machine.mechanism,
    )  # fmt: skip
    name = str(sensor) if isinstance(sensor, str | Path) else pipeline.name
    if exposure_s > 0:
        pipeline = told_exposure(pipeline, exposure_s, messages,
                                 own=isinstance(sensor, str | Path))  # fmt: skip
    if offline and pipeline.causal:
        pipeline = pipeline.offline()
        name = f"{name} (offline: {pipeline.name})"
    if machine is not None:
        from vsensor_env.machine import sensor_machine_warning

        warning = sensor_machine_warning(pipeline, machine)
        if warning:
            messages.append(warning)
    if pipeline.requires:
        raise ValueError(
            f"sensor {pipeline.name!r} needs {list(pipeline.requires)} (the true crank "
            "state); a video does not have it"
        )
    return pipeline, name


def told_exposure(pipeline: Any, exposure_s: float, messages: list[str], *, own: bool) -> Any:
    """``pipeline`` told the camera's exposure ``exposure_s`` > 0 [s] where it models it
    (:func:`~vsensor_env.sensors.registry.with_exposure`: a copy unless it is ``own``, made
    here, so that a caller's sensor is never changed), else as it is with a message."""
    from vsensor_env.sensors.registry import models_exposure, with_exposure

    if not models_exposure(pipeline):
        messages.append(
            f"sensor {pipeline.name!r} does not model the camera's {1000 * exposure_s:g} ms "
            "exposure: its motion blur lags the points by about half of it (kalman, "
            "kalman-smoother and structured model it)"
        )
        return pipeline
    if not own:
        import copy

        pipeline = copy.deepcopy(pipeline)
    return with_exposure(pipeline, exposure_s)


def calibrate_scale(
    px: np.ndarray,
    crank_length_mm: float,
    *,
    revolutions: float = 1.0,
    messages: list[str] | None = None,
) -> tuple[float, np.ndarray, float]:
    """``(mm_per_px, calibration frame indices, turns they cover)`` from the tracked (and
    undistorted) centroids ``px`` (n, 3, 2): the calibration rule of the module docstring.
    ``mm_per_px`` is NaN when P0 and P1 are tracked together in fewer than 3 frames; what
    fell short goes to ``messages``."""
    from vsensor_env.measurement.chain import revolution_window, scale_from_revolution

    messages = [] if messages is None else messages
    cal_idx, turned = revolution_window(px[:, 0], px[:, 1], revolutions=revolutions)
    if cal_idx.size < 3:
        messages.append(
            f"P0 and P1 are tracked together in only {cal_idx.size} frame(s); cannot calibrate "
            "px -> mm, so no forces are estimated"
        )
        return math.nan, cal_idx, turned
    if turned < revolutions * (1.0 - 1e-9):
        messages.append(
            f"only {turned:.2f} crank revolution(s) tracked; the px -> mm calibration uses "
            f"all {cal_idx.size} frames with P0 and P1 (biased by foreshortening)"
        )
    return scale_from_revolution(px[cal_idx, 0], px[cal_idx, 1], crank_length_mm), cal_idx, turned


def track_video(
    video: str | Path,
    sensor: Any = "multibody",
    *,
    preprocess: str | None = None,
    crank_length_mm: float | None = None,
    marker_colors: str | Sequence[Any] | None = None,
    frame_rate: float | None = None,
    calibration_revolutions: float = 1.0,
    hue_tol_deg: float = FOOTAGE_HUE_TOL_DEG,
    min_chroma: float = FOOTAGE_MIN_CHROMA,
    max_frames: int | None = None,
    machine: Any = None,
    check_geometry: bool = True,
    offline: bool = False,
    fps: float | None = None,
    readout_s: float | str | None = None,
    fiducials: Any = None,
    marker_model: Any = None,
    progress: bool = False,
    exposure_s: float | str | None = None,
    stabilise: bool = True,
) -> TrackReport:
    """Track a video and estimate the reactions at every frame (see the module docstring).

    Arguments:
        video: a video file OpenCV can read.
        sensor: a sensor (:class:`~vsensor_env.sensors.pipeline.SensorPipeline`), a sensor
            file or a built-in name (``vsensor sensors``); made for the video's frame rate.
        preprocess: only for a bare zoo regressor file: its preprocessing (see
            :func:`~vsensor_env.sensors.registry.load_sensor`).
        crank_length_mm: the crank length [mm] that calibrates px -> mm; default the
            sensor's mechanism's.
        marker_colors: hues of the P0, P1, P2 markers (:func:`parse_marker_colors`); default
            the machine's, else red, green, blue.
        frame_rate: [Hz]; default the machine's, else the container's (``fps`` is its
            deprecated old name).
        machine: a machine file or :class:`~vsensor_env.machine.Machine`: built-in sensors are
            made for its mechanism, a sensor file must match it, its marker colours and frame
            rate are the defaults, the video must have its camera's resolution, and a
            distorting lens is undistorted (module docstring).
        calibration_revolutions: crank turns averaged by the calibration.
        hue_tol_deg, min_chroma: colour gates of the tracker; ``min_chroma`` (0..255) is
            higher than for synthetic frames because compression smears colour into the grey.
        max_frames: stop after this many frames (None: the whole video).
        check_geometry: before any force is estimated, check that the tracked markers move
            like the sensor's linkage (:func:`check_marker_geometry`); swapped or wrong marker
            colours raise :class:`MarkerGeometryError` instead of giving wrong forces.
        marker_model: a colour model of the markers from a calibration clip
            (:func:`calibrate_markers`; a dict or its JSON file): the tracker starts from it
            instead of the nominal colours (and goes on learning).
        fiducials: printed ArUco/AprilTag markers (``"aruco"`` or a
            :class:`~vsensor_env.vision.markers.FiducialMarkers`), found by id with OpenCV's
            aruco detector instead of the colour tracker; default the machine's
            ``[markers]``, else colour discs.
        readout_s: the camera's rolling-shutter readout time [s] (row ``v`` exposed at
            ``t + readout_s v / height``); default the machine's ``camera.readout_s``, else
            0 (a global shutter); ``"fit"``: fitted from the video
            (:func:`~vsensor_env.measurement.rolling_shutter.fit_readout_s`, a message says
            the value). Each marker's track is resampled to the frame times
            (:mod:`vsensor_env.measurement.rolling_shutter`) before the sensor.
        exposure_s: the camera's exposure time [s] (each frame integrates
            ``[t - exposure_s, t]``: motion blur); default the machine's
            ``camera.exposure_s``. Sensors that model it (kalman, kalman-smoother,
            structured) take it into their measurement model; for others a message says it
            is not modelled. ``"fit"``, and an exposure stated nowhere: fitted from how the
            markers are smeared over the first :data:`EXPOSURE_FIT_SECONDS`
            (:func:`fitted_exposure_s`: a printed pattern's smear, a colour disc's
            elongation along its motion; a message gives the value where they are smeared,
            0 where they are sharp).
        stabilise: take a vibrating camera's rotation out of the points, about P0, with the
            rocker pivot's circle (:mod:`vsensor_env.measurement.stabilise`; a still
            camera's points are left as they are).
        offline: the video is a recording: run the sensor's non-causal counterpart over all
            of it (:meth:`~vsensor_env.sensors.pipeline.SensorPipeline.offline`; ``kalman``
            becomes its smoother). A sensor without one raises ``ValueError``.
        progress: a progress bar over the decoded frames on stderr
            (:mod:`vsensor_env._progress`).
    """
    fps = renamed_argument(frame_rate, fps, name="frame_rate", old_name="fps", where="track_video")
    _check_track_arguments(crank_length_mm, calibration_revolutions, max_frames, readout_s,
                           exposure_s)  # fmt: skip
    machine, camera, marker_colors = machine_defaults(machine, marker_colors)
    hues = parse_marker_colors(marker_colors)
    cap = open_video(video)
    messages: list[str] = []
    try:
        fps = _track_frame_rate(cap, video, fps, machine, messages)
        if camera is not None:
            _check_video_size(cap, video, camera)
        # Load the sensor before decoding: a bad file fails at once, and the one-time
        # import and load costs stay out of the frame rates.
        pipeline, name, exposure_s = _track_sensor(
            video, sensor, exposure_s, frame_rate=fps, machine=machine, preprocess=preprocess,
            offline=offline, max_frames=max_frames, messages=messages,
            tracker_kw=dict(hues=hues, hue_tol_deg=hue_tol_deg, min_chroma=min_chroma,
                            machine=machine, fiducials=fiducials),
        )  # fmt: skip
        if crank_length_mm is None:
            crank_length_mm = 1000.0 * pipeline.mechanism.crank_length
    except BaseException:
        cap.release()
        raise
    start = time.perf_counter()
    cpu_start = time.process_time()
    expected = _expected_frames(cap, max_frames)
    tracker = camera_tracker(hues, hue_tol_deg, min_chroma, pipeline.mechanism, machine=machine,
                             fiducials=fiducials, marker_model=marker_model,
                             exposure_s=exposure_s, frame_rate=fps)  # fmt: skip
    frames = _track_frames(cap, tracker, max_frames, expected, messages, progress=progress)
    frames.decode_track_s = time.perf_counter() - start
    frames.decode_track_cpu_s = time.process_time() - cpu_start
    _check_decoded(frames, video, fps, messages)
    chain = _measurement_chain(
        frames, camera, crank_length_mm, fps, pipeline.mechanism, machine, messages,
        stabilise=stabilise, revolutions=calibration_revolutions, readout_s=readout_s,
    )  # fmt: skip
    if check_geometry and math.isfinite(chain.mm_per_px):
        _check_tracked_geometry(chain, crank_length_mm, marker_colors, pipeline.mechanism)
    forces, std = _sensor_forces(pipeline, chain, frames.confidence, messages)
    messages += _lost_marker_messages(frames.visible, fps, forces)
    if not np.isfinite(forces).any():
        messages.append("no frame gave a force estimate")
    return _track_report(video, fps, frames, chain, forces, std, pipeline=pipeline, name=name,
                         messages=messages, exposure_s=exposure_s,
                         total_s=time.perf_counter() - start)  # fmt: skip


def _check_track_arguments(
    crank_length_mm: float | None,
    calibration_revolutions: float,
    max_frames: int | None,
    readout_s: float | str | None,
    exposure_s: float | str | None,
) -> None:
    """Refuse a crank length, calibration span, frame count, readout or exposure that cannot
    be, before any file is read."""
    if crank_length_mm is not None and not (math.isfinite(crank_length_mm) and crank_length_mm > 0):
        raise ValueError(f"crank_length_mm={crank_length_mm!r} must be a positive length")
    if not (math.isfinite(calibration_revolutions) and calibration_revolutions > 0):
        raise ValueError(f"calibration_revolutions={calibration_revolutions!r} must be positive")
    if max_frames is not None and max_frames < 1:
        raise ValueError(f"max_frames={max_frames!r} must be >= 1 or None")
    camera_readout_s(readout_s, None)
    fits_exposure(exposure_s, None)


def machine_defaults(
    machine: Any, marker_colors: str | Sequence[Any] | None
) -> tuple[Any, Any, str | Sequence[Any] | None]:
    """``(machine, its camera, marker colours)``: the machine loaded (a file or a
    :class:`~vsensor_env.machine.Machine`), its camera (None without a machine) and its marker
    colours as hues [deg] where none are given: what track, watch and calibrate-markers take
    from a machine before they track."""
    if machine is None:
        return None, None, marker_colors
    from vsensor_env.machine import as_machine
    from vsensor_env.vision.markers import rgb_hue_deg

    machine = as_machine(machine)
    camera = machine.camera()
    if marker_colors is None:
        marker_colors = [rgb_hue_deg(c) for c in machine.marker_colors]
    return machine, camera, marker_colors


def _track_frame_rate(
    cap: Any, video: str | Path, fps: float | None, machine: Any, messages: list[str]
) -> float:
    """The frame rate [Hz] the video is tracked at: given, else the machine's, else the
    container's; a given or machine rate the container contradicts gets a message."""
    import cv2

    container_fps = cap.get(cv2.CAP_PROP_FPS)
    user_fps = fps is not None
    if fps is None and machine is not None:
        fps = machine.frame_rate
        if math.isfinite(container_fps) and abs(container_fps - fps) > 1e-3 * fps:
            messages.append(
                f"the video's container says {container_fps:g} fps, the machine file "
                f"{fps:g} fps; the machine's is used (pass frame_rate to override)"
            )
    if fps is None:
        if not (math.isfinite(container_fps) and container_fps > 0):
            raise ValueError(f"{str(video)!r} does not state its frame rate; pass frame_rate")
        fps = float(container_fps)
    elif not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"frame_rate={fps!r} Hz must be positive")
    elif user_fps and math.isfinite(container_fps) and container_fps > 0:
        if abs(fps / container_fps - 1.0) > 0.01:  # velocities scale with fps, forces ~ fps^2
            messages.append(
                f"frame_rate={fps:g} Hz overrides the {container_fps:g} Hz the video states: "
                "speeds and accelerations, so the forces, are computed at that rate"
            )
    _check_track_fps(fps, stated=not user_fps and machine is None)
    return fps


def _check_video_size(cap: Any, video: str | Path, camera: Any) -> None:
    """Refuse a video whose frame size [px] is not the machine camera's: its intrinsics hold
    for that resolution only."""
    import cv2

    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    if size != (camera.width, camera.height) and all(size):
        raise ValueError(
            f"{str(video)!r} is {size[0]} x {size[1]} px but the machine's camera "
            f"(camera.width, camera.height) is {camera.width} x {camera.height} px; "
            "the intrinsics are for that resolution"
        )


def _track_sensor(
    video: str | Path,
    sensor: Any,
    exposure_s: float | str | None,
    *,
    frame_rate: float,
    machine: Any,
    preprocess: str | None,
    offline: bool,
    max_frames: int | None,
    messages: list[str],
    tracker_kw: dict[str, Any],
) -> tuple[Any, str, float]:
    """``(pipeline, name, exposure_s)``: the sensor for the video and the camera's exposure
    [s] it models, stated or fitted from the markers' smear (:func:`fits_exposure`)."""
    fit = fits_exposure(exposure_s, machine)
    asked = exposure_s == "fit"
    exposure_s = 0.0 if fit else camera_exposure_s(exposure_s, machine)
    said = len(messages)

    def made(exposure: float) -> tuple[Any, str]:
        return video_sensor(
            sensor, frame_rate=frame_rate, machine=machine, preprocess=preprocess,
            offline=offline, source=f"{str(video)!r}", messages=messages, exposure_s=exposure,
        )  # fmt: skip

    pipeline, name = made(exposure_s)
    if fit:
        fitted: list[str] = []
        exposure_s = _fit_exposure(video, asked, pipeline, frame_rate, max_frames, fitted,
                                   **tracker_kw)  # fmt: skip
        if exposure_s > 0:  # the sensor made again, told it (its messages once)
            del messages[said:]
            pipeline, name = made(exposure_s)
        messages.extend(fitted)
    return pipeline, name, exposure_s


def _expected_frames(cap: Any, max_frames: int | None) -> int | None:
    """How many frames will be decoded: the container's count, at most ``max_frames``; None
    where the container does not say."""
    import cv2

    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    expected = count if count > 0 else None
    if max_frames is not None and expected is not None:
        expected = min(expected, int(max_frames))
    return expected


@dataclass
class _Frames:
    """The markers tracked in each decoded frame, and what decoding and tracking them cost."""

    image_px: np.ndarray  # (n, 3, 2) centroids in the image [px], NaN where lost
    visible: np.ndarray  # (n, 3) bool
    confidence: np.ndarray  # (n, 3) [0, 1]
    rows: int | None  # the frames' height [px] (None: no frame decoded)
    expected: int | None
    decode_track_s: float = math.nan
    decode_track_cpu_s: float = math.nan


def _track_frames(
    cap: Any,
    tracker: Any,
    max_frames: int | None,
    expected: int | None,
    messages: list[str],
    *,
    progress: bool,
) -> _Frames:
    """The markers found by ``tracker`` in each frame decoded from ``cap`` (released here),
    until the video ends, stops decoding or ``max_frames`` were read."""
    import cv2

    from vsensor_env._progress import progress_bar

    centroids, visible, confidence = [], [], []
    frame, rows = None, None
    bar = progress_bar(expected, desc="track", unit="frame", enabled=progress)
    try:
        while max_frames is None or len(centroids) < max_frames:
            try:
                ok, frame = cap.read(frame)
            except cv2.error as exc:  # a damaged stream may raise instead of returning False
                messages.append(f"decoding stopped at frame {len(centroids)}: {exc}")
                break
            if not ok or frame is None:
                break
            if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
                messages.append(f"frame {len(centroids)} is not 8-bit colour; stopping there")
                break
            result = tracker.track(frame)
            rows = frame.shape[0]
            centroids.append(result.centroids)
            visible.append(result.visible)
            confidence.append(result.confidence)
            bar.update()
    finally:
        bar.close()
        cap.release()
    return _Frames(np.array(centroids), np.array(visible), np.array(confidence), rows, expected)


def _check_decoded(frames: _Frames, video: str | Path, fps: float, messages: list[str]) -> None:
    """Refuse a video that gave no frame; say so where it ended before the frames expected."""
    n = frames.image_px.shape[0]
    if n == 0:
        raise ValueError(f"no frame could be decoded from {str(video)!r}")
    expected = frames.expected
    if expected is not None and n < expected:
        messages.append(
            f"the video ended early: {n} of {expected} frames decoded "
            f"({n / fps:.2f} of {expected / fps:.2f} s); results cover the frames read"
        )


@dataclass(frozen=True)
class _Chain:
    """The tracked pixels turned into the sensor's input: points [mm] relative to P0 at the
    frame times, and each step's by-products."""

    px: np.ndarray  # (n, 3, 2) the pixels the chain read: undistorted, camera rotation out
    undistorted: np.ndarray | None  # (n, 3, 2) an ideal lens's pixels; None: no distortion
    camera_rotation: np.ndarray | None  # (n,) [rad] removed about P0; None: a still camera
    mm_per_px: float  # NaN: not calibrated
    calibration_frames: int
    points_mm: np.ndarray  # (n, 4) [x1, y1, x2, y2] mm relative to P0, NaN where unknown
    marker_time: np.ndarray | None  # (n, 3) [s] rolling-shutter row offsets; None: global
    readout_s: float


def _measurement_chain(
    frames: _Frames,
    camera: Any,
    crank_length_mm: float,
    fps: float,
    mechanism: Any,
    machine: Any,
    messages: list[str],
    *,
    stabilise: bool,
    revolutions: float,
    readout_s: float | str | None,
) -> _Chain:
    """The tracked centroids as the sensor reads them: through an ideal lens, the camera's
    rotation taken out, px -> mm on the crank length, resampled to the frame times."""
    from vsensor_env.measurement.chain import px_to_points_mm

    image_px = frames.image_px
    px, undistorted, camera_rotation = _still_ideal_px(image_px, camera, stabilise=stabilise)
    # px -> mm from the crank length over the first revolution(s).
    mm_per_px, cal_idx, _ = calibrate_scale(px, crank_length_mm, revolutions=revolutions,
                                            messages=messages)  # fmt: skip
    if math.isfinite(mm_per_px):
        points_mm = px_to_points_mm(px, mm_per_px, hold_pivot_px=True)  # P0 is fixed
    else:
        points_mm = np.full((px.shape[0], 4), np.nan)
    readout_s = camera_readout_s(readout_s, machine)
    if readout_s == "fit":
        readout_s = 0.0
        if math.isfinite(mm_per_px):
            readout_s = _fitted_readout_s(points_mm, image_px, frames.rows, fps, mechanism,
                                          messages)  # fmt: skip
    marker_time = None
    if readout_s > 0:
        from vsensor_env.measurement.rolling_shutter import marker_time_offsets, to_frame_times

        # The rows as the sensor read them (distorted image), the points at the frame times.
        marker_time = marker_time_offsets(image_px, readout_s, frames.rows)
        if math.isfinite(mm_per_px):
            points_mm = to_frame_times(points_mm, marker_time, fps)
    return _Chain(px, undistorted, camera_rotation, mm_per_px, int(cal_idx.size), points_mm,
                  marker_time, float(readout_s))  # fmt: skip


def _still_ideal_px(
    image_px: np.ndarray, camera: Any, *, stabilise: bool
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``(px, undistorted, camera_rotation)``: the centroids [px] an ideal lens on a still
    camera would show, the undistorted ones (None: no distortion) and the camera's rotation
    [rad] taken out about P0 (None: not stabilised, or a still camera)."""
    # Behind a distorting lens, the chain reads the centroids an ideal lens would show.
    undistorted = None
    if camera is not None and camera.lens is not None:
        undistorted = camera.undistort_px(image_px)
    px = image_px if undistorted is None else undistorted
    if not stabilise:
        return px, undistorted, None
    from vsensor_env.measurement.stabilise import remove_camera_rotation

    # A vibrating camera's translation cancels relative to P0; its rotation is taken out
    # with the rocker pivot B's circle (a still camera's points are left as they are).
    px, camera_rotation = remove_camera_rotation(px)
    return px, undistorted, camera_rotation


def _fitted_readout_s(
    points_mm: np.ndarray,
    image_px: np.ndarray,
    rows: int,
    fps: float,
    mechanism: Any,
    messages: list[str],
) -> float:
    """The rolling-shutter readout [s] whose resampled points the linkage explains best
    (:func:`~vsensor_env.measurement.rolling_shutter.fit_readout_s`), with a message that
    gives it."""
    from vsensor_env.measurement.rolling_shutter import fit_readout_s

    readout_s = fit_readout_s(points_mm, image_px, rows, fps, mechanism)
    messages.append(
        f"rolling-shutter readout fitted from the video: {1000 * readout_s:.2f} ms"
        + (" (a global shutter)" if readout_s == 0 else "")
        + "; put it in the machine file (camera.readout_s) to skip the fit"
    )
    return readout_s


def _check_tracked_geometry(
    chain: _Chain, crank_length_mm: float, marker_colors: Any, mechanism: Any
) -> None:
    """Refuse markers that do not move like the sensor's linkage: mirrored first (the specific
    diagnosis), then swapped or wrong colours, or lengths that do not match."""
    check_not_mirrored(chain.points_mm, mechanism)
    check_marker_geometry(
        chain.px,
        crank_length_mm=crank_length_mm,
        coupler_length_mm=1000.0 * p1_p2_length(mechanism),
        marker_colors=marker_colors,
        linkage=mechanism,
    )


def _sensor_forces(
    pipeline: Any, chain: _Chain, confidence: np.ndarray, messages: list[str]
) -> tuple[np.ndarray, np.ndarray | None]:
    """``(forces, std)`` [N]: the sensor run over the points, each marker weighted by the
    tracker's confidence where it takes it; NaN where px -> mm is not calibrated."""
    n = chain.points_mm.shape[0]
    width = len(pipeline.mechanism.reaction_names)
    has_std = pipeline.supports_std
    std = np.full((n, width), np.nan) if has_std else None
    # The tracker's confidence widens a marker's measurement std in the sensors that take it.
    extra = {}
    if "confidence" in pipeline.accepts:
        from vsensor_env.measurement.marker_noise import noise_message, noise_weighted_confidence

        # A marker tracked noisier than the others (a codec) counts with its own noise, read
        # causally as vsensor watch reads it (an offline sensor: over the whole recording).
        weights, noise = noise_weighted_confidence(chain.px, confidence, causal=pipeline.causal)
        if noise is not None:
            messages.append(noise_message(noise))
        extra = {"confidence": weights}
    if not math.isfinite(chain.mm_per_px):
        # No points at all: NaN, not whatever an estimator extrapolates from nothing.
        return np.full((n, width), np.nan), std
    if has_std:
        return pipeline.predict(chain.points_mm, return_std=True, **extra)
    return pipeline.predict(chain.points_mm, **extra), std


def _track_report(
    video: str | Path,
    fps: float,
    frames: _Frames,
    chain: _Chain,
    forces: np.ndarray,
    std: np.ndarray | None,
    *,
    pipeline: Any,
    name: str,
    messages: list[str],
    exposure_s: float,
    total_s: float,
) -> TrackReport:
    """What :func:`track_video` measured, frame by frame, as a :class:`TrackReport`."""
    n = frames.image_px.shape[0]
    return TrackReport(
        video=Path(video),
        fps=float(fps),
        time_s=np.arange(n) / fps,
        points_px=frames.image_px,
        visible=frames.visible,
        points_mm=chain.points_mm,
        forces=forces,
        mm_per_px=chain.mm_per_px,
        calibration_frames=chain.calibration_frames,
        expected_frames=frames.expected,
        sensor=name,
        messages=messages,
        decode_track_s=frames.decode_track_s,
        decode_track_cpu_s=frames.decode_track_cpu_s,
        total_s=total_s,
        undistorted_px=chain.undistorted,
        forces_std=std,
        marker_time_s=chain.marker_time,
        readout_s=chain.readout_s,
        exposure_s=float(exposure_s),
        confidence=frames.confidence,
        camera_rotation_rad=chain.camera_rotation,
        force_names=tuple(pipeline.mechanism.reaction_names),
    )


def _fit_exposure(
    video, asked: bool, pipeline, fps: float, max_frames, messages: list, **tracker_kw
) -> float:
    """The exposure [s] track models where it fits it (:func:`fits_exposure`; ``asked``:
    ``"fit"`` was given), with a message that gives a fitted value (0 on sharp footage: a
    message only if asked)."""
    kw = dict(tracker_kw)
    hues, tol, chroma = kw.pop("hues"), kw.pop("hue_tol_deg"), kw.pop("min_chroma")
    frames = int(math.ceil(EXPOSURE_FIT_SECONDS * fps))
    if max_frames is not None:
        frames = min(frames, int(max_frames))
    exposure, n = fitted_exposure_s(
        video, lambda: camera_tracker(hues, tol, chroma, pipeline.mechanism, frame_rate=fps, **kw),
        fps, frames,
    )  # fmt: skip
    message = exposure_fit_message(exposure, n, frames, asked=asked)
    if message:
        messages.append(message)
    return exposure


def exposure_fit_message(exposure_s: float, n: int, frames: int, *, asked: bool) -> str | None:
    """What track and watch say of an exposure fitted (:func:`fits_exposure`): the value
    ``exposure_s`` [s] from ``n`` marker-frames and where to state it; on sharp markers (0),
    or where none moved enough in the ``frames`` read, a message only if ``asked``
    (``"fit"`` was given)."""
    from vsensor_env.vision.tracking import _FIT_MIN_TRAVEL_PX

    if exposure_s > 0:
        why = "" if asked else " and no exposure was stated"
        return (
            f"the markers are motion-blurred{why}: exposure {1000 * exposure_s:.2f} ms fitted "
            f"from their smear ({n} marker-frames); put it in the machine file "
            "(camera.exposure_s) or pass --exposure-s to skip the fit"
        )
    if not asked:
        return None
    return (
        f"exposure fitted from the markers' smear: 0 (sharp, {n} marker-frames)"
        if n
        else f"the exposure could not be fitted: no marker moved {_FIT_MIN_TRAVEL_PX:g} px "
        f"a frame in the first {frames} frames; the motion blur is not modelled"
    )


def check_marker_geometry(
    points_px: np.ndarray,
    *,
    crank_length_mm: float,
    coupler_length_mm: float,
    marker_colors: str | Sequence[Any] | None = None,
    linkage: Any = None,
) -> None:
    """Raise :class:`MarkerGeometryError` unless the tracked P0, P1, P2 (n, 3, 2) px move like
    the linkage: P0 fixed, P1 on an ellipse about it (a circle seen by the camera), and P2 at
    the coupler length from P1, on the rocker's circle about B, in the plane rectified from
    that ellipse, within limits scaled by the video's tracking noise
    (:func:`vsensor_env.measurement.marker_geometry.geometry_problem`; ``linkage`` the
    mechanism). The message names the marker that looks wrong and, when another order of the
    same colours passes, the ``marker_colors`` to use."""
    from vsensor_env.measurement.marker_geometry import geometry_problem

    px = np.asarray(points_px, dtype=float)
    lengths = {"crank_length_mm": crank_length_mm, "coupler_length_mm": coupler_length_mm,
               "linkage": linkage}  # fmt: skip
    problem = geometry_problem(px, **lengths)
    if problem is None:
        return
    from itertools import permutations

    spec = "red,green,blue" if marker_colors is None else marker_colors
    tokens = [t.strip() for t in spec.split(",")] if isinstance(spec, str) else list(spec)

    def fits_linkage(order: tuple[int, ...]) -> bool:
        return geometry_problem(px[:, list(order)], **lengths) is None

    fits = [order for order in permutations(range(3)) if order != (0, 1, 2) and fits_linkage(order)]
    if len(fits) == 1:
        colors = ",".join(str(tokens[i]) for i in fits[0])
        hint = f"the colours look swapped: the video fits --marker-colors {colors}"
    else:
        hint = (
            "check --marker-colors (P0,P1,P2 order); if the colours are right, the video shows "
            "another linkage than the sensor's: give the machine filmed (--machine, or "
            "--crank-length-mm) or a sensor made for it (now: crank "
            f"{crank_length_mm:.4g} mm, coupler {coupler_length_mm:.4g} mm)"
        )
    raise MarkerGeometryError(
        f"the tracked markers do not move like the linkage ({problem}); {hint}; no forces are "
        "reported (--no-geometry-check skips this test)"
    )


def _held_forces(forces: np.ndarray, start: int, fps: float) -> str:
    """What the output holds from frame ``start`` to the end, in words."""
    ok = np.isfinite(forces[start:]).all(axis=1)
    if not ok.any():
        return "forces there are NaN"
    if ok.all():
        return "the sensor still gives forces there, from the markers left or predicted"
    last = int(np.flatnonzero(ok)[-1])
    if ok[: last + 1].all():
        return (
            f"the sensor predicts forces through its first {last + 1} frames "
            f"({(last + 1) / fps:.2f} s, not measured), NaN after"
        )
    return f"the sensor gives forces on {int(ok.sum())} of them, NaN on the others"


def _lost_marker_messages(vis: np.ndarray, fps: float, forces: np.ndarray) -> list[str]:
    out = []
    n = vis.shape[0]
    for i, name in enumerate(MARKERS):
        seen = np.flatnonzero(vis[:, i])
        if seen.size == 0:
            out.append(f"marker {name} was never found (check the marker colours)")
            continue
        last = int(seen[-1])
        if last < n - 1:
            out.append(
                f"marker {name} lost for good from frame {last + 1} (t = {(last + 1) / fps:.2f} s)"
                f" to the end ({n - 1 - last} frames): {_held_forces(forces, last + 1, fps)}"
            )
        lost = int(n - seen.size)
        if lost and lost != n - 1 - last:
            out.append(f"marker {name} not tracked in {lost} of {n} frames in total")
    return out


def write_forces_csv(report: TrackReport, path: str | Path) -> Path:
    """``frame, time_s, F_xA_N..F_yB_N, [F_xA_std_N..F_yB_std_N,] visible_P0..P2,
    [confidence_P0..P2,] u0_px..v2_px, x1_mm..y2_mm`` (the std columns when the sensor reports
    one, the tracker's confidences when known, and ``u0_undist_px..v2_undist_px`` last when the
    centroids were undistorted)."""
    path = Path(path)
    und = report.undistorted_px
    std = report.forces_std
    conf = report.confidence
    with replace_on_success(path) as (tmp,), tmp.open("w", newline="") as fh:
        rows = csv.writer(fh)
        rows.writerow(
            forces_csv_header(std is not None, und is not None, conf is not None,
                              names=report.force_names)
        )  # fmt: skip
        for k in range(report.n_frames):
            rows.writerow(
                forces_csv_row(
                    k,
                    report.time_s[k],
                    report.forces[k],
                    None if std is None else std[k],
                    report.visible[k],
                    report.points_px[k],
                    report.points_mm[k],
                    None if und is None else und[k],
                    confidence=None if conf is None else conf[k],
                )  # fmt: skip
            )
    return path


def forces_csv_header(
    has_std: bool,
    undistorted: bool,
    confidence: bool = False,
    *,
    names: Sequence[str] = FourBarMechanism.reaction_names,
) -> list[str]:
    """The columns of :func:`write_forces_csv` (also those of a live stream's CSV); ``names``
    the linkage's reactions."""
    columns = force_columns(names)
    return (
        ["frame", "time_s", *columns]
        + ([f"{name}_std_N" for name in names] if has_std else [])  # F_N: F_N_std_N
        + [f"visible_{m}" for m in MARKERS]
        + ([f"confidence_{m}" for m in MARKERS] if confidence else [])
        + [*PX_COLUMNS, *MM_COLUMNS]
        + (list(UNDIST_PX_COLUMNS) if undistorted else [])
    )


def forces_csv_row(
    frame: int,
    time_s: float,
    forces: np.ndarray,
    std: np.ndarray | None,
    visible: np.ndarray,
    points_px: np.ndarray,
    points_mm: np.ndarray,
    undistorted_px: np.ndarray | None = None,
    *,
    confidence: np.ndarray | None = None,
) -> list:
    """One row of :func:`forces_csv_header`'s columns, formatted as ``vsensor track`` writes
    them (forces to 1 uN, pixels and mm to 4 decimals, confidences to 3, "nan" where there is
    none)."""
    return (
        [int(frame), f"{time_s:.6f}"]
        + [_fmt(v) for v in forces]
        + ([] if std is None else [_fmt(v) for v in std])
        + [int(v) for v in visible]
        + ([] if confidence is None else [f"{v:.3f}" for v in confidence])
        + [_fmt(v, 4) for v in np.ravel(points_px)]
        + [_fmt(v, 4) for v in points_mm]
        + ([] if undistorted_px is None else [_fmt(v, 4) for v in np.ravel(undistorted_px)])
    )


def _fmt(value: float, digits: int = 6) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else "nan"


def read_csv_columns(path: str | Path) -> dict[str, np.ndarray]:
    """A numeric CSV as ``{column: float array}`` ("nan" cells are NaN)."""
    with Path(path).open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{str(path)!r} is empty")
    header, body = rows[0], rows[1:]
    data = np.array([[float(v) for v in r] for r in body], dtype=float).reshape(-1, len(header))
    return {name: data[:, j] for j, name in enumerate(header)}


def plot_forces(report: TrackReport, path: str | Path, *, truth_csv: str | Path | None = None):
    """PNG of the estimated reactions over time, with their ±2-sigma band when the
    sensor reports a std (and the truth, if given)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = read_csv_columns(truth_csv) if truth_csv is not None else None
    fig = forces_figure(report, truth)
    try:
        with replace_on_success(path) as (tmp,):  # whole or not at all
            fig.savefig(tmp, dpi=100, format=Path(path).suffix[1:] or "png")
    finally:
        plt.close(fig)
    return Path(path)


#: Width of the track plot [inch per second of video], between 9 and 30 inches: a 20 s
#: video crammed into 9 inches hid its ±2σ band.
PLOT_INCH_PER_S = 1.2


def forces_figure(report: TrackReport, truth: Mapping[str, np.ndarray] | None = None):
    """The figure of :func:`plot_forces`: one axis per force; 'marker lost' ticks sit at the
    foot of each axis (axes coordinates), so they never stretch its force range."""
    import matplotlib.pyplot as plt

    duration = float(report.time_s[-1] - report.time_s[0]) if report.n_frames > 1 else 1.0
    width = min(30.0, max(9.0, PLOT_INCH_PER_S * duration))
    columns = force_columns(report.force_names)
    fig, axes = plt.subplots(len(columns), 1, figsize=(width, 2 * len(columns)), sharex=True)
    lost = ~report.visible.all(axis=1)
    for j, (ax, col) in enumerate(zip(axes, columns)):
        if truth is not None:
            ax.plot(truth["time_s"], truth[col], color="0.6", lw=2, label="truth")
        if report.forces_std is not None:
            two = 2.0 * report.forces_std[:, j]
            ax.fill_between(report.time_s, report.forces[:, j] - two,
                            report.forces[:, j] + two, color="C1", alpha=0.35, lw=0,
                            label="±2σ")  # fmt: skip
        ax.plot(report.time_s, report.forces[:, j], color="C0", lw=0.8, label=report.sensor)
        if lost.any():
            ax.plot(report.time_s[lost], np.full(lost.sum(), 0.02), "r|", ms=6,
                    transform=ax.get_xaxis_transform(), label="marker lost")  # fmt: skip
        ax.set_ylabel(col.replace("_N", " [N]"))
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    axes[-1].set_xlim(report.time_s[0], report.time_s[-1])
    fig.suptitle(f"{report.video.name}: ground reactions from video ({report.sensor})")
    fig.tight_layout()
    return fig
