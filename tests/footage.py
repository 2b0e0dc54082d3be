"""Real-footage test videos made by simple means: a rendered mp4 re-encoded with a cluttered
scene behind the linkage, a colour cast, noise, marker-coloured distractors (cv2 drawing and
numpy, through the real mp4v encoder and decoder)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

#: The renderer's flat background (RGB grey), which the clutter replaces.
RENDER_BACKGROUND = 36


def clutter(height: int, width: int, seed: int = 0, *, shapes: int = 60) -> np.ndarray:
    """A busy BGR scene: a light gradient and random rectangles, discs and lines of every hue
    (dull and bright), like a workshop wall behind a machine."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    base = (60 + 80 * xx / width + 40 * yy / height).astype(np.uint8)
    scene = np.dstack([base, (base * 0.9).astype(np.uint8), (base * 0.8).astype(np.uint8)])
    for _ in range(shapes):
        color = tuple(int(v) for v in rng.integers(0, 256, 3))
        p = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        size = int(rng.integers(width // 60, width // 8))
        kind = rng.integers(3)
        if kind == 0:
            q = (p[0] + size, p[1] + int(rng.integers(size // 3, size)))
            cv2.rectangle(scene, p, q, color, -1)
        elif kind == 1:
            cv2.circle(scene, p, size // 2, color, -1, cv2.LINE_AA)
        else:
            q = (p[0] + int(rng.integers(-size, size)), p[1] + int(rng.integers(-size, size)))
            cv2.line(scene, p, q, color, max(2, size // 10), cv2.LINE_AA)
    return scene


def behind(frame_bgr: np.ndarray, scene_bgr: np.ndarray) -> np.ndarray:
    """The render with ``scene`` in place of its flat background (its exact grey pixels)."""
    flat = (frame_bgr == RENDER_BACKGROUND).all(axis=2)
    out = frame_bgr.copy()
    out[flat] = scene_bgr[flat]
    return out


def cast(frame_bgr: np.ndarray, red_gain: float, blue_gain: float) -> np.ndarray:
    """A white-balance cast: the red and blue channels scaled (BGR order)."""
    gains = np.array([blue_gain, 1.0, red_gain])
    return np.clip(frame_bgr * gains, 0, 255).astype(np.uint8)


def noisy(frame_bgr: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    return np.clip(frame_bgr + rng.normal(0.0, sigma, frame_bgr.shape), 0, 255).astype(np.uint8)


def reencode(
    video: str | Path, out: str | Path, change: Callable[[int, np.ndarray], np.ndarray]
) -> Path:
    """Decode ``video``, apply ``change(k, frame_bgr)`` to each frame, encode to ``out``
    (mp4v), keeping its frame rate; the truth and meta files are copied beside ``out``."""
    import shutil

    from vsensor_env.apps.video import truth_paths

    cap = cv2.VideoCapture(str(video))
    fps = cap.get(cv2.CAP_PROP_FPS)
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    k = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        writer.write(change(k, frame))
        k += 1
    cap.release()
    writer.release()
    for src, dst in zip(truth_paths(video), truth_paths(out)):
        shutil.copy(src, dst)
    return Path(out)


def confident_wrong_frames(report, forces: np.ndarray, *, warm_up: int = 30) -> int:
    """Frames of a ``track_video`` report after ``warm_up`` whose error exceeds 5 % of the true
    ``forces``' peak-to-peak outside the reported 2 sigma (issue 21's confident wrong force)."""
    valid = np.isfinite(report.forces).all(axis=1)
    valid[:warm_up] = False
    err = np.abs(report.forces - forces)
    wrong = (err > 0.05 * np.ptp(forces[warm_up:], axis=0)) & ~(err <= 2.0 * report.forces_std)
    return int(wrong[valid].any(axis=1).sum())
