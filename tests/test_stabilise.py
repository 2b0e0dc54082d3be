"""A vibrating camera's rotation taken out of the tracked markers about P0, with the rocker
pivot B's circle: on a real mp4, and never on a still camera's points."""

from __future__ import annotations

import numpy as np

from vsensor_env.apps.video import FORCE_COLUMNS, read_csv_columns, render_video, track_video
from vsensor_env.measurement.stabilise import camera_rotation, remove_camera_rotation
from vsensor_env.physics.dynamics import kinematics
from vsensor_env.physics.mechanism import FourBarMechanism

VIBRATION = "vibration_px=2,vibration_deg=0.2"


def _linkage_px(turn: np.ndarray, noise_px: float, seed: int = 0) -> np.ndarray:
    """(n, 3, 2) image points of the default linkage (y down, 2 px/mm) with centroid noise."""
    kin = kinematics(FourBarMechanism(), turn)
    pts = np.stack([np.zeros_like(kin.p1), kin.p1, kin.p2], axis=1) * 2000.0
    pts[..., 1] *= -1.0
    pts += [500.0, 300.0]
    return pts + np.random.default_rng(seed).normal(0.0, noise_px, pts.shape)


def test_still_camera_points_are_returned_unchanged():
    px = _linkage_px(np.linspace(0.0, 12.0, 400), noise_px=0.05)
    out, rotation = remove_camera_rotation(px)
    assert out is px and rotation is None


def test_rotation_about_the_image_centre_is_found_and_removed():
    n = 400
    px = _linkage_px(np.linspace(0.0, 12.0, n) + 0.3 * np.sin(np.arange(n) / 17.0), 0.05)
    t = np.arange(n) / 60.0
    rot = np.radians(0.2) * np.sin(2 * np.pi * 7.3 * t)
    shake = 2.0 * np.column_stack([np.sin(2 * np.pi * 9.1 * t), np.cos(2 * np.pi * 6.7 * t)])
    c, s = np.cos(rot)[:, None], np.sin(rot)[:, None]
    rel = px - [560.0, 300.0]
    shaken = np.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]], -1)
    shaken += [560.0, 300.0] + shake[:, None]
    assert np.corrcoef(camera_rotation(shaken), rot)[0, 1] > 0.99
    out, removed = remove_camera_rotation(shaken)
    assert removed is not None
    for j in (1, 2):  # the linkage as a still camera sees it, relative to P0
        err = (out[:, j] - out[:, 0]) - (px[:, j] - px[:, 0])
        assert np.sqrt(np.mean(err**2)) < 0.3  # 0.2 deg is ~0.9 px at P2


def test_vibrating_camera_video_is_tracked_as_well_as_a_still_one(tmp_path):
    rep = render_video(tmp_path / "vib.mp4", 3.0, width=1120, height=600, seed=3,
                       imaging=VIBRATION)  # fmt: skip
    truth = read_csv_columns(rep.truth_csv)
    ref = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)

    def worst(report) -> float:
        err = report.forces[60:] - ref[60:]
        return float((np.sqrt(np.mean(err**2, axis=0)) / np.ptp(ref, axis=0)).max())

    shaken = track_video(rep.video, "kalman", stabilise=False)
    steady = track_video(rep.video, "kalman")
    assert steady.camera_rotation_rad is not None and shaken.camera_rotation_rad is None
    assert worst(steady) < 0.0035 and worst(steady) < 0.6 * worst(shaken)
