"""The multibody virtual sensor, alone and after the camera self-calibration step."""

from __future__ import annotations

import numpy as np
import pytest

from vsensor_env.evaluation.metrics import FORCE_NAMES, force_metrics
from vsensor_env.measurement.chain import calibrate_mm_per_px, px_to_points_mm, stack_px
from vsensor_env.measurement.self_calibration import fit_plane_calibration
from vsensor_env.physics.dynamics import inverse_dynamics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import MultiSine, Steps
from vsensor_env.physics.simulation import simulate_law
from vsensor_env.sensors.multibody import MultibodySensor
from vsensor_env.sensors.pipeline import SelfCalibration, SensorPipeline
from vsensor_env.vision.camera import STANDARD_POSE, OrthographicCamera

MECH = FourBarMechanism()
#: The paper's Table 5 camera deviations (mm, deg) and crank-length error [m].
TABLE5 = dict(dXc=-809.8, dYc=-388.9, dZc=915.1, droll=4.6, dXt=76.8, dZt=-281.3)
TABLE5_DL = -0.34e-3
SKIP = 30  # frames of filter start-up left out of the accuracy checks


def _sensor(calibrate: bool, frames=(30, 60, 120, 240)) -> SensorPipeline:
    """multibody or multibody-cal (the self-calibration step, refitting after ``frames``)."""
    steps = (SelfCalibration(MECH, calibration_frames=frames),) if calibrate else ()
    return SensorPipeline(MultibodySensor(MECH), mechanism=MECH, frame_rate=60.0, steps=steps)


@pytest.fixture(scope="module")
def run():
    """6 s of the paper's step test law (three speed levels), simulated once."""
    law = Steps(levels=tuple(2 * np.pi * v for v in (1.0, 2.5, 1.5)), hold=1.2, transition=0.9)
    return simulate_law(law, 6.0, mechanism=MECH)


def _exact_points(run):
    return 1000.0 * np.hstack([run["p1"], run["p2"]])


def _camera_points(run, seed=0, noise_px=2.0):
    cam = OrthographicCamera(STANDARD_POSE.offset(**TABLE5))
    proj = cam.plane_projection(MECH)
    scale = calibrate_mm_per_px(proj, MECH, MECH.crank_length + TABLE5_DL)
    px = stack_px(proj.joints(*run["p1"].T, *run["p2"].T))
    px = px + np.random.default_rng(seed).normal(0.0, noise_px, px.shape)
    return px_to_points_mm(px, scale)


def test_noise_free_points_match_ground_truth(run):
    pts = _exact_points(run)
    ref = run["reactions"][SKIP:]
    # Default filter: the remaining error is the filter lag during speed changes.
    m = force_metrics(ref, MultibodySensor(MECH).predict_run(pts)[SKIP:])
    for f in FORCE_NAMES:
        assert m[f]["nrmse_pct"] < 2.0, (f, m[f])
        assert m[f]["r2"] > 0.99
    # A wide filter leaves only the differencing error: the dynamics chain itself is exact.
    wide = MultibodySensor(MECH, cutoff_hz=25.0).predict_run(pts)[SKIP:]
    m = force_metrics(ref, wide)
    assert max(m[f]["nrmse_pct"] for f in FORCE_NAMES) < 0.4, m


def test_crank_state_of_a_steady_crank():
    # 1.5 rev/s from angle 0.3 rad: exact speed after start-up, zero acceleration.
    w = 3 * np.pi
    t = np.arange(120) / 60.0
    th = 0.3 + w * t
    pts = np.stack([80 * np.cos(th), 80 * np.sin(th), 0 * th, 0 * th], axis=1)
    state = MultibodySensor(MECH).crank_state(pts)
    np.testing.assert_allclose(state[:, 0], th, atol=1e-9)  # unwrapped, not lagged
    np.testing.assert_allclose(state[1:, 1], w, rtol=1e-9)  # filter starts at rest on w
    np.testing.assert_allclose(state[:, 2], 0.0, atol=1e-6)
    assert state[0, 1] == 0.0  # frame 0 has no history


@pytest.mark.parametrize("self_calibrate", [False, True])
def test_streaming_equals_batch(run, self_calibrate):
    pts = _camera_points(run)[:300].copy()
    pts[100:103] = np.nan  # lost markers are bridged the same way, and reported as NaN
    sensor = _sensor(self_calibrate, (20, 50))
    batch = sensor.predict(pts)
    sensor.reset()
    stream = np.array([sensor.update(row) for row in pts])
    assert np.isnan(batch[100:103]).all()
    assert np.isfinite(np.delete(batch, [100, 101, 102], axis=0)).all()
    np.testing.assert_allclose(stream, batch, rtol=1e-9, atol=1e-9, equal_nan=True)


def test_sensor_is_causal(run):
    pts = _camera_points(run)[:200]
    changed = pts.copy()
    changed[150:] += 5.0
    for cal in (False, True):
        sensor = _sensor(cal, (40, 100))
        a, b = sensor.predict(pts), sensor.predict(changed)
        np.testing.assert_array_equal(a[:150], b[:150])
        assert not np.allclose(a[150:], b[150:])


def test_calibration_recovers_a_known_affine_map(run):
    true = _exact_points(run)[:240]
    m = np.array([[0.97, 0.06], [-0.05, 1.02]])
    t = np.array([1.5, -2.0])
    measured = np.hstack([true[:, :2] @ m.T + t, true[:, 2:] @ m.T + t])
    cal = fit_plane_calibration(measured, MECH)
    np.testing.assert_allclose(cal.matrix, m, atol=1e-5)
    np.testing.assert_allclose(cal.offset, t, atol=1e-3)
    # pymunk joints sit within about 0.01 mm of the ideal linkage.
    np.testing.assert_allclose(cal.to_mechanism(measured), true, atol=0.01)
    # Per-episode mapping: each episode gets its own map (the last map of each run here).
    both = np.vstack([measured, true])
    episode = np.repeat([0, 1], 240)
    runs = _sensor(True, (60, 120)).training_runs(both, np.zeros((480, 4)), episode=episode)
    assert [k0 for _, _, k0 in runs] == [0, 59, 119, 0, 59, 119]
    np.testing.assert_allclose(runs[2][0][120:], true[120:], atol=0.01)
    np.testing.assert_allclose(runs[5][0][120:], true[120:], atol=0.01)


def test_self_calibration_removes_the_camera_error(run):
    pts = _camera_points(run, seed=1)
    ref = run["reactions"][SKIP:]
    plain = force_metrics(ref, MultibodySensor(MECH).predict_run(pts)[SKIP:])
    calib = force_metrics(ref, _sensor(True).predict(pts)[SKIP:])
    # Measured on this run: about 2.2 % -> 1.6 % mean NRMSE.
    assert calib["mean"]["nrmse_pct"] < 0.85 * plain["mean"]["nrmse_pct"], (plain, calib)
    roll = fit_plane_calibration(pts[:240], MECH).roll_deg
    assert abs(roll) > 1.0  # the Table 5 roll is visible to the fit


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"cutoff_hz": 30.0}, "Nyquist"),
        ({"cutoff_hz": -1.0}, "cutoff_hz"),
        ({"order": 0}, "order"),
        ({"frame_rate": 0.0}, "frame_rate"),
    ],
)
def test_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MultibodySensor(MECH, **kwargs)
    with pytest.raises(ValueError, match="calibration_frames"):
        SelfCalibration(MECH, calibration_frames=(60, 30))


def test_bad_points():
    sensor = MultibodySensor(MECH)
    with pytest.raises(ValueError, match="shape"):
        sensor.predict_run(np.zeros((10, 3)))
    with pytest.raises(ValueError, match="4 values"):
        sensor.update([1.0, 2.0])
    with pytest.raises(ValueError, match="at least 8"):
        fit_plane_calibration(np.full((20, 4), np.nan), MECH)


def test_frames_without_a_measured_crank_get_nan_forces_batch_and_streaming():
    d = simulate_law(MultiSine.random(4), 2.0)
    pts = np.hstack([d["p1"], d["p2"]]) * 1000.0
    pts[:3] = np.nan  # nothing seen yet
    pts[50:55, :2] = np.nan  # P1 lost for a few frames
    for cal in (False, True):
        sensor = _sensor(cal)
        batch = sensor.predict(pts)
        sensor.reset()
        stream = np.array([sensor.update(row) for row in pts])
        np.testing.assert_array_equal(np.isnan(batch), np.isnan(stream))
        assert np.isnan(batch[:3]).all() and np.isnan(batch[50:55]).all()
        assert np.isfinite(batch[3:50]).all() and np.isfinite(batch[55:]).all()
        np.testing.assert_allclose(batch[55:], stream[55:], atol=1e-9)


# --------------------------------------------------------------------- uncertainty (issue 18)
def _p1_points(theta, rng, sigma_mm):
    """P1 (on the crank circle) with noise on P1 and P0, P2 lost: the raw angle's noise."""
    a = 1000.0 * MECH.crank_length
    p1 = a * np.stack([np.cos(theta), np.sin(theta)], 1)
    p1 += rng.normal(0, sigma_mm, p1.shape) - rng.normal(0, sigma_mm, p1.shape)
    return np.hstack([p1, np.full_like(p1, np.nan)])


def test_noise_part_of_the_error_model_is_exact_at_constant_speed():
    """White angle noise through the linear filter chain: the state errors' covariance is
    s2 N, s2 measured from the data; the forces' std from it covers as a Gaussian."""
    n, speed, sigma = 6000, 14.0, 1.2
    theta = 0.4 + speed * np.arange(n) / 60.0
    pts = _p1_points(theta, np.random.default_rng(10), sigma)
    sensor = MultibodySensor(MECH)
    err = (sensor.crank_state(pts) - np.stack([theta, np.full(n, speed), np.zeros(n)], 1))[SKIP:]
    s2, _, _ = sensor._std_features(pts, sensor.crank_state(pts))
    true_var = 2 * sigma**2 / (1000.0 * MECH.crank_length) ** 2  # tangential, P1 and P0
    assert s2[-1] == pytest.approx(true_var, rel=0.05)
    n00, n01, n02, n11, n12, n22 = sensor._gains["N"]
    model = s2[-1] * np.array([[n00, n01, n02], [n01, n11, n12], [n02, n12, n22]])
    np.testing.assert_allclose(np.cov(err.T), model, rtol=0.1)
    truth = inverse_dynamics(MECH, theta, np.full(n, speed), np.zeros(n)).reactions
    # The noise part alone (the lag terms, here only noise, are off):
    noise_only = MultibodySensor(MECH, error_model={"speed_lag_scale": 0, "accel_lag_scale": 0})
    forces, std = noise_only.predict_run(pts, return_std=True)
    z = np.abs(forces - truth)[SKIP:] / std[SKIP:]
    assert np.all(np.abs((z <= 1).mean(0) - 0.683) < 0.04), (z <= 1).mean(0)
    assert np.all(np.abs((z <= 2).mean(0) - 0.954) < 0.02), (z <= 2).mean(0)


def test_lag_part_is_the_filter_group_delay():
    """On a steady ramp the speed lags by the filter's group delay times the acceleration."""
    n, alpha = 600, 8.0
    t = np.arange(n) / 60.0
    theta = 5.0 * t + 0.5 * alpha * t * t
    pts = _p1_points(theta, np.random.default_rng(11), 0.0)
    sensor = MultibodySensor(MECH)
    lag = (5.0 + alpha * t - sensor.crank_state(pts)[:, 1])[200:]
    assert np.allclose(lag / alpha, sensor._gains["delay_s"], rtol=0.02), lag.mean() / alpha


def test_std_batch_equals_streaming_and_is_saved(tmp_path):
    d = simulate_law(MultiSine.random(4), 3.0)
    pts = _camera_points({"p1": d["p1"], "p2": d["p2"]})
    pts[50:55, :2] = np.nan  # P1 lost: no force, no std
    for cal in (False, True):
        sensor = _sensor(cal)
        forces, std = sensor.predict(pts, return_std=True)
        sensor.reset()
        out = [sensor.update(row, return_std=True) for row in pts]
        np.testing.assert_allclose(np.array([o[0] for o in out]), forces, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.array([o[1] for o in out]), std, rtol=1e-7, atol=1e-12)
        assert np.isnan(std[0]).all() and np.isnan(std[50:55]).all()
        assert np.isfinite(std[1:50]).all() and (std[1:50] > 0).all()
    sensor = _sensor(True)
    sensor.estimator.error_model["speed_lag_scale"] = 2.5
    back = SensorPipeline.load(sensor.save(tmp_path / "mb.pt"))
    assert back.estimator.error_model == sensor.estimator.error_model
    assert back.estimator.supports_std
    plain = MultibodySensor(MECH, error_model=None)
    assert not plain.supports_std
    with pytest.raises(ValueError, match="error model"):
        plain.predict_run(pts, return_std=True)
    with pytest.raises(ValueError, match="unknown keys"):
        MultibodySensor(MECH, error_model={"noise": 1.0})


def test_fit_runs_fits_the_lag_scales_through_the_pipeline(run):
    """Fitting on the step law through the self-calibration: the lag scales move to where
    the data put them and the std then covers the error."""
    pts = _camera_points(run, seed=3)
    sensor = _sensor(True)
    sensor.estimator.error_model.update(speed_lag_scale=50.0, accel_lag_scale=50.0)
    sensor.fit(pts, run["reactions"])
    em = sensor.estimator.error_model
    assert em["noise_scale"] == 1.0 and em["speed_lag_scale"] < 5.0, em
    forces, std = sensor.predict(pts, return_std=True)
    z = (np.abs(forces - run["reactions"]) / std)[SKIP:]
    assert np.all(((z <= 2).mean(0) > 0.88) & ((z <= 2).mean(0) < 0.99)), (z <= 2).mean(0)
