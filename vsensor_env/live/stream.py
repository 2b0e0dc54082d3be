"""The streaming API: forces frame by frame from a live source (:class:`LiveSensor`).

::

    from vsensor_env.live import LiveSensor

    with LiveSensor("rtsp://cam.local/stream", sensor="kalman", frame_rate=60) as live:
        for frame in live:                       # one LiveFrame per processed frame
            frame.time_s, frame.forces, frame.forces_std, frame.dropped
            frame.points_px, frame.visible, frame.confidence, frame.calibration.state

It is ``vsensor track``'s data path, frame by frame: the same decode (OpenCV), the same tracker
(:func:`~vsensor_env.apps.video.camera_tracker`: the machine's colour discs or ArUco fiducials,
a marker model, the camera's exposure; its per-marker confidence into the sensor), the same lens
undistortion, px -> mm calibration (:func:`~vsensor_env.apps.video.calibrate_scale`), fixed-pivot
hold (a hidden P0 is held at the mean of its measured positions so far:
:func:`~vsensor_env.measurement.chain.held_points_mm`, frame by frame), marker geometry check and
sensor (:func:`~vsensor_env.apps.video.video_sensor`), run through the
sensor's streaming path (``update``), which gives ``predict``'s numbers. On a file read with
no frame dropped the forces are those of ``vsensor track`` (to the last digit it writes).
Two of track's steps fit the whole recording; a stream does them causally: a rolling shutter's
readout (:class:`~vsensor_env.measurement.rolling_shutter.FrameTimeResampler`) and a shaking
camera's rotation (:class:`~vsensor_env.measurement.stabilise.RotationStabiliser`, fitted on the
first :data:`STABILISER_FRAMES` frames), so there the forces are close to track's, not equal.
Each marker's own tracking noise (a codec's unequal noise) weighs it in the sensor as in
``vsensor track``, by the same causal reading frame by frame
(:class:`~vsensor_env.measurement.marker_noise.MarkerNoiseWeights`). An exposure stated
nowhere (or ``"fit"``) is fitted from the markers' smear as track fits it, on the frames held
for the calibration (:class:`~vsensor_env.vision.tracking.ExposureFit`, on the live tracker's
own frames), and told to the sensor and the tracker before the sensor's first frame (a
fiducial stream's fit frames, :data:`FIT_KEPT_FRAMES` at most, are tracked again told it).

**Calibration.** The px -> mm scale needs the first crank revolution (``calibration_revolutions``)
with P0 and P1 tracked. Until then frames are held (their points only; the ``preview`` callback
sees each one at once, with NaN forces); when the revolution completes, they are run through
the sensor and yielded in order, then every frame is yielded as it is processed. If no
revolution completes within ``calibration_timeout_s`` of source time (a stopped machine; the
frames' own times, so that a file calibrates on the same frames however slow the CPU), or the
source ends or is stopped first, the frames so far calibrate as ``vsensor track`` does on a short
video
(a message says so); with fewer than three usable frames the held frames are yielded with NaN
forces and calibration goes on.

**Dropped frames.** A frame's ``index`` is its number in the source (``seq``; from the source's
timestamps where it has them). When frames are missing before it (dropped by the grabber because
processing fell behind, or lost by the source), ``dropped`` says how many, and the sensor is given
one lost frame (NaN points) for each: its clock stays the source's, a gap is not a shorter step.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vsensor_env.live.sources import FrameGrabber, FrameSource, GrabbedFrame, open_source

__all__ = ["CALIBRATION_STATES", "Calibration", "LiveFrame", "LiveSensor"]

#: States of the px -> mm calibration.
CALIBRATION_STATES = ("calibrating", "calibrated", "failed")


@dataclass(frozen=True)
class Calibration:
    """The px -> mm calibration's state: ``calibrating`` (``revolutions`` seen so far),
    ``calibrated`` (``mm_per_px`` from ``frames`` frames over ``revolutions`` turns) or
    ``failed`` (too few frames with P0 and P1 when it had to calibrate)."""

    state: str
    mm_per_px: float = math.nan
    frames: int = 0
    revolutions: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "state": self.state,
            "mm_per_px": _num(self.mm_per_px),
            "frames": self.frames,
            "revolutions": round(self.revolutions, 4),
        }


@dataclass(frozen=True)
class LiveFrame:
    """One processed frame (module docstring). Arrays: P0, P1, P2 in rows; forces
    ``[F_xA, F_yA, F_xB, F_yB]`` [N], NaN where there is no estimate."""

    index: int  # the frame's number in the source
    time_s: float  # from the source
    points_px: np.ndarray  # (3, 2) tracked centroids [px], NaN where lost
    visible: np.ndarray  # (3,) bool
    #: (3,) tracking confidence per marker in [0, 1] where the tracker reports one, else None
    confidence: np.ndarray | None
    tracker: tuple[str, ...]  # per marker: how it was found ("roi", "search") or why it is lost
    #: (4,) [x1, y1, x2, y2] mm relative to P0 (held while hidden; NaN before calibration)
    points_mm: np.ndarray
    forces: np.ndarray  # (4,) N
    forces_std: np.ndarray | None  # (4,) 1-sigma N, for sensors that report one
    dropped: int  # frames missing right before this one (each given to the sensor as lost)
    dropped_total: int  # frames missing since the start
    calibration: Calibration
    latency_s: float  # from the frame's arrival to its forces (decode, track, sensor, waits)
    undistorted_px: np.ndarray | None = None  # (3, 2) behind a distorting lens
    image: np.ndarray | None = field(default=None, repr=False)  # BGR, the latest frame only
    #: it waited for the px -> mm calibration (its latency includes the wait)
    held: bool = False
    #: CPU time spent on it: decode (reading thread) + track + sensor (the latency it would
    #: have on a core of its own; latency_s also counts waits and other processes)
    cpu_s: float = math.nan

    @property
    def markers_lost(self) -> int:
        return int((~self.visible).sum())

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able record (NaN as null)."""
        out = {
            "frame": self.index,
            "time_s": round(self.time_s, 6),
            "forces_N": _nums(self.forces),
            "forces_std_N": None if self.forces_std is None else _nums(self.forces_std),
            "points_px": [_nums(p) for p in self.points_px],
            "visible": [bool(v) for v in self.visible],
            "confidence": None if self.confidence is None else _nums(self.confidence),
            "tracker": list(self.tracker),
            "points_mm": _nums(self.points_mm),
            "dropped": self.dropped,
            "dropped_total": self.dropped_total,
            "calibration": self.calibration.to_dict(),
            "latency_ms": round(1000.0 * self.latency_s, 3),
            "cpu_ms": round(1000.0 * self.cpu_s, 3),
            "held": self.held,
        }
        if self.undistorted_px is not None:
            out["undistorted_px"] = [_nums(p) for p in self.undistorted_px]
        return out


def _num(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _nums(a: Any) -> list[float | None]:
    return [_num(v) for v in np.asarray(a, dtype=float).ravel()]


def _warm_up(sensor: Any) -> None:
    """One-time costs (tables, caches) paid now rather than at the first frames."""
    from vsensor_env.physics.joints import joint_path

    # P1 and P2 [mm] at crank angle 0 on the sensor's own linkage (a four-bar or another).
    row = 1000.0 * np.array(joint_path(sensor.mechanism, 0.0)[:4])
    for _ in range(max(2, sensor.window)):
        sensor.update(row, return_std=sensor.supports_std)
    sensor.reset()


#: Frames of a fiducial stream kept while an unstated exposure is fitted, to be tracked again
#: told it, as track tracks them (the fit takes 5 to 10 frames of a running machine: 7 on the
#: imaging suite's aruco-motion-blur); past them (a slow start) the tracker is told from then
#: on. Colour discs are tracked alike whatever the exposure: none kept.
FIT_KEPT_FRAMES = 15

#: Frames a shaking camera's rotation is fitted on before it is taken out (2 s at 60 fps):
#: the calibration revolution alone is often under the 30 usable frames the fit needs.
STABILISER_FRAMES = 120


@dataclass
class _Tracked:
    """A tracked frame waiting for its forces."""

    grabbed: GrabbedFrame
    index: int
    px: np.ndarray
    undist: np.ndarray | None
    visible: np.ndarray
    confidence: np.ndarray | None
    tracker: tuple[str, ...]
    cpu_s: float = 0.0


class LiveSensor:
    """Forces from a live source, frame by frame (module docstring); iterate over it.

    Arguments:
        source: a :class:`~vsensor_env.live.sources.FrameSource` or what
            :func:`~vsensor_env.live.sources.open_source` reads: a camera index, a URL, a
            folder or pattern of images, a video file.
        sensor: a built-in sensor name, a sensor file or a pipeline; it must be causal.
        frame_rate: the source's frame rate [Hz]; default the machine's, else what the source
            states.
        realtime: play a file or folder at its frame rate (like a camera) instead of as fast
            as it is processed.
        lossless: never drop a frame (wait for processing); default: only for a file or folder
            read as fast as it is processed. A camera cannot wait: its driver drops instead.
        max_queue: frames queued between the reading thread and processing (latest win).
        machine, preprocess, crank_length_mm, marker_colors, calibration_revolutions,
        hue_tol_deg, min_chroma, check_geometry, exposure_s, fiducials, marker_model: as
            for :func:`~vsensor_env.apps.video.track_video` (the same tracker:
            :func:`~vsensor_env.apps.video.camera_tracker`); an exposure to fit is fitted on
            the calibration frames (module docstring; :attr:`exposure_s` gives it).
        readout_s: the rolling-shutter readout [s], as for ``track_video`` but a time only
            (``"fit"`` needs a recording); each marker is taken at the frame time causally
            (:class:`~vsensor_env.measurement.rolling_shutter.FrameTimeResampler`, its pivot
            fitted on the calibration frames) where ``track_video`` fits a spline over the run.
        stabilise: take a shaking camera's rotation out, as ``track_video`` does, with B's
            circle, the crank harmonics and the gain fitted on the first
            :data:`STABILISER_FRAMES` frames instead of the whole run (applied from there on).
        calibration_timeout_s: calibrate with what there is when no revolution completes in
            this time (module docstring).
        max_frames: stop after this many source frames (None: until the source ends).
        keep_image: give each yielded frame its image (the latest one only; a copy).
        preview: called as ``preview(image, frame)`` for every processed frame as soon as it
            is tracked, held calibration frames included (forces NaN), and again for those
            when they get their forces (``image`` None then): a dashboard's view.
    """

    def __init__(
        self,
        source: FrameSource | str | int,
        sensor: Any = "kalman",
        *,
        frame_rate: float | None = None,
        realtime: bool = False,
        lossless: bool | None = None,
        max_queue: int = 4,
        machine: Any = None,
        preprocess: str | None = None,
        crank_length_mm: float | None = None,
        marker_colors: str | Sequence[Any] | None = None,
        calibration_revolutions: float = 1.0,
        hue_tol_deg: float = 25.0,
        min_chroma: float = 40.0,
        check_geometry: bool = True,
        calibration_timeout_s: float = 10.0,
        max_frames: int | None = None,
        keep_image: bool = False,
        preview: Callable[[np.ndarray, LiveFrame], None] | None = None,
        exposure_s: float | str | None = None,
        fiducials: Any = None,
        marker_model: Any = None,
        readout_s: float | None = None,
        stabilise: bool = True,
    ) -> None:
        from pathlib import Path

        from vsensor_env.apps.video import (
            camera_exposure_s,
            camera_readout_s,
            camera_tracker,
            fits_exposure,
            machine_defaults,
            video_sensor,
        )
        from vsensor_env.vision.markers import parse_marker_colors

        if crank_length_mm is not None and not (
            math.isfinite(crank_length_mm) and crank_length_mm > 0
        ):
            raise ValueError(f"crank_length_mm={crank_length_mm!r} must be a positive length")
        if not (math.isfinite(calibration_revolutions) and calibration_revolutions > 0):
            raise ValueError(
                f"calibration_revolutions={calibration_revolutions!r} must be positive"
            )
        if not calibration_timeout_s > 0:
            raise ValueError(f"calibration_timeout_s={calibration_timeout_s!r} must be > 0 s")
        if max_frames is not None and max_frames < 1:
            raise ValueError(f"max_frames={max_frames!r} must be >= 1 or None")
        if frame_rate is not None and not (math.isfinite(frame_rate) and frame_rate > 0):
            raise ValueError(f"frame_rate={frame_rate!r} Hz must be positive")
        readout_s = camera_readout_s(readout_s, None)  # checked before the machine loads
        if readout_s == "fit":
            raise ValueError(
                "readout_s='fit' fits the rolling-shutter readout over a recording; a live "
                "stream takes it as a time (camera.readout_s, --readout-s SECONDS): vsensor "
                "track --readout-s fit on a clip of the machine prints it"
            )
        if not (math.isfinite(readout_s) and 0.0 <= readout_s <= 1.0):
            raise ValueError(f"readout_s={readout_s!r} s must lie in [0, 1]")
        fits_exposure(exposure_s, None)  # a bad value fails before the machine loads
        self.messages: list[str] = []
        machine, self.camera, marker_colors = machine_defaults(machine, marker_colors)
        if machine is not None and frame_rate is None:
            frame_rate = machine.frame_rate
        hues = parse_marker_colors(marker_colors)
        self.machine = machine
        # The sensor is loaded (and warmed up) before a live source opens: frames that pile up
        # during seconds of loading would arrive in one burst and be dropped. Only a source
        # whose frame rate is needed first is opened first.
        opened = None
        if frame_rate is None:
            opened = self._open(source, None, realtime)
            frame_rate = opened.frame_rate
            if frame_rate is None:
                opened.close()
                raise ValueError(
                    f"{opened.name} does not state its frame rate; give frame_rate (--frame-rate)"
                )
        self.frame_rate = float(frame_rate)
        name = opened.name if opened is not None else str(getattr(source, "name", source))
        # As vsensor track: an exposure asked to be fitted, or stated nowhere, is fitted on the
        # frames held for the calibration (:meth:`_end_exposure_fit`); until then none.
        self._fits_exposure = fits_exposure(exposure_s, machine)
        self._fit_asked = exposure_s == "fit"
        exposure_s = 0.0 if self._fits_exposure else camera_exposure_s(exposure_s, machine)
        #: The exposure [s] the tracker and the sensor model, stated or fitted (0: none).
        self.exposure_s = float(exposure_s)
        self._own_sensor = isinstance(sensor, str | Path)  # made here: told in place
        self.readout_s = float(camera_readout_s(readout_s, machine))
        try:
            self.sensor, self.sensor_name = video_sensor(
                sensor, frame_rate=self.frame_rate, machine=machine, preprocess=preprocess,
                source=name, messages=self.messages,
                exposure_s=exposure_s,
            )  # fmt: skip
            # Built before the source opens too: a bad marker model fails at once.
            self._make_tracker = lambda exposure: camera_tracker(
                hues, hue_tol_deg, min_chroma, self.sensor.mechanism, machine=machine,
                fiducials=fiducials, marker_model=marker_model, exposure_s=exposure,
                frame_rate=self.frame_rate,
            )  # fmt: skip
            self.tracker = self._make_tracker(exposure_s)
            if not self.sensor.causal:
                raise ValueError(
                    f"sensor {self.sensor.name!r} is offline (it needs the whole run); a live "
                    "source needs a causal sensor (record, then vsensor track --offline)"
                )
            _warm_up(self.sensor)
            self.source = opened or self._open(source, self.frame_rate, realtime)
        except BaseException:
            if opened is not None:
                opened.close()
            raise
        self.source.frame_rate = self.source.frame_rate or self.frame_rate
        self.crank_length_mm = (
            1000.0 * self.sensor.mechanism.crank_length
            if crank_length_mm is None
            else float(crank_length_mm)
        )
        self.marker_colors = marker_colors
        self.revolutions = float(calibration_revolutions)
        self.check_geometry = bool(check_geometry)
        self.stabilise = bool(stabilise)
        self.calibration_timeout_s = float(calibration_timeout_s)
        self.max_frames = max_frames
        self.keep_image = bool(keep_image)
        self.preview = preview
        self.lossless = (not self.source.live) if lossless is None else bool(lossless)
        self.max_queue = max_queue
        self.calibration = Calibration("calibrating")
        self.frames = 0  # frames yielded
        self.dropped = 0  # frames missing (dropped or lost by the source)
        self._stop = threading.Event()
        self._grabber: FrameGrabber | None = None
        self._iterating = False

    @staticmethod
    def _open(source: Any, frame_rate: float | None, realtime: bool) -> FrameSource:
        if isinstance(source, FrameSource):
            return source
        return open_source(source, frame_rate=frame_rate, realtime=realtime)

    # ------------------------------------------------------------------ control
    def stop(self) -> None:
        """Stop after the frame in hand (thread- and signal-safe); the iteration then yields
        what is held and ends."""
        self._stop.set()

    def close(self) -> None:
        self.stop()
        if self._grabber is not None:
            self._grabber.close()
        else:
            self.source.close()

    def __enter__(self) -> LiveSensor:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    @property
    def has_std(self) -> bool:
        return bool(self.sensor.supports_std)

    # ------------------------------------------------------------------ the loop
    def __iter__(self) -> Iterator[LiveFrame]:
        from vsensor_env.measurement.chain import NO_PIVOT

        if self._iterating:
            raise RuntimeError("a LiveSensor is iterated once")
        self._iterating = True
        self._grabber = FrameGrabber(self.source, max_queue=self.max_queue, lossless=self.lossless)
        self.sensor.reset()
        self._pivot = NO_PIVOT  # P0's measured positions so far (the chain's hold_pivot)
        self._resample = None  # the rolling shutter's causal resampling, once calibrated
        self._stabilise = None  # a shaking camera's rotation removal, once fitted
        self._shaken: list[np.ndarray] | None = None  # frames of a shaking camera, to fit it
        self._held: list[_Tracked] = []
        self._held_since: float | None = None
        self._exposure_fit = None  # the exposure fitted on the opening frames, where unstated
        self._kept: list[_Tracked] | None = None  # the fit's frames, to be tracked again
        if self._fits_exposure:
            from vsensor_env.vision.tracking import ExposureFit, FiducialTracker

            self._exposure_fit = ExposureFit(self.tracker)
            if isinstance(self.tracker, FiducialTracker):  # colour discs: tracked alike
                self._kept = []
        self._noise = None  # each marker's tracking noise, for sensors that take a confidence
        if "confidence" in self.sensor.accepts:
            from vsensor_env.measurement.marker_noise import MarkerNoiseWeights

            self._noise = MarkerNoiseWeights()
        self._last_index = self._last_slot = -1
        self._tracks: list[tuple[int, np.ndarray]] = []
        limit = None
        self._first_time: float | None = None
        try:
            while not self._stop.is_set():
                grabbed = self._grabber.get(timeout=0.1)
                if grabbed is None:
                    if self._grabber.finished or self._stop.is_set():
                        break
                    continue
                if self.max_frames is not None and grabbed.seq >= self.max_frames:
                    limit = self.max_frames  # the frames skipped before it count as dropped
                    break
                tracked = self._track(grabbed)
                kept = bool(self._kept)  # its image still needed (None: no frames kept)
                if self.calibration.state == "calibrated":
                    yield self._estimate(tracked, image=grabbed.image)
                else:
                    yield from self._hold(tracked)
                if not kept:  # a kept frame's buffer is left to the garbage collector
                    self._grabber.recycle(grabbed.image)
            if self._held:  # the source ended or was stopped during calibration
                yield from self._calibrate(final=True)
            if limit is not None:
                self.dropped += max(0, limit - 1 - self._last_index)
        finally:
            self._grabber.close()

    def _index(self, grabbed: GrabbedFrame) -> int:
        if self.source.timestamps != "source":
            slot = grabbed.seq
        else:  # a stream's own clock also shows the frames it lost on the way
            if self._first_time is None:
                self._first_time = grabbed.time_s
            slot = int(round((grabbed.time_s - self._first_time) * self.frame_rate))
        self._last_slot = slot = max(slot, self._last_slot + 1)
        return slot

    def _track(self, grabbed: GrabbedFrame) -> _Tracked:
        image = grabbed.image
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(
                f"{self.source.name}: frame {grabbed.seq} is not 8-bit colour "
                f"(shape {image.shape}, {image.dtype})"
            )
        cam = self.camera
        if cam is not None and (image.shape[1], image.shape[0]) != (cam.width, cam.height):
            raise ValueError(
                f"{self.source.name} gives {image.shape[1]} x {image.shape[0]} px frames but "
                f"the machine's camera is {cam.width} x {cam.height} px; the intrinsics are "
                "for that resolution"
            )
        tracked = self._tracked(grabbed, self._index(grabbed))
        if self._exposure_fit is not None:
            tracked = self._fit_exposure(tracked)
        return tracked

    def _tracked(self, grabbed: GrabbedFrame, index: int) -> _Tracked:
        """Frame ``index`` tracked by the tracker."""
        cpu = time.thread_time()
        cam = self.camera
        result = self._track_frame(grabbed.image, index)
        conf = getattr(result, "confidence", None)  # per-marker confidence, where reported
        undist = None
        if cam is not None and cam.lens is not None:
            undist = cam.undistort_px(result.centroids)
        self._remember(index, result.centroids)
        cpu = grabbed.decode_cpu_s + time.thread_time() - cpu
        return _Tracked(
            grabbed, index, result.centroids, undist, result.visible,
            None if conf is None else np.asarray(conf, dtype=float), tuple(result.method), cpu,
        )  # fmt: skip

    def _track_frame(self, image: np.ndarray, index: int) -> Any:
        """The tracker's result for frame ``index``, told of a gap: a colour tracker by the
        positions extrapolated over it (:meth:`_predict`), a fiducial tracker, which
        extrapolates each marker's pose itself, by the frame's index too."""
        from vsensor_env.vision.tracking import FiducialTracker

        if isinstance(self.tracker, FiducialTracker):
            return self.tracker.track(image, self._predict(index), frame_index=index)
        return self.tracker.track(image, self._predict(index))

    def _predict(self, index: int) -> np.ndarray | None:
        """Where the markers are expected after a gap: the tracker's own constant-velocity
        guess assumes consecutive frames, so after dropped frames it is told how far to
        extrapolate (None: no gap, the tracker's guess, as in vsensor track)."""
        last = self._tracks
        if len(last) < 2 or index == last[-1][0] + 1:
            return None
        (i0, p0), (i1, p1) = last
        return p1 + (p1 - p0) * ((index - i1) / (i1 - i0))

    def _remember(self, index: int, px: np.ndarray) -> None:
        self._tracks = [*self._tracks[-1:], (index, px)]

    def _frame(
        self, t: _Tracked, points_mm, forces, std, image=None, held=False, cpu=math.nan
    ) -> LiveFrame:
        gap = t.index - self._last_index - 1
        self._last_index = t.index
        self.dropped += gap
        self.frames += 1
        return LiveFrame(
            index=t.index,
            time_s=t.grabbed.time_s,
            points_px=t.px,
            visible=t.visible,
            confidence=t.confidence,
            tracker=t.tracker,
            points_mm=points_mm,
            forces=forces,
            forces_std=std,
            dropped=gap,
            dropped_total=self.dropped,
            calibration=self.calibration,
            latency_s=time.perf_counter() - t.grabbed.arrival,
            undistorted_px=t.undist,
            image=None if image is None or not self.keep_image else image.copy(),
            held=held,
            cpu_s=cpu,
        )

    def _estimate(self, t: _Tracked, image=None, held: bool = False) -> LiveFrame:
        """Forces for a tracked frame, after telling the sensor about the frames missing."""
        from vsensor_env.measurement.chain import held_points_mm

        cpu = time.thread_time()
        nan = np.full(4, np.nan)
        for _ in range(t.index - self._last_index - 1):
            self.sensor.update(nan, return_std=self.has_std)  # a lost frame
            if self._noise is not None:
                self._noise.weigh(np.full((3, 2), np.nan), np.zeros(3))
        px = t.px if t.undist is None else t.undist
        if self._stabilise is not None:  # a shaking camera's rotation, about P0
            px = self._stabilise(px)
        elif self._shaken is not None:  # frames to fit it on
            self._shaken.append(px)
            if len(self._shaken) >= STABILISER_FRAMES:
                self._fit_stabiliser()
        extra = self._confidence(t, px)
        if math.isfinite(self.calibration.mm_per_px):
            # P0 is a fixed pivot: a hidden P0 is held as vsensor track holds it.
            points, self._pivot = held_points_mm(px[None], self.calibration.mm_per_px,
                                                 self._pivot)  # fmt: skip
            points = points[0]
            if self._resample is not None:  # each marker from its row's time to the frame's
                from vsensor_env.measurement.rolling_shutter import marker_time_offsets

                rows = t.grabbed.image.shape[0]
                offsets = marker_time_offsets(t.px, self.readout_s, rows)
                points = self._resample(points, offsets, t.index)
            out = self.sensor.update(points, return_std=self.has_std, **extra)
        else:  # no estimate: NaN for each of the linkage's reactions (not always four)
            none = np.full(len(self.sensor.mechanism.reaction_names), np.nan)
            points, out = nan, ((none, none.copy()) if self.has_std else none)
        forces, std = (out[0], out[1]) if self.has_std else (out, None)
        cpu = t.cpu_s + time.thread_time() - cpu
        frame = self._frame(t, points, np.asarray(forces, float), std, image, held, cpu)
        if self.preview is not None:  # held frames too, once they have forces (no image)
            self.preview(image, frame)
        return frame

    def _confidence(self, t: _Tracked, px: np.ndarray) -> dict[str, Any]:
        """The sensor's per-frame ``confidence`` input (empty for a sensor that does not take
        it): the tracker's, each marker weighed with its own tracking noise read so far
        (:class:`~vsensor_env.measurement.marker_noise.MarkerNoiseWeights`, the code
        ``vsensor track`` runs over the recording), which widens its std."""
        if self._noise is None or t.confidence is None:
            return {}
        was = self._noise.first_frame
        weighted = self._noise.weigh(px, t.confidence)
        if was is None and self._noise.first_frame is not None:
            from vsensor_env.measurement.marker_noise import noise_message

            self.messages.append(
                f"{noise_message(self._noise.weighed_noise)} (from frame {t.index} on)"
            )
        return {"confidence": weighted}

    # ------------------------------------------------------------------ calibration
    def _held_px(self) -> np.ndarray:
        return np.array([t.px if t.undist is None else t.undist for t in self._held])

    def _hold(self, t: _Tracked) -> Iterator[LiveFrame]:
        from vsensor_env.measurement.chain import revolution_window

        now = time.perf_counter()
        if not self._held:  # in the source's time: a file calibrates the same on any CPU
            self._held_since = t.grabbed.time_s
        self._held.append(t)
        px = self._held_px()
        idx, turned = revolution_window(px[:, 0], px[:, 1], revolutions=self.revolutions)
        self.calibration = Calibration("calibrating", frames=int(idx.size), revolutions=turned)
        if self.preview is not None:
            nan = np.full(4, np.nan)
            none = np.full(len(self.sensor.mechanism.reaction_names), np.nan)
            std = none.copy() if self.has_std else None
            pending = LiveFrame(
                t.index, t.grabbed.time_s, t.px, t.visible, t.confidence, t.tracker, nan, none,
                std, 0, self.dropped, self.calibration, now - t.grabbed.arrival, t.undist,
                held=True,
            )  # fmt: skip
            self.preview(t.grabbed.image, pending)
        done = idx.size >= 3 and turned >= self.revolutions * (1.0 - 1e-9)
        if done or t.grabbed.time_s - self._held_since > self.calibration_timeout_s:
            yield from self._calibrate(final=not done)

    def _live_corrections(self, px: np.ndarray, mm_per_px: float) -> None:
        """Track's whole-run corrections as a stream does them, fitted on the calibration
        frames ``px`` (docs/your_machine.md, "Filming your machine"): the rolling shutter's
        causal resampling (P2's pivot fitted on them) and a shaking camera's rotation removal
        (:class:`~vsensor_env.measurement.stabilise.RotationStabiliser`, fitted on the first
        :data:`STABILISER_FRAMES` frames of a camera whose P0 shakes in these)."""
        from vsensor_env.measurement.chain import held_points_mm
        from vsensor_env.measurement.stabilise import MIN_PIVOT_SHAKE_PX, pivot_shake_px

        if self.readout_s > 0:
            from vsensor_env.measurement.rolling_shutter import FrameTimeResampler, path_centre

            points, _ = held_points_mm(px, mm_per_px)
            self._resample = FrameTimeResampler(self.frame_rate, path_centre(points))
        if self.stabilise and pivot_shake_px(px) >= MIN_PIVOT_SHAKE_PX:
            self._shaken = []  # the frames from the first on (the held ones are estimated next)

    def _fit_exposure(self, t: _Tracked) -> _Tracked:
        """Frame ``t``'s markers' smear into the exposure fit (not after a gap: its motion
        spans several frames), kept (a fiducial tracker's, up to :data:`FIT_KEPT_FRAMES`) to
        be tracked again told the exposure; ``t`` as it is to be held (tracked again where
        the fit ends with it)."""
        last = self._tracks[-2][0] if len(self._tracks) > 1 else t.index - 1
        done = self._exposure_fit.add(t.grabbed.image) if last == t.index - 1 else False
        if self._kept is not None:
            self._kept.append(t)
            if len(self._kept) > FIT_KEPT_FRAMES:  # a slow start: told from the fit on
                self._kept = None
        return self._end_exposure_fit(t) if done else t

    def _end_exposure_fit(self, current: _Tracked | None = None) -> _Tracked | None:
        """The exposure fitted on the frames so far (:class:`~vsensor_env.vision.tracking.
        ExposureFit`, as ``vsensor track`` fits it), told to the sensor (warmed up again) and
        the tracker before the sensor has seen a frame, and said as track says it. A fiducial
        tracker's kept frames (the fit's, from the first) are tracked again by a fresh
        tracker told it, as track tracks them, in the held frames and ``current``, returned."""
        from vsensor_env.apps.video import exposure_fit_message, told_exposure
        from vsensor_env.vision.tracking import FiducialTracker

        fit, self._exposure_fit = self._exposure_fit, None
        kept, self._kept = self._kept, None
        fraction, n = fit.result()
        exposure = fraction / self.frame_rate
        if exposure > 0:
            self.sensor = told_exposure(self.sensor, exposure, self.messages, own=self._own_sensor)
            _warm_up(self.sensor)
            if kept:  # the frames from the first, as track tracks them told the exposure
                self.tracker, self._tracks = self._make_tracker(exposure), []
                again = {id(k): self._tracked(k.grabbed, k.index) for k in kept}
                self._held = [again.get(id(h), h) for h in self._held]
                current = again.get(id(current), current)
            elif isinstance(self.tracker, FiducialTracker):  # aligns smeared patterns from now
                self.tracker.exposure_fraction = min(1.0, exposure * self.frame_rate)
            self.exposure_s = exposure
        message = exposure_fit_message(exposure, n, fit.frames, asked=self._fit_asked)
        if message:
            self.messages.append(message)
        return current

    def _fit_stabiliser(self) -> None:
        from vsensor_env.measurement.stabilise import RotationStabiliser

        frames, self._shaken = np.array(self._shaken), None
        self._stabilise = RotationStabiliser.fit(frames)
        if self._stabilise is not None:
            self.messages.append(
                f"the camera shakes: its rotation about P0 is taken out from frame "
                f"{len(frames)} on (fitted on the first {len(frames)} frames; vsensor track "
                "fits it over the whole recording)"
            )

    def _calibrate(self, *, final: bool) -> Iterator[LiveFrame]:
        from vsensor_env.apps.video import (
            calibrate_scale,
            check_marker_geometry,
            check_not_mirrored,
            p1_p2_length,
        )
        from vsensor_env.measurement.chain import held_points_mm

        if self._exposure_fit is not None:  # the sensor told it before its first frame
            self._end_exposure_fit()
        px = self._held_px()
        notes: list[str] = []
        mm, idx, turned = calibrate_scale(
            px, self.crank_length_mm, revolutions=self.revolutions, messages=notes
        )
        held, self._held = self._held, []
        if not math.isfinite(mm):
            self.calibration = Calibration("failed", frames=int(idx.size), revolutions=turned)
            self.messages += [f"{n} in the first {len(held)} frames; retrying" for n in notes]
        else:
            self.messages += notes
            if self.check_geometry:  # as vsensor track checks, on the calibration frames
                check_not_mirrored(held_points_mm(px, mm)[0], self.sensor.mechanism)
                check_marker_geometry(
                    px, crank_length_mm=self.crank_length_mm,
                    coupler_length_mm=1000.0 * p1_p2_length(self.sensor.mechanism),
                    marker_colors=self.marker_colors, linkage=self.sensor.mechanism,
                )  # fmt: skip
            self.calibration = Calibration("calibrated", mm, int(idx.size), turned)
            self._live_corrections(px, mm)
        for k, t in enumerate(held):
            # Only the frame in hand still owns its buffer (the others went back to the grabber).
            last = k == len(held) - 1 and not final
            yield self._estimate(t, image=t.grabbed.image if last else None, held=not last)
        if not math.isfinite(mm):
            self.calibration = Calibration("calibrating")
