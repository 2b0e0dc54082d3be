"""The tracker's per-marker confidence widens that marker's measurement std in the sensors'
measurement model (kalman, its smoother, structured); batch equals streaming."""

from __future__ import annotations

import numpy as np
import pytest

from vsensor_env.physics.dynamics import inverse_dynamics, kinematics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.kalman import marker_variance_factors
from vsensor_env.sensors.registry import make_sensor

FPS = 60.0


def _run(seed: int = 0, n: int = 360):
    """Points [mm] of the default linkage at a varying speed with 0.05 mm noise, the true
    reactions, and confidences: on every 7th frame P2 is 8x noisier and the tracker unsure
    of it (0.25)."""
    mech = FourBarMechanism()
    t = np.arange(n) / FPS
    theta = 15.0 * t + 0.8 * np.sin(2.0 * t)
    omega = 15.0 + 1.6 * np.cos(2.0 * t)
    alpha = -3.2 * np.sin(2.0 * t)
    kin = kinematics(mech, theta)
    pts = 1000.0 * np.column_stack([kin.p1, kin.p2])
    rng = np.random.default_rng(seed)
    pts += rng.normal(0.0, 0.05, pts.shape)
    conf = np.ones((n, 3))
    bad = np.arange(n) % 7 == 3
    pts[bad, 2:] += rng.normal(0.0, 0.4, (bad.sum(), 2))
    conf[bad, 2] = 0.25
    ref = inverse_dynamics(mech, theta, omega, alpha).reactions
    return pts, conf, ref, bad


def test_variance_factors():
    assert marker_variance_factors(None) is None
    assert marker_variance_factors([1.0, 1.0, 1.0]) is None
    assert marker_variance_factors([0.0, 1.0, 1.0]) is None  # lost or held: nominal
    assert marker_variance_factors([1.0, 0.5, 0.1]) == (1.0, 4.0, 16.0)
    with pytest.raises(ValueError, match="3 values"):
        marker_variance_factors([1.0, 1.0])


def test_full_confidence_is_the_filter_bit_for_bit():
    pts, conf, _, _ = _run()
    sensor = make_sensor("kalman")
    plain = sensor.predict(pts, return_std=True)
    told = sensor.predict(pts, return_std=True, confidence=np.ones_like(conf))
    for a, b in zip(plain, told):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(("name", "gain"), [("kalman", 0.85), ("structured", 1.0)])
def test_unsure_marker_counts_less_and_batch_equals_streaming(name, gain):
    pts, conf, ref, bad = _run()
    sensor = make_sensor(name)
    blind, _ = sensor.predict(pts, return_std=True)
    forces, std = sensor.predict(pts, return_std=True, confidence=conf)
    span = np.ptp(ref, axis=0)

    def worst(f):
        return float((np.sqrt(np.nanmean((f[60:] - ref[60:]) ** 2, axis=0)) / span).max())

    assert worst(forces) < gain * worst(blind)  # structured's network reads the filter too
    sensor.reset()
    rows = [sensor.update(p, return_std=True, confidence=c) for p, c in zip(pts, conf)]
    np.testing.assert_allclose(np.array([r[0] for r in rows]), forces, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.array([r[1] for r in rows]), std, rtol=1e-9, atol=1e-9)


def test_smoother_takes_the_confidence_and_other_sensors_refuse_it():
    pts, conf, ref, _ = _run()
    smoother = make_sensor("kalman-smoother")
    told = smoother.predict(pts, confidence=conf)
    blind = smoother.predict(pts)
    err = [np.sqrt(np.nanmean((f[60:-60] - ref[60:-60]) ** 2)) for f in (told, blind)]
    assert err[0] < 0.85 * err[1]
    with pytest.raises(ValueError, match="takes no input 'confidence'"):
        make_sensor("multibody").predict(pts, confidence=conf)


def test_calibrating_filter_stays_finite_with_gaps_and_unsure_markers():
    """The joint camera calibration weighs a frame as the angle does (a fiducial track: P1
    lost in runs, every confidence a little under 1)."""
    pts, conf, ref, _ = _run()
    gone = (np.arange(len(pts)) // 20) % 3 == 1
    pts[gone, :2] = np.nan
    conf[gone, 1] = 0.0
    conf[~gone, 1] = 0.97
    sensor = make_sensor("kalman")
    blind = sensor.predict(pts)
    told = sensor.predict(pts, confidence=conf)
    assert np.isfinite(told).all(axis=1).sum() == np.isfinite(blind).all(axis=1).sum() > 200
    np.testing.assert_allclose(told, blind, rtol=0.05, atol=0.05 * np.ptp(ref))
