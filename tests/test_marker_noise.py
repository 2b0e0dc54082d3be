"""Each marker's own tracking noise (measurement/marker_noise.py): read from the track, and
on a real H.264 video (libx264 via PyAV, decoded by OpenCV) the noisy P1 weighed apart."""

from __future__ import annotations

import numpy as np
import pytest

from vsensor_env.apps.video import PX_COLUMNS, read_csv_columns, render_video, track_video
from vsensor_env.measurement.marker_noise import (
    MarkerNoiseWeights,
    marker_noise_px,
    noise_weighted_confidence,
)


def _circling(n: int, sigma, seed: int = 0, shake_px: float = 0.0) -> np.ndarray:
    """(n, 3, 2): P0 still, P1 on a 60 px crank at 1.5 rev/s, P2 swinging, 60 fps, each with
    its own white noise [px] and a shared camera shake."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 60.0
    a = 2 * np.pi * 1.5 * t + 0.3 * np.sin(2 * np.pi * 0.4 * t)
    p0 = np.zeros((n, 2)) + [500.0, 300.0]
    p1 = p0 + 60.0 * np.c_[np.cos(a), np.sin(a)]
    p2 = p0 + [150.0, -120.0] + 40.0 * np.c_[np.cos(0.5 * a), np.sin(0.5 * a)]
    px = np.stack([p0, p1, p2], axis=1)
    px += rng.normal(size=px.shape) * np.asarray(sigma, float)[None, :, None]
    shake = shake_px * np.sin(2 * np.pi * 8.0 * t)
    return px + shake[:, None, None]


def test_each_markers_noise_is_read_from_the_track_through_motion_and_shake():
    sigma = (0.12, 0.4, 0.18)
    px = _circling(2400, sigma, shake_px=2.0)
    px[500:530, 1] = np.nan  # a gap drops out
    est = marker_noise_px(px)
    assert est is not None
    # The split of the three pairs leaves the quieter two within a sampling error of the
    # noisiest marker (a difference of large variances).
    np.testing.assert_allclose(est, sigma, rtol=0.1, atol=0.03)
    conf = np.ones((2400, 3))
    conf[500:530, 1] = 0.0
    conf[7, 2] = 0.5
    weighted, noise = noise_weighted_confidence(px, conf)
    assert noise is not None and int(np.argmax(noise)) == 1
    assert np.all(weighted[:, 0] == 1.0)  # the least noisy marker keeps its confidence
    assert np.all(weighted[:, 2] == conf[:, 2])  # and so does one not noisier beyond doubt
    assert np.all(weighted[500:530, 1] == 0.0)  # lost stays lost
    # Read causally (as vsensor watch reads a stream): the first frames, before a reading
    # has enough differences, keep the tracker's confidence; then P1 is weighed apart.
    assert np.all(weighted[:60] == conf[:60]) and np.all(weighted[120:500, 1] < 0.45)
    assert 0.25 < weighted[-1, 1] < 0.4 and weighted[7, 2] == pytest.approx(0.5 * weighted[0, 2])
    assert marker_noise_px(px[:20]) is None  # too few frames
    # Frame by frame, as a stream feeds it, the same numbers.
    live = MarkerNoiseWeights()
    np.testing.assert_array_equal([live.weigh(p, c) for p, c in zip(px, conf)], weighted)
    # An offline sensor's reading, once over the whole run, weighs P1 apart from frame 0.
    whole, noise = noise_weighted_confidence(px, conf, causal=False)
    assert noise is not None and int(np.argmax(noise)) == 1
    assert np.all(whole[:, 0] == 1.0) and np.all(whole[:, 2] == conf[:, 2])
    assert np.all(whole[:500, 1] == whole[0, 1]) and 0.25 < whole[0, 1] < 0.4
    assert np.all(whole[500:530, 1] == 0.0)


def test_alike_or_small_noise_leaves_the_confidence_alone():
    conf = np.ones((1200, 3))
    for sigma in ((0.2, 0.22, 0.21), (0.03, 0.09, 0.05)):  # alike; below the floor
        for causal in (True, False):
            px = _circling(1200, sigma, seed=1)
            weighted, noise = noise_weighted_confidence(px, conf, causal=causal)
            assert weighted is conf and noise is None


def test_points_and_confidences_of_other_lengths_or_shapes_are_refused():
    # Before: 1200 frames of points with 900 confidences gave 900 weights (the causal reading
    # of the first 900 frames; the whole-run reading's factor spread over 900 rows), and a
    # stream's frame of four points failed only at the 30th frame, naming a (31, 4, 2) window.
    px = _circling(1200, (0.12, 0.5, 0.18), seed=0)
    for causal in (True, False):
        with pytest.raises(ValueError, match="1200 frames and confidence 900"):
            noise_weighted_confidence(px, np.ones((900, 3)), causal=causal)
    live = MarkerNoiseWeights()
    with pytest.raises(ValueError, match=r"\(3, 2\) and confidence \(3,\).*\(4, 2\) and \(3,\)"):
        live.weigh(np.zeros((4, 2)), np.ones(3))
    with pytest.raises(ValueError, match=r"got \(3, 2\) and \(2,\)"):
        live.weigh(np.zeros((3, 2)), np.ones(2))


def test_h264_video_weighs_its_noisier_marker_apart(tmp_path):
    # The imaging suite's h264 video, shortened: green P1 has the grey bar's luma, and
    # libx264's luma-driven coding scatters it about twice as much as P0 and P2.
    rep = render_video(
        tmp_path / "h264.mp4", 3.0, width=1120, height=600, seed=1, imaging="noise=2,h264_crf=32"
    )
    report = track_video(rep.video, "kalman")
    truth = read_csv_columns(rep.truth_csv)
    px = np.stack([truth[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)
    err = report.points_px - px[: report.n_frames]
    measured = np.sqrt(np.nanmean(err**2, axis=(0, 2)))  # against the render's truth
    est = marker_noise_px(report.points_px)
    assert est is not None and int(np.argmax(est)) == int(np.argmax(measured)) == 1
    assert measured[1] > 1.5 * max(measured[0], measured[2])
    # The frame-to-frame part of the error against the truth, marker by marker (the pairs'
    # split recovers it; the slow part, such as P0's steady offset, is not noise to a filter).
    d4 = np.diff(err[1:], n=4, axis=0)
    np.testing.assert_allclose(est, np.sqrt(np.mean(d4**2, axis=(0, 2)) / 70.0), rtol=0.25)
    assert any("unequal noise" in m for m in report.messages)
    assert np.isfinite(report.forces[60:]).all()
