"""Where live frames come from: a camera, a stream URL, a folder of images or a video file.

:func:`open_source` reads what a user types (``0``, ``rtsp://...``, ``http://.../stream.mjpg``,
``frames/``, ``'frames/*.png'``, ``clip.mp4``) and returns a :class:`FrameSource`. Every source
gives BGR ``uint8`` frames (what OpenCV decodes; the tracker reads them as they are) with

* ``time_s``: the frame's time [s] from the source: ``k / frame_rate`` for a file or a folder (as
  ``vsensor track`` has it), the stream's presentation time where OpenCV reports one
  (``CAP_PROP_POS_MSEC``, RTSP), else the arrival time since the first frame (cameras,
  HTTP/MJPEG);
* ``arrival``: the ``time.perf_counter()`` when the frame arrived (a paced file: when it was
  due), the start of its latency.

Cameras and streams are **live**: frames come whether they are read or not. A file or a folder
is read as fast as it is processed, or, with ``realtime=True``, paced at its frame rate so that
it behaves like a camera (frames fall due whether or not processing keeps up).

:class:`FrameGrabber` reads a source on its own thread into a bounded queue. When processing
falls behind a live source, the oldest queued frame is dropped on purpose (latest frames win,
memory stays bounded) and counted; the frame's number in the source (``seq``) keeps the gap, so
the sensor is told about every lost frame. A paced file or folder whose reading falls behind
real time skips the frames that are overdue, as a camera's driver would. ``lossless=True``
makes the grabber wait instead (a file, a folder or a TCP stream then slows down to the
processing, nothing is dropped).
"""

from __future__ import annotations

import contextlib
import glob
import math
import os
import re
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "IMAGE_SUFFIXES",
    "CaptureSource",
    "FrameGrabber",
    "FrameSource",
    "GrabbedFrame",
    "ImageFolderSource",
    "VideoFileSource",
    "open_source",
]

#: Image files a folder source reads (what cv2.imread decodes).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
_URL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*://")


@dataclass
class GrabbedFrame:
    """One frame as the grabber hands it on."""

    image: np.ndarray  # (H, W, 3) uint8 BGR
    time_s: float  # from the source (module docstring)
    seq: int  # its number in the source, 0 for the first: gaps are dropped or lost frames
    arrival: float  # time.perf_counter() when it arrived
    decode_cpu_s: float = 0.0  # CPU time the reading thread spent on it (decoding)


class FrameSource:
    """A source of frames (module docstring): :meth:`read` until it returns None."""

    #: what it is, for messages (URLs with their password masked)
    name: str = "source"
    #: frame rate [Hz] the source states (None: it does not say)
    frame_rate: float | None = None
    #: frames come whether they are read or not (cameras, streams, paced files)
    live: bool = False
    #: what ``time_s`` is: "frame" (k / frame_rate), "source" (the stream's own clock: its gaps are
    #: lost frames) or "arrival" (when the frame came)
    timestamps: str = "frame"
    #: CPU time the last read spent on frames it skipped (a paced file behind real time)
    skip_cpu_s: float = 0.0

    def read(self, out: np.ndarray | None = None) -> tuple[np.ndarray, float, float, int] | None:
        """``(image, time_s, arrival, seq)`` of the next frame (into ``out`` when its shape
        fits; ``seq`` its number in the source, gaps are frames it skipped), or None at the
        end."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the device or file."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _mask(url: str) -> str:
    """The URL with any password replaced by ``***`` (safe to print)."""
    return re.sub(r"(://[^:/@]+):[^@/]*@", r"\1:***@", url)


class _Pacer:
    """Holds frame k back until ``start + k / frame_rate`` (real-time playback), and says when the
    reader is so late that the next frame is due already (then a camera would have lost this
    one: the source skips it)."""

    def __init__(self, frame_rate: float) -> None:
        self.frame_rate = frame_rate
        self.start: float | None = None

    def late(self, k: int) -> bool:
        return (
            self.start is not None and time.perf_counter() > self.start + (k + 1) / self.frame_rate
        )

    def due(self, k: int) -> float:
        now = time.perf_counter()
        if self.start is None:
            self.start = now - k / self.frame_rate
        due = self.start + k / self.frame_rate
        if due > now:
            time.sleep(due - now)
        return due


#: FFMPEG options for live streams: no probing of seconds of stream before the first frame
#: (its defaults read up to 5 MB first, then hand those frames over in one burst). Not
#: ``fflags;nobuffer``: with it FFMPEG loses the first frame of an MJPEG stream. A user's own
#: OPENCV_FFMPEG_CAPTURE_OPTIONS wins.
LOW_LATENCY_FFMPEG = "probesize;32768|analyzeduration;0|flags;low_delay"


@contextlib.contextmanager
def _low_latency_ffmpeg():
    key = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
    if key in os.environ:
        yield
        return
    os.environ[key] = LOW_LATENCY_FFMPEG
    try:
        yield
    finally:
        del os.environ[key]


class CaptureSource(FrameSource):
    """A camera (device index) or a stream URL (RTSP, HTTP/MJPEG, ...) through OpenCV's
    ``VideoCapture`` (FFMPEG for URLs). Live: read it on a :class:`FrameGrabber`."""

    live = True

    def __init__(self, spec: int | str, *, frame_rate: float | None = None) -> None:
        import cv2

        self.spec = spec
        if isinstance(spec, int):
            self.name = f"camera {spec}"
            self._cap = cv2.VideoCapture(spec)
        else:
            self.name = _mask(spec)
            with _low_latency_ffmpeg():
                self._cap = cv2.VideoCapture(spec, cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            what = (
                "no such camera (or it is busy)"
                if isinstance(spec, int)
                else "the stream cannot be opened (server down, wrong path, or a format FFMPEG "
                "does not read)"
            )
            raise ValueError(f"{self.name}: {what}")
        stated = self._cap.get(cv2.CAP_PROP_FPS)
        # FFMPEG reports 25 fps for streams that state nothing (MJPEG over HTTP): not a fact.
        trusted = isinstance(spec, int) or str(spec).lower().startswith(("rtsp", "rtmp"))
        self.frame_rate = frame_rate or (float(stated) if trusted and 0 < stated < 1e4 else None)
        self._stamps = str(spec).lower().startswith("rtsp")
        self.timestamps = "source" if self._stamps else "arrival"
        self._t0: float | None = None
        self._k = 0

    def read(self, out: np.ndarray | None = None):
        import cv2

        ok, image = self._cap.read(out)
        arrival = time.perf_counter()
        if not ok or image is None:
            return None
        stamp = self._cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0 if self._stamps else math.nan
        if not (math.isfinite(stamp) and stamp > 0):
            self._stamps = False  # the stream has none: arrival times from now on
            self.timestamps = "arrival"
            if self._t0 is None:
                self._t0 = arrival
            stamp = arrival - self._t0
        self._k += 1
        return image, stamp, arrival, self._k - 1

    def close(self) -> None:
        self._cap.release()


class VideoFileSource(FrameSource):
    """A video file, frame k at ``k / frame_rate``; ``realtime=True`` plays it at that rate."""

    def __init__(
        self, path: str | Path, *, frame_rate: float | None = None, realtime: bool = False
    ):
        import cv2

        from vsensor_env.apps.video import open_video

        self.name = str(path)
        self._cap = open_video(path)
        stated = self._cap.get(cv2.CAP_PROP_FPS)
        self.frame_rate = frame_rate or (
            float(stated) if math.isfinite(stated) and stated > 0 else None
        )
        self.live = bool(realtime)
        if realtime and not self.frame_rate:
            raise ValueError(
                f"{self.name!r} does not state its frame rate; give frame_rate (--frame-rate)"
            )
        self._pacer = _Pacer(self.frame_rate) if realtime else None
        self._k = 0

    def read(self, out: np.ndarray | None = None):
        cpu = time.thread_time()
        try:
            while self._pacer is not None and self._pacer.late(self._k):
                if not self._cap.grab():  # behind real time: this frame is lost, as a
                    return None  # camera's would be (grab: no colour conversion)
                self._k += 1
            self.skip_cpu_s = time.thread_time() - cpu  # not the returned frame's cost
            arrival = self._pacer.due(self._k) if self._pacer is not None else time.perf_counter()
            ok, image = self._cap.read(out)
        except Exception:  # a damaged file may raise (cv2.error) instead of returning False
            return None
        if not ok or image is None:
            return None
        self._k += 1
        k = self._k - 1
        return image, k / self.frame_rate if self.frame_rate else float(k), arrival, k

    def close(self) -> None:
        self._cap.release()


def _natural_key(path: Path) -> list:
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", path.name)]


class ImageFolderSource(FrameSource):
    """Image files in name order (``frame2`` before ``frame10``): a folder, or a glob pattern
    (``'frames/*.png'``). Frame k at ``k / frame_rate``; ``realtime=True`` paces them."""

    def __init__(
        self, spec: str | Path, *, frame_rate: float | None = None, realtime: bool = False
    ):
        spec = str(spec)
        if Path(spec).is_dir():
            files = [p for p in Path(spec).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
        else:
            files = [Path(p) for p in glob.glob(spec) if Path(p).is_file()]
        if not files:
            raise FileNotFoundError(
                f"{spec!r} holds no image ({', '.join(IMAGE_SUFFIXES)})"
                if Path(spec).is_dir()
                else f"no image file matches {spec!r}"
            )
        self.name = spec
        self.files = sorted(files, key=_natural_key)
        self.frame_rate = frame_rate
        self.live = bool(realtime)
        if realtime and not frame_rate:
            raise ValueError(f"{spec!r}: images have no frame rate; give frame_rate (--frame-rate)")
        self._pacer = _Pacer(frame_rate) if realtime else None
        self._k = 0

    def read(self, out: np.ndarray | None = None):
        import cv2

        while self._pacer is not None and self._pacer.late(self._k):
            self._k += 1  # behind real time: this frame is lost, as a camera's would be
        if self._k >= len(self.files):
            return None
        arrival = self._pacer.due(self._k) if self._pacer is not None else time.perf_counter()
        path = self.files[self._k]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"{str(path)!r} is not an image OpenCV can read")
        self._k += 1
        k = self._k - 1
        return image, k / self.frame_rate if self.frame_rate else float(k), arrival, k


def open_source(
    spec: str | int, *, frame_rate: float | None = None, realtime: bool = False
) -> FrameSource:
    """The source ``spec`` names (module docstring): an int or digits (camera index), a URL,
    a folder or glob pattern of images, or a video file."""
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
        return CaptureSource(int(spec), frame_rate=frame_rate)
    spec = str(spec)
    if _URL.match(spec):
        if spec.lower().startswith("file://"):
            spec = spec[len("file://") :]
        else:
            return CaptureSource(spec, frame_rate=frame_rate)
    path = Path(spec)
    if path.is_dir() or any(ch in spec for ch in "*?["):
        return ImageFolderSource(spec, frame_rate=frame_rate, realtime=realtime)
    if path.suffix.lower() in IMAGE_SUFFIXES and path.is_file():
        return ImageFolderSource(spec, frame_rate=frame_rate, realtime=realtime)
    if not path.exists():
        raise FileNotFoundError(
            f"source {spec!r} is neither a camera index (0, 1, ...), a URL (rtsp://, "
            "http://), a folder or pattern of images, nor an existing video file"
        )
    return VideoFileSource(path, frame_rate=frame_rate, realtime=realtime)


class FrameGrabber:
    """Reads a source on its own thread into a queue of at most ``max_queue`` frames.

    Live sources: when the queue is full the oldest frame is dropped (:attr:`dropped` counts
    them). ``lossless=True``: the grabber waits for room instead. :meth:`get` hands frames on
    in order; errors of the reading thread are raised there.
    """

    def __init__(self, source: FrameSource, *, max_queue: int = 2, lossless: bool = False):
        if int(max_queue) != max_queue or max_queue < 1:
            raise ValueError(f"max_queue={max_queue!r} must be an integer >= 1 frames")
        self.source = source
        self.max_queue = int(max_queue)
        self.lossless = bool(lossless)
        self.dropped = 0
        self.read_count = 0
        self._queue: deque[GrabbedFrame] = deque()
        self._spare: list[np.ndarray] = []  # buffers handed back, decoded into again
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._done = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="vsensor-grabber", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                with self._cond:
                    buf = self._spare.pop() if self._spare else None
                cpu = time.thread_time()
                got = self.source.read(buf)
                # sleeps (pacing) and waits do not count, nor frames the source skipped
                cpu = time.thread_time() - cpu - self.source.skip_cpu_s
                if got is None:
                    break
                image, t, arrival, seq = got
                frame = GrabbedFrame(image, float(t), int(seq), arrival, cpu)
                self.read_count += 1
                with self._cond:
                    while self.lossless and len(self._queue) >= self.max_queue:
                        if self._stop.is_set():
                            return
                        self._cond.wait(0.1)
                    if len(self._queue) >= self.max_queue:
                        old = self._queue.popleft()
                        self.dropped += 1
                        self._spare.append(old.image)
                    self._queue.append(frame)
                    self._cond.notify_all()
        except BaseException as exc:  # handed to the consumer by get()
            self._error = exc
        finally:
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def get(self, timeout: float | None = None) -> GrabbedFrame | None:
        """The next frame; None at the end of the source (or after :meth:`stop`), or when
        ``timeout`` [s] passes without one (then :attr:`finished` is still False)."""
        deadline = None if timeout is None else time.perf_counter() + timeout
        with self._cond:
            while not self._queue:
                if self._error is not None:
                    raise self._error
                if self._done or self._stop.is_set():
                    return None
                left = None if deadline is None else deadline - time.perf_counter()
                if left is not None and left <= 0:
                    return None
                self._cond.wait(0.1 if left is None else min(left, 0.1))
            frame = self._queue.popleft()
            self._cond.notify_all()
            return frame

    def recycle(self, image: np.ndarray) -> None:
        """Hand a frame's buffer back once it is processed (saves a large allocation)."""
        with self._cond:
            if len(self._spare) < self.max_queue + 1:
                self._spare.append(image)

    @property
    def finished(self) -> bool:
        with self._cond:
            return self._done and not self._queue

    def stop(self) -> None:
        """Stop reading; :meth:`get` returns None from now on."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()

    def close(self) -> None:
        """Stop the thread and release the source."""
        self.stop()
        self._thread.join(timeout=5.0)
        self.source.close()
