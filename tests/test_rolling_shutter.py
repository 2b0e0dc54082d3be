"""Rolling shutter as a measurement model: a real mp4 rendered with a 13 ms readout, each
marker resampled from its row's time to the frame time before the sensor."""

from __future__ import annotations

import numpy as np
import pytest

from vsensor_env.apps.video import FORCE_COLUMNS, read_csv_columns, render_video, track_video
from vsensor_env.measurement.rolling_shutter import marker_time_offsets, to_frame_times

READOUT_S = 0.013


def test_resampling_a_constant_speed_crank_is_exact():
    fps, omega, n = 60.0, 15.0, 90
    offsets = np.column_stack([np.zeros(n), np.full(n, 0.004), np.linspace(0.001, 0.01, n)])
    t = np.arange(n) / fps
    seen1, seen2 = t + offsets[:, 1], t + offsets[:, 2]
    b = np.array([300.0, 0.0])  # P2 on a circle about B

    def points(t1, t2):
        p1 = 80.0 * np.column_stack([np.cos(omega * t1), np.sin(omega * t1)])
        p2 = b + 250.0 * np.column_stack(
            [np.cos(2.0 + 0.3 * np.sin(t2)), np.sin(2.0 + 0.3 * np.sin(t2))]
        )
        return np.hstack([p1, p2])

    got = to_frame_times(points(seen1, seen2), offsets, fps)
    np.testing.assert_allclose(got[:, :2], points(t, t)[:, :2], atol=1e-6)
    np.testing.assert_allclose(got[:, 2:], points(t, t)[:, 2:], atol=1e-3)


def test_offsets_are_the_rows_share_of_the_readout():
    px = np.array([[[10.0, 0.0], [20.0, 600.0], [30.0, 300.0]]])
    np.testing.assert_allclose(marker_time_offsets(px, 0.012, 1200), [[0.0, 0.006, 0.003]])
    with pytest.raises(ValueError, match="readout_s"):
        marker_time_offsets(px, -1.0, 1200)


def test_rolling_shutter_video_is_as_accurate_as_a_global_shutter(tmp_path):
    rep = render_video(tmp_path / "rs.mp4", 1.5, width=1120, height=600, seed=3,
                       imaging=f"readout_s={READOUT_S}")  # fmt: skip
    truth = read_csv_columns(rep.truth_csv)
    forces = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)
    span = np.ptp(forces, axis=0)

    def worst(report) -> float:
        err = report.forces[30:] - forces[30:]
        return float((np.sqrt(np.mean(err**2, axis=0)) / span).max())

    ignored = track_video(rep.video, "kalman", readout_s=0.0)
    modelled = track_video(rep.video, "kalman", readout_s=READOUT_S)
    assert worst(modelled) < 0.005 and worst(modelled) < 0.25 * worst(ignored)
    assert modelled.marker_time_s.shape == (modelled.n_frames, 3)
    assert np.nanmax(modelled.marker_time_s) <= READOUT_S
    # Not given: fitted from the video's own markers, to a fraction of a millisecond.
    fitted = track_video(rep.video, "kalman", readout_s="fit")
    assert abs(fitted.readout_s - READOUT_S) < 0.0005 and worst(fitted) < 0.005
    assert any("readout fitted from the video" in m for m in fitted.messages)
    with pytest.raises(ValueError, match="'fit'"):
        track_video(rep.video, "kalman", readout_s="guess")
