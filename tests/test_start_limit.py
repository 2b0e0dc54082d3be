"""``vsensor perf start-limit``: the causal bound at the start of a constant-speed run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vsensor_env.benchmarks.start_limit import line_fit_forces, measured_crank_angles
from vsensor_env.physics.joints import ground_reactions, joint_path
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.slider_crank import SliderCrankMechanism

FS = 60.0


@pytest.mark.parametrize("mech", [FourBarMechanism(), SliderCrankMechanism()], ids=["4bar", "sc"])
def test_line_fit_is_exact_on_a_noise_free_constant_speed(mech):
    theta = 0.4 + 9.0 * np.arange(90) / FS
    points = 1000.0 * np.stack(joint_path(mech, theta)[:4], axis=1)
    got = line_fit_forces(mech, points, FS)
    assert np.isnan(got[:2]).all()  # a line needs two angles
    want = np.stack(ground_reactions(mech, theta, np.full(90, 9.0), np.zeros(90)), -1)
    np.testing.assert_allclose(got[2:], want[2:], atol=1e-6)


def test_lost_frames_are_skipped_not_unwrapped_through_or_fatal():
    # Frames with a joint lost (NaN, as the dropout scenario has them) around angles near pi:
    # NaN there, the angles of the others as measured (not turned by 2 pi after a gap), and
    # the line through the frames seen gives the bound on every frame after the first two.
    mech = FourBarMechanism()
    theta = 2.9 + 9.0 * np.arange(90) / FS
    points = 1000.0 * np.stack(joint_path(mech, theta)[:4], axis=1)
    lost = np.zeros(90, bool)
    lost[[0, 3, 4, 20, 21, 22, 50]] = True
    points[lost, 2:] = np.nan
    got = measured_crank_angles(mech, points)
    assert np.isnan(got[lost]).all()
    np.testing.assert_allclose(got[~lost], theta[~lost], atol=1e-9)
    forces = line_fit_forces(mech, points, FS)
    want = np.stack(ground_reactions(mech, theta, np.full(90, 9.0), np.zeros(90)), -1)
    assert np.isnan(forces[:2]).all()  # frame 0 is lost: frame 2 is the second seen
    np.testing.assert_allclose(forces[2:], want[2:], atol=1e-6)


def test_line_fit_averages_the_angle_noise_down_like_a_regression():
    mech, n = FourBarMechanism(), 600
    theta = 0.4 + 6.0 * np.arange(n) / FS
    rng = np.random.default_rng(0)
    points = 1000.0 * np.stack(joint_path(mech, theta)[:4], axis=1) + rng.normal(0, 1.5, (n, 4))
    err = line_fit_forces(mech, points, FS) - np.stack(
        ground_reactions(mech, theta, np.full(n, 6.0), np.zeros(n)), -1
    )
    early, late = (np.sqrt(np.nanmean(err[a:b] ** 2)) for a, b in ((2, 30), (300, 600)))
    assert early > 3 * late  # the first frames' speed comes from a few noisy angles


def test_perf_start_limit_prints_and_writes_the_bound(tmp_path, capsys):
    from vsensor_env.cli import main

    out = tmp_path / "start.json"
    assert main(["perf", "start-limit", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "line-fit bound" in text and "const-1rps" in text
    figures = json.loads(out.read_text())
    for row in figures.values():
        first, warm = row["line-fit"]
        assert first > warm > 0  # even the bound starts worse than it ends
    first, warm = figures["const-1rps"]["line-fit"]
    assert first > 1.3 * warm
