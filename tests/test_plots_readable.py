"""Figures a user reads: the R² bars not hidden by their legend, the track plot's lost-marker
ticks not stretching an axis and its width growing with the video, and the benchmark's
figure drawn for a sensor that estimated (nearly) as many frames as any."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vsensor_env.apps.benchmark import _shown_before  # noqa: E402
from vsensor_env.apps.video import TrackReport, forces_figure  # noqa: E402
from vsensor_env.evaluation import plots  # noqa: E402


def test_r2_legend_covers_no_bar(tmp_path, monkeypatch) -> None:
    forces = ("F_xA", "F_yA", "F_xB", "F_yB")
    results = {f"sensor {k}": {f: {"r2": 0.97 + 0.004 * k} for f in forces} for k in range(7)}
    drawn = {}
    monkeypatch.setattr(plots, "_save", lambda fig, path: drawn.setdefault("fig", fig))
    plots.plot_r2_comparison(results, tmp_path / "r2.png")
    fig = drawn["fig"]
    fig.canvas.draw()
    ax = fig.axes[0]
    legend = ax.get_legend().get_window_extent()
    bars = [p.get_window_extent() for p in ax.patches]
    assert bars and not any(legend.overlaps(b) for b in bars)
    plt.close(fig)


def _report(seconds: float, lost_from: int) -> TrackReport:
    n = int(seconds * 60)
    t = np.arange(n) / 60.0
    forces = np.stack([100 + 10 * np.sin(t + k) for k in range(4)], axis=1)  # far from 0 N
    visible = np.ones((n, 3), bool)
    visible[lost_from : lost_from + 30, 1] = False
    return TrackReport(
        video=Path("v.mp4"), fps=60.0, time_s=t, points_px=np.zeros((n, 3, 2)), visible=visible,
        points_mm=np.zeros((n, 4)), forces=forces, mm_per_px=1.0, calibration_frames=60,
        expected_frames=n, sensor="kalman", forces_std=np.full((n, 4), 0.5),
    )  # fmt: skip


def test_track_plot_ticks_keep_the_force_range_and_the_width_follows_the_video() -> None:
    fig = forces_figure(_report(20.0, lost_from=300))
    for ax in fig.axes:
        lo, hi = ax.get_ylim()
        assert lo > 50.0, (lo, hi)  # the 'marker lost' ticks are not at y = 0 N
    assert fig.get_size_inches()[0] >= 20.0  # 20 s: wider than the 9 inches of a short clip
    plt.close(fig)
    short = forces_figure(_report(3.0, lost_from=10))
    assert short.get_size_inches()[0] == 9.0
    plt.close(short)


def test_benchmark_figure_prefers_a_sensor_that_estimates_the_frames() -> None:
    # (share of frames estimated, worst NRMSE %): 43 % of the frames does not beat 100 %
    assert not _shown_before((0.43, 0.5), (1.0, 1.2))
    assert _shown_before((1.0, 1.2), (0.43, 0.5))
    assert _shown_before((0.98, 1.0), (1.0, 1.2))  # nearly as many frames, lower error
