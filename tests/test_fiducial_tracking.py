"""Printed ArUco fiducials at P0, P1, P2: rendered into a real mp4, found by id with OpenCV's
own aruco detector, the rest of the chain unchanged."""

from __future__ import annotations

import numpy as np
from footage import confident_wrong_frames

from vsensor_env.apps.video import (
    FORCE_COLUMNS,
    PX_COLUMNS,
    read_csv_columns,
    render_video,
    track_video,
)


def _aruco_clip(path, seconds: float, *, seed: int, exposure_s: float = 0.0):
    """An ArUco clip of ``seconds`` at 1120 x 600 px rendered into a real mp4 (blurred over
    ``exposure_s``): its render report and ground-truth columns."""
    imaging = {"imaging": f"exposure_s={exposure_s}"} if exposure_s else {}
    rep = render_video(path, seconds, width=1120, height=600, seed=seed, fiducials="aruco",
                       **imaging)  # fmt: skip
    return rep, read_csv_columns(rep.truth_csv)


def _true_px(truth) -> np.ndarray:
    """The markers' true image positions (frames, 3, 2) [px]."""
    return np.stack([truth[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)


def _frames(video, n: int) -> list:
    """The first ``n`` frames of ``video``, decoded (BGR)."""
    import cv2

    cap = cv2.VideoCapture(str(video))
    return [cap.read()[1] for _ in range(n)]


def test_aruco_markers_are_found_by_id_and_give_the_forces(tmp_path):
    rep, truth = _aruco_clip(tmp_path / "aruco.mp4", 1.5, seed=3)
    true_px = _true_px(truth)
    forces = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)
    report = track_video(rep.video, "kalman", fiducials="aruco")
    assert report.visible.all() and (report.confidence == 1.0).all()
    err = report.points_px - true_px
    assert np.sqrt(np.mean(err**2)) < 0.5 and np.abs(err).max() < 2.0  # px, sub-pixel corners
    # The printed pattern aligned to the frame (ECC): every pixel of the marker weighs in.
    assert np.sqrt(np.mean(err**2)) < 0.1 and np.abs(err).max() < 0.4
    nrmse = np.sqrt(np.mean((report.forces[30:] - forces[30:]) ** 2, axis=0)) / np.ptp(forces, 0)
    assert nrmse.max() < 0.01
    # Read as colour discs, the same video has no marker colours at all.
    assert not track_video(rep.video, "kalman", check_geometry=False).visible[:, 0].any()


def test_motion_blurred_aruco_markers_give_no_confident_wrong_point(tmp_path):
    # 1/120 s at 60 fps: the crank's marker smears over about 1.5 of its 6 cells, where the
    # detector decodes it on few frames; the pattern, smeared by the last frame's motion, is
    # aligned instead. A point is either right (the middle of the exposure) or lost.
    exposure = 1.0 / 120.0
    rep, truth = _aruco_clip(tmp_path / "blur.mp4", 1.5, seed=1, exposure_s=exposure)
    true_px = _true_px(truth)
    forces = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)
    report = track_video(rep.video, "kalman", fiducials="aruco", exposure_s=exposure)
    assert report.visible[:, 0].all() and report.visible[:, 2].all()
    # P1, rarely decoded, is taken from its square on the first frames and then kept.
    first = int(np.argmax(report.visible.all(axis=1)))
    assert first < 5 and report.visible[first:].all()
    # The middle of the exposure [t - 1/120 s, t]: a quarter of a frame before the instant.
    mid = true_px[1:] - 0.25 * (true_px[1:] - true_px[:-1])
    err = np.linalg.norm(report.points_px[1:] - mid, axis=-1)[report.visible[1:]]
    assert err.max() < 1.5  # px (the marker is 22 px across)
    assert (report.confidence[~report.visible] == 0).all()
    # No confident wrong force: an error above 5 % of peak-to-peak lies within 2 sigma.
    valid = np.isfinite(report.forces).all(axis=1)
    valid[:30] = False
    wrong = np.abs(report.forces - forces) > 0.05 * np.ptp(forces, axis=0)
    covered = np.abs(report.forces - forces) <= 2.0 * report.forces_std
    assert valid.sum() > 30 and not (wrong & ~covered)[valid].any()


def test_an_unstated_exposure_is_fitted_from_the_markers_smear(tmp_path):
    # A user filming a real machine often does not know the exposure. Not told it, kalman
    # takes the blurred markers (the middle of the exposure, half of it late) for the frame
    # time and gives confident wrong forces; the pattern smeared by the marker's own motion
    # over the right fraction of a frame fits best, so track fits the exposure and uses it.
    exposure = 1.0 / 120.0
    rep, truth = _aruco_clip(tmp_path / "blur.mp4", 1.25, seed=1, exposure_s=exposure)
    forces = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)
    report = track_video(rep.video, "kalman", fiducials="aruco")
    assert abs(report.exposure_s / exposure - 1.0) < 0.05
    assert any("motion-blurred and no exposure was stated" in m for m in report.messages)
    assert confident_wrong_frames(report, forces) == 0
    # Stated sharp (0), the same video gives what an unstated exposure gave before the fit.
    sharp = track_video(rep.video, "kalman", fiducials="aruco", exposure_s=0.0)
    assert sharp.exposure_s == 0.0 and confident_wrong_frames(sharp, forces) >= 3


def test_the_exposure_fit_finds_sharp_markers_sharp(tmp_path):
    import pytest

    from vsensor_env.vision.markers import FiducialMarkers
    from vsensor_env.vision.tracking import FiducialTracker, fit_exposure_fraction

    rep, _ = _aruco_clip(tmp_path / "sharp.mp4", 0.5, seed=1)
    frames = _frames(rep.video, 30)
    fraction, n = fit_exposure_fraction(FiducialTracker(FiducialMarkers(), bgr=True), frames)
    assert fraction == 0.0 and n >= 8
    with pytest.raises(ValueError, match="a tracker told no exposure"):
        fit_exposure_fraction(FiducialTracker(FiducialMarkers(), exposure_fraction=0.5), frames)


def test_a_fast_smeared_crank_marker_is_found_on_its_circle_from_the_first_frame(tmp_path):
    # Seed 1 starts at 15 rad/s: at 1/120 s the crank's marker smears over about 2 of its 6
    # cells, smoothly (the renderer draws a fiducial at instants 0.5 px apart), and OpenCV's
    # detector finds no square of it to start from. Told the crank length in marker sides,
    # the tracker finds it on its circle about P0, with the smeared pattern.
    from vsensor_env.vision.markers import FiducialMarkers
    from vsensor_env.vision.tracking import FiducialTracker

    exposure = 1.0 / 120.0
    rep, truth = _aruco_clip(tmp_path / "fast.mp4", 0.5, seed=1, exposure_s=exposure)
    true_px = _true_px(truth)
    assert truth["crank_speed_rad_s"][0] > 14.5
    frames = _frames(rep.video, 5)
    # The detector alone: P0 and P2, not P1.
    alone = FiducialTracker(FiducialMarkers(), bgr=True, exposure_fraction=0.5)
    assert not any(alone.track(f).visible[1] for f in frames)
    report = track_video(rep.video, "kalman", fiducials="aruco", exposure_s=exposure)
    assert report.visible.all() and (report.confidence[:, 1] > 0.5).all()
    # At the middle of the exposure [t - 1/120 s, t]: a quarter of a frame before the instant
    # (frame 0 from the next frame's motion).
    step = np.diff(true_px, axis=0)
    mid = true_px - 0.25 * np.concatenate([step[:1], step])
    err = np.linalg.norm(report.points_px - mid, axis=-1)
    assert err[:, 1].max() < 1.0 and err.max() < 1.5  # px (the marker is 22 px across)


def test_a_hidden_crank_marker_is_searched_on_its_circle_every_eleventh_frame(tmp_path):
    # The search on P1's circle costs several frames' tracking: with P1 covered, after the
    # frames its pose is extrapolated over, one search finds nothing and the next 10 frames
    # skip it. Uncovered, P1 is detected again at once, and a later loss searches at once.
    import cv2

    from vsensor_env.physics.mechanism import FourBarMechanism
    from vsensor_env.vision.markers import FiducialMarkers
    from vsensor_env.vision.tracking import _MAX_PREDICTED_FRAMES, FiducialTracker

    rep, truth = _aruco_clip(tmp_path / "aruco.mp4", 1.0, seed=3)
    true_px = _true_px(truth)
    frames = _frames(rep.video, len(true_px))

    class Counted(FiducialTracker):
        searched: list[int] = []

        def _orbit_strip(self, gray, pivot, radius):
            self.searched.append(self._frame)
            return super()._orbit_strip(gray, pivot, radius)

    markers = FiducialMarkers()
    sides = FourBarMechanism().crank_length * 1e3 / markers.size_mm
    tracker = Counted(markers, bgr=True, crank_sides=sides)
    hidden = list(range(10, 40)) + list(range(50, 55))
    seen = []
    for k, frame in enumerate(frames[:55]):
        if k in hidden:
            frame = frame.copy()
            cv2.circle(frame, tuple(int(c) for c in true_px[k, 1]), 30, (128, 128, 128), -1)
        seen.append(bool(tracker.track(frame).visible[1]))
    ahead = _MAX_PREDICTED_FRAMES + 1  # frames its pose is extrapolated over: no search
    first = 10 + ahead
    assert tracker.searched == [first, first + 11, first + 22, 50 + ahead]
    assert not any(seen[k] for k in range(first, 40)) and all(seen[40:50])


def test_after_dropped_frames_a_fiducials_pose_is_extrapolated_over_the_gap(tmp_path):
    # A live source that falls behind drops frames; told the frame's index, the tracker
    # extrapolates each marker's pose over the gap (or searches afresh) instead of taking it
    # one frame on, so every sixth frame of a turning crank is still tracked to sub-pixel.
    import pytest

    from vsensor_env.vision.markers import FiducialMarkers
    from vsensor_env.vision.tracking import FiducialTracker

    rep, truth = _aruco_clip(tmp_path / "aruco.mp4", 2.0, seed=2)
    true_px = _true_px(truth)
    frames = _frames(rep.video, len(true_px))
    tracker = FiducialTracker(FiducialMarkers(), bgr=True)
    tracked = list(range(0, len(frames), 6))
    got = np.array([tracker.track(frames[k], frame_index=k).centroids for k in tracked])
    err = np.linalg.norm(got - true_px[tracked], axis=-1)
    assert np.isfinite(err).all() and err.max() < 0.2  # px
    with pytest.raises(ValueError, match="frame_index=6 must follow the previous frame's 114"):
        tracker.track(frames[0], frame_index=6)
