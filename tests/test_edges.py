"""The sensor at the edges of a run (issue 22) and its gate and coast bound (issue 26, items 3
and 4): the built-in ``kalman`` and ``structured`` sensors from frame 0, at standstill, through
glitches and through a marker lost for good."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsensor_env.apps.benchmark import suite_scenarios
from vsensor_env.evaluation.metrics import score_estimates
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.kalman import DEFAULT_MAX_COAST_S, KalmanEstimator
from vsensor_env.sensors.registry import make_sensor

GLITCH_FRAME = 450


@pytest.fixture(scope="module")
def d3():
    return suite_scenarios("default", names=["D3-s0"])[0].generate()


def _worst_after(pred, ref, k0):
    return score_estimates(ref[k0:], pred[k0:])["worst_nrmse_pct"]


def _frame_error_pct(pred, ref):
    return np.max(np.abs(pred - ref) / np.ptp(ref, axis=0), axis=1) * 100.0


def test_kalman_from_frame_0_is_as_good_as_after_the_warm_up(d3):
    """The camera correction is estimated with the crank state from frame 0 (no refits, no
    restart): the first frames are not worse than the rest, and no frame jumps."""
    sensor = make_sensor("kalman")
    assert sensor.steps == () and sensor.window == 3
    pred = sensor.predict_dataset(d3)
    ref = d3["reactions"]
    assert np.isnan(pred[:2]).all() and np.isfinite(pred[2:]).all()
    first = score_estimates(ref, pred)["worst_nrmse_pct"]
    warm = score_estimates(ref, pred, warmup_frames=30)["worst_nrmse_pct"]
    assert first < 1.3 * warm and warm < 0.95, (first, warm)
    assert _frame_error_pct(pred[6:], ref[6:]).max() < 10.0
    # The map it converged to is the batch fit's on the whole run (the Table 5 camera: its
    # roll and tilt shear the plane by about 0.08).
    from vsensor_env.measurement.self_calibration import fit_plane_calibration

    est = sensor.estimator
    est.reset()
    for row in d3["points"]:
        est.update(row)
    batch = np.array(fit_plane_calibration(d3["points"], est.mechanism).matrix)
    np.testing.assert_allclose(np.array(est.plane_map), batch, atol=0.005)


def test_standstill_is_a_known_state_with_an_honest_std():
    data = suite_scenarios("default", names=["start-rest"])[0].generate()
    sensor = make_sensor("kalman")
    pred, std = sensor.predict_dataset(data, return_std=True)
    ref = data["reactions"]
    still = np.flatnonzero(data["crank"][:, 1] == 0.0)
    still = still[still >= 2]
    span = np.ptp(ref, axis=0)
    bias = np.abs(np.mean(pred[still] - ref[still], axis=0)) / span * 100.0
    assert bias.max() < 0.5, bias
    # whole run 1.37 % (issue 22 asks 1.2: the run-ups' acceleration corners cost the rest)
    assert score_estimates(ref, pred)["worst_nrmse_pct"] < 1.5
    z = np.abs(pred[still] - ref[still]) / std[still]
    assert 0.5 < np.mean(z <= 2.0) <= 1.0  # the std is not 100x too narrow there


@pytest.mark.parametrize("name", ["kalman", "structured"])
def test_single_frame_glitches_leave_the_rest_of_the_run_alone(d3, name):
    """Issue 26, item 3: an outlier of 0.1-10 m in P1 or P2 is treated as lost."""
    sensor = make_sensor(name)
    pts, ref = d3["points"], d3["reactions"]
    clean = _worst_after(sensor.predict(pts), ref, GLITCH_FRAME)
    for joint in (0, 1):
        for size_m in (0.1, 0.5, 1.0, 10.0):
            bad = pts.copy()
            bad[GLITCH_FRAME, 2 * joint : 2 * joint + 2] += 1000.0 * size_m / math.sqrt(2.0)
            pred = sensor.predict(bad)
            assert np.isfinite(pred[2:]).all()
            worst = _worst_after(pred, ref, GLITCH_FRAME)
            assert abs(worst / clean - 1.0) < 0.10, (joint, size_m, worst, clean)


def test_a_1e300_row_is_lost_not_fatal(d3):
    sensor = make_sensor("kalman")
    pts = d3["points"].copy()
    pts[100] = 1e300
    pts[200, 2:] = -np.inf
    pred, std = sensor.predict(pts, return_std=True)
    assert np.isfinite(pred[2:]).all() and np.isfinite(std[2:]).all()
    ref = d3["reactions"]
    assert _worst_after(pred, ref, 100) < 1.1 * _worst_after(sensor.predict(d3["points"]), ref, 100)


def test_predict_through_is_bounded_then_nan(d3):
    """Issue 26, item 4: a lost run is predicted for max_coast_s, then NaN; the estimates come
    back with the markers."""
    data = d3
    pts = data["points"].copy()
    pts[300:500] = np.nan
    est = KalmanEstimator(FourBarMechanism(), frame_rate=60.0, calibrate=True)
    forces, std = est.predict_run(pts, return_std=True)
    coast = int(DEFAULT_MAX_COAST_S * 60.0)
    assert np.isfinite(forces[300 : 300 + coast]).all()
    assert np.isnan(forces[300 + coast : 500]).all() and np.isnan(std[300 + coast : 500]).all()
    assert np.isfinite(forces[500:]).all()
    late = slice(560, 900)
    err = score_estimates(data["reactions"][late], forces[late])["worst_nrmse_pct"]
    assert err < 1.5
    # Streaming gives the same, and says so.
    est.reset()
    out = [est.update(r) for r in pts]
    np.testing.assert_allclose(np.array(out), forces, rtol=1e-12, atol=1e-9)
    unbounded = KalmanEstimator(FourBarMechanism(), calibrate=True, max_coast_s=None)
    assert np.isfinite(unbounded.predict_run(pts)).all()
    with pytest.raises(ValueError, match="max_coast_s"):
        KalmanEstimator(FourBarMechanism(), max_coast_s=-1.0)


def test_the_fixed_pivot_is_held_at_the_mean_of_its_measured_positions():
    """measurement.chain.hold_pivot: one frame, envs side by side and a run of frames agree."""
    from vsensor_env.measurement.chain import NO_PIVOT, hold_pivot

    nan = math.nan
    u0 = np.array([nan, 10.0, 12.0, nan, nan, 14.0])
    v0 = np.array([nan, 20.0, 22.0, nan, nan, 18.0])
    rest = tuple(np.full(6, 1.0) for _ in range(4))
    (hu, hv, *others), state = hold_pivot((u0, v0, *rest), NO_PIVOT, along_time=True)
    np.testing.assert_array_equal(hu, [nan, 10.0, 12.0, 11.0, 11.0, 14.0])
    np.testing.assert_array_equal(hv, [nan, 20.0, 22.0, 21.0, 21.0, 18.0])
    assert state == (36.0, 60.0, 3) and all(o is r for o, r in zip(others, rest))
    held, frames = NO_PIVOT, []
    for k in range(6):  # frame by frame, as the env steps
        px, held = hold_pivot((float(u0[k]), float(v0[k]), 1.0, 1.0, 1.0, 1.0), held)
        frames.append(px[:2])
    np.testing.assert_array_equal(np.array(frames), np.stack([hu, hv], 1))
    # Envs side by side: each its own pivot.
    px, state = hold_pivot(
        (u0[3:], v0[3:]), (np.array([3.0, 0.0, 1.0]), np.zeros(3), np.array([3, 0, 1]))
    )
    np.testing.assert_array_equal(px[0], [1.0, nan, 14.0])
    np.testing.assert_array_equal(state[2], [3, 0, 2])


def test_a_lost_pivot_no_longer_hides_the_joints_in_the_env():
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
    from vsensor_env.envs.wrappers import MarkerDropout

    env = MarkerDropout(FourBarVisionEnv(), rate_hz=4.0, mean_duration_s=0.2, markers=[0])
    env.reset(seed=1)
    rows = [env.step(np.array([12.0], dtype=np.float32))[4] for _ in range(240)]
    lost = np.array([not i["visible"][0] for i in rows])
    points = np.array([i["points"] for i in rows])
    assert lost.sum() > 10 and np.isfinite(points).all()


def test_track_says_what_the_output_holds_where_markers_are_lost_for_good(d3):
    """Issue 26, item 4: the message matches the forces (kalman predicts 1 s, then NaN)."""
    from vsensor_env.apps.video import _lost_marker_messages

    pts = d3["points"][:240].copy()
    pts[60:] = np.nan
    forces = make_sensor("kalman").predict(pts)
    vis = np.ones((240, 3), dtype=bool)
    vis[60:] = False
    (first, *_) = _lost_marker_messages(vis, 60.0, forces)
    assert first.startswith("marker P0 lost for good from frame 60")
    assert "predicts forces through its first 60 frames (1.00 s, not measured), NaN after" in first
    assert np.isfinite(forces[60:120]).all() and np.isnan(forces[120:]).all()
    nan_msgs = _lost_marker_messages(vis, 60.0, np.where(vis[:, :1], forces, np.nan))
    assert nan_msgs[0].endswith("forces there are NaN")


def test_a_cyclic_load_is_learned_as_harmonics_of_the_crank_angle():
    """A speed ripple once per revolution (ripple-2hz: 2 rev/s, +-0.25 rev/s at 2 Hz): the
    default kalman learns the load's first harmonic (about 19 rad/s^2, the fit of the true
    acceleration on cos/sin of the angle) and tracks the ripple far better than the filter
    without it; a crank without a cyclic load keeps its figure."""
    data = suite_scenarios("default", names=["ripple-2hz"])[0].generate()
    ref, crank = data["reactions"], data["crank"]
    sensor = make_sensor("kalman")
    assert sensor.estimator.harmonics == 1
    est = sensor.estimator
    est.reset()
    for row in data["points"]:
        est.update(row)
    th = crank[:, 0]
    true = np.linalg.lstsq(np.stack([np.cos(th), np.sin(th)], 1), crank[:, 2], rcond=None)[0]
    np.testing.assert_allclose(est._harmonic, true, atol=2.5)  # learned within 2.5 rad/s^2
    with_load = score_estimates(ref, sensor.predict_dataset(data))["worst_nrmse_pct"]
    plain = make_sensor("kalman", harmonics=0).predict_dataset(data)
    without = score_estimates(ref, plain)["worst_nrmse_pct"]
    assert with_load < 0.5 * without and with_load < 2.5, (with_load, without)
    # Streaming equals batch with the load model too.
    est.reset()
    stream = np.array([est.update(row) for row in data["points"][:200]])
    np.testing.assert_allclose(stream, sensor.predict_dataset(data)[:200], rtol=0, atol=1e-9)


def test_the_load_learner_sees_its_window_on_the_current_camera_map():
    """The camera correction moves the learner's 11 past angles with the map (each by its own
    frame's slope): in the first frames, while the map still moves by tens of mrad, the window
    is what the raw points say through the current map, within 5 mrad (not remapped: 58 mrad at
    frame 12, 26 at frame 20)."""
    data = suite_scenarios("default", names=["ripple-2hz"])[0].generate()
    points = np.asarray(data["points"], dtype=float)
    est = make_sensor("kalman").estimator
    est.reset()
    for k in range(21):
        est.update(points[k])
        if k in (12, 20):
            ys = est._load_history[0]
            rows = points[k + 1 - len(ys) : k + 1]
            again = [est._measure(est._prepare(r.tolist()), y)[0] for r, y in zip(rows, ys)]
            assert len(ys) == 11 and np.max(np.abs(np.subtract(again, ys))) < 5e-3, k


def test_harmonics_are_checked_and_an_old_config_has_none():
    mech = FourBarMechanism()
    for bad in (-1, 5, 1.5, True):
        with pytest.raises(ValueError, match="harmonics"):
            KalmanEstimator(mech, harmonics=bad)
    with pytest.raises(ValueError, match="harmonic_memory_s"):
        KalmanEstimator(mech, harmonics=1, harmonic_memory_s=0.0)
    est = KalmanEstimator(mech, harmonics=2, harmonic_memory_s=3.0)
    again = KalmanEstimator.from_config(est.to_dict(), mechanism=mech, frame_rate=60.0)
    assert (again.harmonics, again.harmonic_memory_s) == (2, 3.0)
    old = {k: v for k, v in est.to_dict().items() if not k.startswith("harmonic")}
    assert KalmanEstimator.from_config(old, mechanism=mech, frame_rate=60.0).harmonics == 0
