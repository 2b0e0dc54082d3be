"""VirtualForceSensor: online estimates equal the sensor's batch predictions, state is carried
and reset, and the wrapper works inside sync and async vector envs."""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import numpy as np
import pytest
import torch

import vsensor_env  # noqa: F401  (registers FourBarVision-v0)
import zoo
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import REV_PER_S
from vsensor_env.sensors import (
    SensorPipeline,
    VirtualForceSensor,
    make_sensor,
    sensor_from_regressor,
)
from vsensor_env.sensors.learned import ZooEstimator

WINDOW = 5
KEY = "reactions_estimate"


def _windows(points: np.ndarray, window: int) -> np.ndarray:
    """(n, 4) -> (n - window + 1, window, 4), window k ends at frame k + window - 1."""
    view = np.lib.stride_tricks.sliding_window_view(points, window, axis=0)
    return np.ascontiguousarray(view.transpose(0, 2, 1))


def _run(env: gym.Env, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (steps + 1, 4) and estimates (steps + 1, 4) of one seeded episode."""
    obs, info = env.reset(seed=seed)
    pts, est = [info["points"]], [info[KEY]]
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs, _, _, _, info = env.step(rng.uniform(-0.2, 0.8, 1).astype(np.float32))
        pts.append(info["points"])
        est.append(info[KEY])
    return np.array(pts), np.array(est)


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    env = gym.make("FourBarVision-v0")
    obs, info = env.reset(seed=123)
    pts, forces = [], []
    for k in range(240):
        speed = (1.5 + np.sin(k / 20.0)) * REV_PER_S
        obs, _, _, _, info = env.step(env.unwrapped.action_for_speed(speed))
        pts.append(info["points"])
        forces.append(info["reactions"])
    X = _windows(np.array(pts), WINDOW)
    return X, np.array(forces)[WINDOW - 1 :]


@pytest.fixture(scope="module")
def mlp(data):
    X, y = data
    torch.set_num_threads(1)
    return zoo.make("mlp", n_layers=2, n_neurons=16, max_epochs=3, batch_size=64).fit(X, y)


@pytest.fixture(scope="module")
def gru(data):
    X, y = data
    torch.set_num_threads(1)
    return zoo.make("gru", n_neurons=8, max_epochs=3, batch_size=64).fit(X, y)


def _sensor(model, **kwargs) -> SensorPipeline:
    return sensor_from_regressor(model, preprocess="none", **kwargs)


def test_window_model_streaming_equals_batch_predictions(mlp):
    sensor = _sensor(mlp)
    env = VirtualForceSensor(gym.make("FourBarVision-v0"), sensor=sensor)
    pts, est = _run(env, 40, seed=1)
    assert np.isnan(est[: WINDOW - 1]).all()  # no padding: NaN until the window is full
    # The sensor reads info["points"]; its batch path on the same frames is identical.
    np.testing.assert_array_equal(est, sensor.predict(pts))
    batch = mlp.predict(_windows(pts, WINDOW))  # and it is the regressor's prediction
    np.testing.assert_allclose(est[WINDOW - 1 :], batch, rtol=1e-4, atol=1e-3)


def test_gru_carries_its_hidden_state(gru):
    env = VirtualForceSensor(gym.make("FourBarVision-v0"), sensor=_sensor(gru, mode="carry"))
    pts, est = _run(env, 30, seed=2)
    assert np.isnan(est[: WINDOW - 1]).all()
    # The first estimate is exactly predict() on the first window (zero initial state) ...
    np.testing.assert_allclose(est[WINDOW - 1], gru.predict(pts[None, :WINDOW])[0], atol=1e-3)
    # ... and later ones are the GRU run over the whole prefix since reset, not over a window.
    xs = torch.from_numpy(gru.x_scaler_.transform(pts).astype(np.float32))[None]
    with torch.inference_mode():
        out, _ = gru.module_.gru(xs)
        full = gru.y_scaler_.inverse_transform(gru.module_.head(out[0]).numpy())
    np.testing.assert_allclose(est[WINDOW - 1 :], full[WINDOW - 1 :], rtol=1e-4, atol=1e-3)
    windowed = gru.predict(_windows(pts, WINDOW))
    assert np.abs(est[-1] - windowed[-1]).max() > 1e-3  # carrying differs from re-windowing
    sensor = _sensor(gru, mode="carry")
    np.testing.assert_array_equal(est, sensor.predict(pts))


def test_gru_window_mode_equals_batch_predictions(gru):
    env = VirtualForceSensor(gym.make("FourBarVision-v0"), sensor=_sensor(gru))
    pts, est = _run(env, 20, seed=3)
    np.testing.assert_allclose(est[WINDOW - 1 :], gru.predict(_windows(pts, WINDOW)), atol=1e-3)


@pytest.mark.parametrize("name", ["mlp", "gru"])
def test_reset_clears_the_streaming_state(name, request):
    sensor = _sensor(request.getfixturevalue(name), mode="carry" if name == "gru" else "window")
    env = VirtualForceSensor(gym.make("FourBarVision-v0"), sensor=sensor)
    _run(env, 25, seed=7)  # leave state behind
    _, again = _run(env, 12, seed=4)
    _, fresh = _run(VirtualForceSensor(gym.make("FourBarVision-v0"), sensor=sensor), 12, 4)
    assert np.isnan(again[: WINDOW - 1]).all()
    np.testing.assert_array_equal(again, fresh)


def test_lost_marker_gives_nan_and_restarts_the_window(mlp, gru):
    rows = np.random.default_rng(0).normal(50.0, 30.0, (12, 4))
    rows[6, 2] = np.nan
    for est in (ZooEstimator(mlp), ZooEstimator(gru, mode="carry")):
        out = np.array([est.update(r) for r in rows])
        finite = np.isfinite(out).all(axis=1)
        # frames 4, 5 valid; 6 lost; 7..10 refill the window; 11 valid again
        assert finite.tolist() == [False] * 4 + [True, True] + [False] * 5 + [True]
        np.testing.assert_array_equal(out, est.predict_run(rows))


def test_add_to_obs_points_and_dict_modes(mlp):
    env = VirtualForceSensor(gym.make("FourBarVision-v0"), sensor=_sensor(mlp), add_to_obs=True)
    assert env.observation_space.shape == (8,)
    obs, info = env.reset(seed=0)
    assert obs.shape == (8,) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[4:], 0.0)  # NaN estimate -> obs_fill in the obs only
    assert np.isnan(info[KEY]).all()
    for _ in range(WINDOW):
        obs, _, _, _, info = env.step(np.zeros(1, np.float32))
    np.testing.assert_allclose(obs[4:], info[KEY], rtol=1e-6)
    assert env.observation_space.contains(obs)

    denv = VirtualForceSensor(
        gym.make("FourBarVision-v0", obs_mode="dict", width=448, height=240),
        sensor=_sensor(mlp),
        add_to_obs=True,
    )
    assert set(denv.observation_space.spaces) == {"points", "pixels", KEY}
    obs, _ = denv.reset(seed=0)
    assert denv.observation_space.contains(obs)


def test_pixels_mode_reads_the_tracked_points():
    env = VirtualForceSensor(
        gym.make("FourBarVision-v0", obs_mode="pixels", width=448, height=240),
        sensor="multibody",
        add_to_obs=True,
    )
    assert set(env.observation_space.spaces) == {"pixels", KEY}
    pts, est = _run(env, 10, seed=5)
    expected = make_sensor("multibody").predict(pts)
    np.testing.assert_allclose(est, expected, rtol=1e-9, atol=1e-9)


def test_multibody_sensor_streams_like_its_batch_path():
    env = VirtualForceSensor(gym.make("FourBarVision-v0"), estimator="multibody")  # old name
    pts, est = _run(env, 60, seed=6)
    expected = make_sensor("multibody").predict(pts)
    np.testing.assert_allclose(est, expected, rtol=0, atol=1e-9)  # lfilter vs its recursion
    # A sensor object is used too (and deep-copied, so it is not consumed).
    sensor = make_sensor("multibody-cal")
    _, est2 = _run(VirtualForceSensor(gym.make("FourBarVision-v0"), sensor=sensor), 60, 6)
    np.testing.assert_allclose(est2, sensor.predict(pts), rtol=0, atol=1e-9)
    assert sensor._count == 0


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_with_partial_and_with_a_sensor_file(mode, gru, tmp_path):
    sensor = _sensor(gru, mode="carry")
    path = sensor.save(tmp_path / "gru.sensor")
    single = VirtualForceSensor(gym.make("FourBarVision-v0"), sensor=sensor)
    refs = [_run(single, 8, seed=s)[1] for s in (10, 11)]
    for wrapper in (
        partial(VirtualForceSensor, sensor=sensor),
        partial(VirtualForceSensor, sensor=str(path)),
    ):
        envs = gym.make_vec(
            "FourBarVision-v0", num_envs=2, vectorization_mode=mode, wrappers=[wrapper]
        )
        try:
            _, info = envs.reset(seed=[10, 11])
            est = [info[KEY]]
            rngs = [np.random.default_rng(s) for s in (10, 11)]
            for _ in range(8):
                act = np.stack([r.uniform(-0.2, 0.8, 1) for r in rngs]).astype(np.float32)
                _, _, _, _, info = envs.step(act)
                est.append(info[KEY])
        finally:
            envs.close()
        est = np.array(est)  # (steps + 1, env, 4)
        for i in range(2):
            np.testing.assert_array_equal(est[:, i], refs[i])


def test_bad_arguments_raise_clear_errors(mlp, tmp_path):
    env = gym.make("FourBarVision-v0")
    with pytest.raises(ValueError, match="give sensor="):
        VirtualForceSensor(env)
    with pytest.raises(ValueError, match="not a sensor: a bare regressor"):
        VirtualForceSensor(env, sensor=mlp)
    with pytest.raises(FileNotFoundError, match="neither a file nor a built-in"):
        VirtualForceSensor(env, sensor=tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="made for 60 fps but this env is at 30 fps"):
        VirtualForceSensor(gym.make("FourBarVision-v0", frame_rate=30.0), sensor=_sensor(mlp))
    other = FourBarMechanism(crank_length=0.07)
    with pytest.raises(ValueError, match="another mechanism than this env.*crank_length"):
        VirtualForceSensor(gym.make("FourBarVision-v0", mechanism=other), sensor=_sensor(mlp))
    with pytest.raises(ValueError, match="4 values"):
        ZooEstimator(mlp).update(np.zeros(3))


@pytest.mark.parametrize("name", ["kalman", "multibody-cal"])
def test_std_goes_into_info_like_the_batch_std(name):
    env = VirtualForceSensor(gym.make("FourBarVisionPaper-v0"), sensor=name)
    obs, info = env.reset(seed=7)
    pts, est, std = [info["points"]], [info[KEY]], [info["reactions_std"]]
    for _ in range(80):
        obs, _, _, _, info = env.step(np.array([2.0 * REV_PER_S], dtype=np.float32))
        pts.append(info["points"])
        est.append(info[KEY])
        std.append(info["reactions_std"])
    forces, expected = make_sensor(name).predict(np.array(pts), return_std=True)
    np.testing.assert_allclose(np.array(est), forces, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.array(std), expected, rtol=1e-7, atol=1e-9)
    assert np.isfinite(std[-1]).all() and (np.array(std[-1]) > 0).all()
    # A sensor without std leaves the key out; std_key=None turns it off.
    env = VirtualForceSensor(gym.make("FourBarVision-v0"), sensor="paper-model2")
    assert "reactions_std" not in env.reset(seed=0)[1]
    env = VirtualForceSensor(gym.make("FourBarVision-v0"), sensor=name, std_key=None)
    assert "reactions_std" not in env.reset(seed=0)[1]
