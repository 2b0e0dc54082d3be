"""``vsensor perf transient-limit``: kalman beside a linear filter told the motion's schedule."""

from __future__ import annotations

import json

import numpy as np

from vsensor_env.benchmarks.transient_limit import schedule_told_forces, worst_frame_pct
from vsensor_env.physics.joints import ground_reactions
from vsensor_env.physics.mechanism import FourBarMechanism

FS = 60.0


def _run(alpha: np.ndarray):
    """Crank angle, speed and the reactions of a run with acceleration ``alpha`` per frame."""
    dt = 1.0 / FS
    speed = 6.0 + np.concatenate([[0.0], np.cumsum(alpha[:-1]) * dt])
    angle = 0.3 + np.concatenate([[0.0], np.cumsum(speed[:-1] * dt + 0.5 * alpha[:-1] * dt**2)])
    mech = FourBarMechanism()
    return mech, angle, np.stack(ground_reactions(mech, angle, speed, alpha), -1)


def test_told_a_constant_acceleration_it_is_exact_from_noise_free_angles():
    mech, angle, reactions = _run(np.full(120, 4.0))
    got = schedule_told_forces(mech, angle, FS, np.zeros(120), 1e-12)
    assert np.isnan(got[:2]).all()
    np.testing.assert_allclose(got[10:], reactions[10:], atol=1e-3 * np.ptp(reactions))


def test_told_when_the_acceleration_jumps_it_follows_where_an_untold_filter_lags():
    alpha = np.where((np.arange(240) >= 120) & (np.arange(240) < 150), 20.0, 0.0)  # corners
    mech, angle, reactions = _run(alpha)
    noisy = angle + np.random.default_rng(0).normal(0.0, 0.02, angle.size)
    change = np.zeros(240)
    change[1:] = np.diff(alpha) ** 2
    ptp = np.ptp(reactions, axis=0)
    told, untold = (
        (np.abs(schedule_told_forces(mech, noisy, FS, c, 0.02**2) - reactions) / ptp).max(1)
        for c in (change, np.zeros(240))
    )
    assert told[125:150].max() < 0.2 * untold[125:150].max()  # the run-up, once under way
    assert told[180:].max() < 0.1 * untold[180:].max()  # and the hold after it
    # The onset costs even the told filter: a corner shows in the angles only frames later.
    assert told[120:126].max() > 2.0 * max(told[90:120].max(), told[180:].max())


def test_worst_frame_is_the_largest_error_in_percent_of_each_forces_range():
    reactions = np.array([[0.0, 0.0], [10.0, 1.0], [0.0, 0.0], [5.0, 0.5]])
    forces = reactions + [[9.0, 9.0], [0.0, 0.0], [0.0, 0.3], [1.0, np.nan]]
    assert worst_frame_pct(reactions, forces, 1) == 30.0  # 0.3 of a 1.0 range
    assert worst_frame_pct(reactions, forces, 0) == 900.0


def test_perf_transient_limit_prints_and_writes_the_figures(tmp_path, capsys):
    from vsensor_env.cli import main

    out = tmp_path / "transient.json"
    assert main(["perf", "transient-limit", "--out", str(out)]) == 0
    assert "schedule-told filter" in capsys.readouterr().out
    figures = json.loads(out.read_text())
    assert set(figures) >= {"accel-corners", "steps-fast", "ripple-2hz", "start-rest"}
    # Told when and how much the acceleration changes, a linear filter still has a frame over
    # 10 % of peak-to-peak at the corners: the onset of a jump at 2 px noise.
    assert figures["accel-corners"]["schedule-told"][2] > 10.0
    assert figures["steps-fast"]["schedule-told"][2] > 10.0


def test_the_schedule_told_filter_skips_lost_frames():
    # The dropout scenario loses joints for whole frames: the told filter predicts over them
    # (its angles were turned by 2 pi after a gap near pi before: 25 % from frame 0).
    from vsensor_env.benchmarks.transient_limit import transient_figures

    row = transient_figures(("dropout",))["dropout"]
    told, kalman = row["schedule-told"], row["kalman"]
    assert told[0] < 1.5 * kalman[0] and told[2] < 10.0, row
