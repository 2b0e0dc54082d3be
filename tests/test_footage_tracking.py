"""The tracker for real footage (FootageTracker) on real mp4 files: a cluttered scene with
marker-coloured distractors, a warm white-balance cast and sensor noise, encoded with mp4v and
decoded with OpenCV, tracked as `vsensor track` does."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from footage import behind, cast, clutter, noisy, reencode

from vsensor_env.apps.video import (
    FORCE_COLUMNS,
    PX_COLUMNS,
    calibrate_markers,
    read_csv_columns,
    render_video,
    track_video,
    write_forces_csv,
)
from vsensor_env.vision.camera_tracking import footage_colors
from vsensor_env.vision.tracking import FootageTracker, MarkerTracker

W, H = 1120, 600


def _truth_px(video) -> np.ndarray:
    cols = read_csv_columns(str(video).replace(".mp4", "_truth.csv"))
    return np.stack([cols[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)


def _scene(seed: int = 1) -> np.ndarray:
    scene = clutter(H, W, seed)
    # A red object larger than the search window, and a marker-sized red disc far from P0.
    cv2.circle(scene, (150, 450), 40, (0, 0, 255), -1, cv2.LINE_AA)
    cv2.circle(scene, (1000, 100), 7, (0, 0, 255), -1, cv2.LINE_AA)
    return scene


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return render_video(tmp_path_factory.mktemp("footage") / "clean.mp4", 1.5, width=W, height=H,
                        seed=3)  # fmt: skip


@pytest.fixture(scope="module")
def phone(clean):
    """Clutter and distractors behind the linkage, a warm cast, noise (3 grey levels)."""
    scene, rng = _scene(), np.random.default_rng(0)
    return reencode(
        clean.video,
        clean.video.with_name("phone.mp4"),
        lambda k, f: noisy(cast(behind(f, scene), 1.3, 0.75), rng, 3.0),
    )


def _track_frames(video, tracker) -> list:
    cap, out = cv2.VideoCapture(str(video)), []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        out.append(tracker.track(frame))
    cap.release()
    return out


def test_phone_video_is_tracked_on_every_frame_where_hsv_fails(phone):
    colors = footage_colors((0.0, 120.0, 240.0), 25.0, 40.0)
    plain = _track_frames(phone, MarkerTracker(colors=colors))
    # The old rule: the cast turns the grey links orange around the red P0 (ambiguous).
    assert np.mean([r.visible[0] for r in plain]) < 0.6
    results = _track_frames(phone, FootageTracker(colors=colors, coupler_to_crank=3.0))
    assert all(r.all_visible for r in results)
    err = np.array([r.centroids for r in results]) - _truth_px(phone)
    assert np.sqrt(np.mean(err**2)) < 0.2 and np.abs(err).max() < 1.0  # px
    assert min(r.confidence.min() for r in results) >= 0.5


def test_phone_video_forces_match_the_clean_video(clean, phone, tmp_path):
    truth = read_csv_columns(clean.truth_csv)
    true_forces = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)
    span = np.ptp(true_forces, axis=0)

    def worst(video) -> float:
        report = track_video(video, "kalman")
        err = report.forces[30:] - true_forces[30:]
        return float((np.sqrt(np.mean(err**2, axis=0)) / span).max())

    clean_nrmse, phone_nrmse = worst(clean.video), worst(phone)
    assert phone_nrmse < max(1.5 * clean_nrmse, 0.005)
    report = track_video(phone, "kalman")
    assert report.messages == [] and report.confidence.shape == (report.n_frames, 3)
    cols = read_csv_columns(write_forces_csv(report, tmp_path / "f.csv"))
    np.testing.assert_allclose(cols["confidence_P0"], report.confidence[:, 0], atol=1e-3)


def test_a_hidden_pivot_is_lost_not_taken_from_a_red_object_elsewhere(clean, tmp_path):
    """P0 painted out for frames 40-59 (a hand in front of it): a marker-sized red disc and a
    large red object elsewhere in the scene are never reported as P0."""
    scene, px = _scene(), _truth_px(clean.video)

    def hide(k: int, frame: np.ndarray) -> np.ndarray:
        frame = behind(frame, scene)
        if 40 <= k < 60:
            u, v = (int(c) for c in px[k, 0])
            cv2.circle(frame, (u, v), 14, (70, 70, 70), -1)
        return frame

    video = reencode(clean.video, tmp_path / "hidden.mp4", hide)
    colors = footage_colors((0.0, 120.0, 240.0), 25.0, 40.0)
    results = _track_frames(video, FootageTracker(colors=colors, coupler_to_crank=3.0))
    seen = np.array([r.visible for r in results])
    assert not seen[40:60, 0].any() and seen[:40].all() and seen[60:].all()
    assert all(r.method[0] in ("missing", "partial", "unsure") for r in results[40:60])
    assert np.all(np.array([r.confidence[0] for r in results[40:60]]) == 0.0)


def test_footage_tracker_on_a_clean_render_matches_the_hsv_tracker(clean):
    colors = footage_colors((0.0, 120.0, 240.0), 25.0, 40.0)
    plain = _track_frames(clean.video, MarkerTracker(colors=colors))
    footage = _track_frames(clean.video, FootageTracker(colors=colors))
    truth = _truth_px(clean.video)
    rms = [
        np.sqrt(np.mean((np.array([r.centroids for r in x]) - truth) ** 2))
        for x in (plain, footage)
    ]
    assert rms[1] < 1.1 * rms[0], rms  # no cast to correct: the same measurement, or better


def test_footage_tracker_rejects_bad_arguments():
    with pytest.raises(ValueError, match="coupler_to_crank"):
        FootageTracker(coupler_to_crank=-1.0)
    with pytest.raises(ValueError, match="min_confidence"):
        FootageTracker(min_confidence=2.0)
    with pytest.raises(ValueError, match="radius_band"):
        FootageTracker(radius_band=(1.2, 2.0))


@pytest.mark.parametrize("spec", ["background=coffee", "background=brick,distractors=3"])
def test_real_photo_backgrounds_and_distractors_are_tracked(tmp_path, spec):
    """A marker on a background of its own hue (the red mug of 'coffee'), marker-coloured
    objects beside the markers: every marker on every frame, no wrong point."""
    rep = render_video(tmp_path / "photo.mp4", 1.0, width=W, height=H, seed=3, imaging=spec)
    report = track_video(rep.video, "kalman")
    assert report.visible.all()
    err = report.points_px - _truth_px(rep.video)
    assert np.abs(err).max() < 1.0 and np.sqrt(np.mean(err**2)) < 0.2


def test_calibrate_markers_learns_the_colours_and_track_starts_from_them(phone, tmp_path, capsys):
    from vsensor_env.cli import main

    model_file = tmp_path / "markers.json"
    assert (
        main(["calibrate-markers", str(phone), "--out", str(model_file), "--max-frames", "40"]) == 0
    )
    assert "wrote" in capsys.readouterr().out
    model = json.loads(model_file.read_text())
    hues = [model["markers"][m]["hue_deg"] for m in ("P0", "P1", "P2")]
    assert (
        abs((hues[0] + 180) % 360 - 180) < 12
        and abs(hues[1] - 120) < 12
        and abs(hues[2] - 240) < 12
    )
    assert all(15 <= model["markers"][m]["hue_tol_deg"] <= 25 for m in ("P0", "P1", "P2"))
    report = track_video(phone, "kalman", marker_model=model_file)
    assert report.visible.all()
    with pytest.raises(ValueError, match="not a marker model"):
        track_video(phone, "kalman", marker_model={"format": "x"})
    # A clip whose markers are not there is refused, naming the marker.
    with pytest.raises(ValueError, match="marker P0 is located on only 0 %"):
        calibrate_markers(phone, marker_colors="yellow,green,blue", max_frames=20)
