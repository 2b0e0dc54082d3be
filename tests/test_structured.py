"""The physics-structured learned sensor: kalman + learned correction + closed-form dynamics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vsensor_env import datasets
from vsensor_env.physics.mechanism import FourBarMechanism, uniform_bar
from vsensor_env.physics.motion import Steps
from vsensor_env.sensors import SensorPipeline, make_sensor
from vsensor_env.sensors.structured import (
    INPUTS,
    StructuredEstimator,
    _mlp_forward,
    _module_params,
    _torch_mlp,
    retarget_sensor,
    structured_sensor,
    train_structured,
)
from vsensor_env.uncertainty.tables import paper_test_kwargs

torch.set_num_threads(1)


def _randomise(est: StructuredEstimator, seed: int = 0, scale: float = 0.3) -> None:
    """Random (untrained) weights, a fake std head: every code path gives non-trivial numbers."""
    rng = np.random.default_rng(seed)
    est.params = [(rng.normal(0, scale / np.sqrt(w.shape[0]), w.shape), rng.normal(0, 0.1, b.shape))
                  for w, b in est.params]  # fmt: skip
    n = est.n_features + 4
    widths = (n, *est.std_hidden, 4)
    est.std_params = [(rng.normal(0, 0.3 / np.sqrt(a), (a, b)), np.zeros(b))
                      for a, b in zip(widths[:-1], widths[1:])]  # fmt: skip
    est.std_mean, est.std_scale = np.zeros(n), np.full(n, 3.0)


def _press() -> FourBarMechanism:
    """docs/your_machine.md's second linkage: 0.45 / 0.10 / 0.40 / 0.35 m steel bars."""
    bars = [uniform_bar(length, (0.04, 0.015)) for length in (0.10, 0.40, 0.35)]
    return FourBarMechanism(ground_length=0.45, crank_length=0.10, coupler_length=0.40,
                            rocker_length=0.35, masses=tuple(b[0] for b in bars),
                            inertias=tuple(b[1] for b in bars))  # fmt: skip


@pytest.fixture(scope="module")
def dropout_run():
    unc = {**paper_test_kwargs(), "dropout": {"rate_hz": 2.0, "mean_duration_s": 0.1}}
    return datasets.simulate_dataset(Steps(), seconds=5.0, uncertainty=unc, seed=4,
                                     physics="analytic")  # fmt: skip


def test_numpy_mlp_equals_the_torch_module():
    module = _torch_mlp(7, (5, 6), 3)
    for p in module.parameters():
        torch.nn.init.normal_(p)
    x = np.random.default_rng(1).normal(size=(11, 7))
    with torch.no_grad():
        ref = module(torch.from_numpy(x)).numpy()
    params = _module_params(module)
    np.testing.assert_allclose(_mlp_forward(params, x), ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_mlp_forward(params, x[3]), ref[3], rtol=1e-12, atol=1e-12)


def test_untrained_correction_is_the_kalman_sensor(dropout_run):
    sensor = structured_sensor()
    ref = make_sensor("kalman").predict_dataset(dropout_run)
    np.testing.assert_allclose(sensor.predict_dataset(dropout_run), ref, rtol=0, atol=1e-9)
    # the kalman sensor's start-up window: no estimate before two frames have measured a speed
    assert sensor.kind == "learned" and sensor.causal and sensor.window == 3
    assert not sensor.estimator.supports_std
    with pytest.raises(ValueError, match="uncertainty"):
        sensor.predict_dataset(dropout_run, return_std=True)


@pytest.mark.parametrize("correct", ["state", "forces"])
def test_batch_equals_streaming_through_dropouts_and_refits(dropout_run, correct):
    sensor = structured_sensor(correct=correct, history=20, dense=6, stride=3, hidden=(16,),
                               inputs=INPUTS)  # fmt: skip
    assert list(sensor.estimator.lags) == [0, 1, 2, 3, 4, 5, 6, 9, 12, 15, 18]
    _randomise(sensor.estimator)
    pts = dropout_run["points"]
    assert np.isnan(pts).any()
    batch, bstd = sensor.predict(pts, return_std=True)
    sensor.reset()
    out = [sensor.update(r, return_std=True) for r in pts]
    stream, sstd = np.array([o[0] for o in out]), np.array([o[1] for o in out])
    np.testing.assert_allclose(stream, batch, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sstd, bstd, rtol=1e-9, atol=1e-12)
    ok = np.isfinite(batch).all(1)
    assert ok[sensor.window - 1 :].all() and (bstd[ok] > 0).all()
    kal = make_sensor("kalman").predict(pts)
    assert np.abs(batch[ok] - kal[ok]).max() > 1e-3  # the correction does something
    sensor.reset()
    plain = np.array([sensor.update(r) for r in pts])
    np.testing.assert_array_equal(plain, stream)


def test_file_round_trip_and_retarget(dropout_run, tmp_path):
    sensor = structured_sensor(history=8, hidden=(16,), name="s")
    _randomise(sensor.estimator, seed=3)
    loaded = SensorPipeline.load(sensor.save(tmp_path / "s.pt"))
    assert loaded.estimator.config() == sensor.estimator.config() and loaded.estimator.supports_std
    pts = dropout_run["points"]
    np.testing.assert_array_equal(loaded.predict(pts, return_std=True)[0],
                                  sensor.predict(pts, return_std=True)[0])  # fmt: skip
    # Another linkage: the same networks, its physics head and filter (which calibrates the
    # camera itself: no self-calibration step).
    press = _press()
    other = retarget_sensor(loaded, mechanism=press)
    assert other.mechanism == press and other.estimator._kalman.mechanism == press
    assert other.steps == () and other.estimator.calibrate
    assert [w.tolist() for w, _ in other.estimator.params] == [
        w.tolist() for w, _ in loaded.estimator.params
    ]
    unc = paper_test_kwargs()
    data = datasets.simulate_dataset(Steps(), seconds=3.0, mechanism=press, uncertainty=unc,
                                     physics="analytic")  # fmt: skip
    pred = other.predict_dataset(data)
    assert np.isfinite(pred[other.window - 1 :]).all()
    with pytest.raises(ValueError, match="another mechanism"):
        loaded.predict_dataset(data)


def test_training_lowers_the_force_error_and_calibrates_a_std():
    """A short end-to-end training (force loss through the torch dynamics, auxiliary state
    loss, NLL std head) on 60 s of randomised motion."""
    d2 = datasets.generate(2, seed=5, seconds=60.0, episode_seconds=15.0, physics="analytic",
                           training_law="randomised", progress=False)  # fmt: skip
    sensor = structured_sensor(history=8, hidden=(16,), std_hidden=(8,))
    train_structured(sensor, d2, epochs=6, std_epochs=4, val_fraction=0.25, source="test")
    info = sensor.estimator.training_info
    assert info["val_force_loss"] < info["val_force_loss_filter"]
    assert info["epochs"] <= 6 and sensor.info["trained_on"] == "test"
    assert sensor.estimator.supports_std and len(info["std_calibration"]) == 4
    pred, std = sensor.predict_dataset(d2, return_std=True)
    ok = np.isfinite(pred).all(1)
    z = np.abs(pred[ok] - d2["reactions"][ok]) / std[ok]
    assert 0.4 < (z < 1).mean() < 0.95
    # A fine-tune starts from these weights and input scaling: with lr=0 they stay as they are,
    # where a fresh training starts from the zero correction.
    before = [w.copy() for w, _ in sensor.estimator.params]
    sensor.estimator.x_mean = sensor.estimator.x_mean + 1.0  # not what this data would give
    x_mean = sensor.estimator.x_mean.copy()
    train_structured(sensor, d2, epochs=1, std_epochs=1, val_fraction=0.25, lr=0.0,
                     fine_tune=True)  # fmt: skip
    assert all(np.array_equal(a, w) for a, (w, _) in zip(before, sensor.estimator.params))
    np.testing.assert_array_equal(sensor.estimator.x_mean, x_mean)
    train_structured(sensor, d2, epochs=1, std_epochs=1, val_fraction=0.25, lr=0.0)
    assert not np.abs(sensor.estimator.params[-1][0]).any()


def test_retargeting_to_another_reaction_set_keeps_the_state_correction_only():
    from vsensor_env.physics.slider_crank import SliderCrankMechanism
    from vsensor_env.sensors.structured import StructuredEstimator, _torch_closed_form

    four_bar, slider = FourBarMechanism(), SliderCrankMechanism()
    est = StructuredEstimator(four_bar)
    est.std_params = [(np.zeros((est.n_features + 4, 1)), np.zeros(1))]  # a std head per force
    moved = est.retarget(slider)
    assert moved.n_forces == 3 and moved.force_scale.shape == (3,) and not moved.supports_std
    assert [w.shape for w, _ in moved.params] == [w.shape for w, _ in est.params]
    with pytest.raises(ValueError, match="cannot retarget to a slider-crank"):
        StructuredEstimator(four_bar, correct="forces").retarget(slider)
    with pytest.raises(ValueError, match="needs the mechanism's reactions in torch"):
        _torch_closed_form(slider)
    assert _torch_closed_form(four_bar) is not None


def test_the_correction_sees_the_motion_net_of_the_filters_cyclic_load():
    """Under a load once per revolution (ripple-2hz's law, 3 s) the harmonic filter predicts
    the ripple: the network's speed and acceleration inputs are the filter's minus the load's
    share (``cyclic_load``), so a correction learned on motion without such a load does not
    read the ripple as a transient; batch equals streaming with it."""
    from vsensor_env.apps.benchmark import REV_PER_S
    from vsensor_env.physics.motion import MultiSine
    from vsensor_env.sensors.structured import _ALPHA_S, _OMEGA_S

    law = MultiSine(2.0 * REV_PER_S, (0.25 * REV_PER_S,), (2.0,), (0.0,))
    data = datasets.simulate_dataset(law, seconds=3.0, uncertainty=paper_test_kwargs(), seed=1,
                                     physics="analytic")  # fmt: skip
    sensor = structured_sensor(history=20, dense=6, stride=3, hidden=(16,))
    est = sensor.estimator
    assert est._kalman.harmonics == 1
    _randomise(est, seed=2)
    pts = data["points"]
    run = est._kalman.crank_state_run(pts)
    load = run["cyclic_load"]
    assert np.abs(load[-60:, 1]).max() > 10.0  # the learned load: about 20 rad/s^2 by now
    x = est._run_inputs(pts, False)["x"]
    n_lags = len(est.lags)
    speed, accel = x[:, :n_lags], x[:, n_lags : 2 * n_lags]
    np.testing.assert_allclose(accel[:, 0], (run["state"][:, 2] - load[:, 1]) / _ALPHA_S)
    ripple = run["state"][:, 1] - load[:, 0]
    np.testing.assert_allclose(speed[:, 3], (np.r_[[ripple[0]] * 3, ripple[:-3]] - ripple)
                               / _OMEGA_S, atol=1e-12)  # fmt: skip
    # Net of the load the motion is nearly steady: over the last second the filter's speed
    # spans 3.1 rad/s and its acceleration 39 rad/s^2, the inputs 0.3 and 4 (seed 1).
    assert np.ptp(ripple[-60:]) < 0.2 * np.ptp(run["state"][-60:, 1])
    assert np.ptp(accel[-60:, 0]) * _ALPHA_S < 0.2 * np.ptp(run["state"][-60:, 2])
    batch = sensor.predict(pts)
    sensor.reset()
    stream = np.array([sensor.update(r) for r in pts])
    np.testing.assert_allclose(stream, batch, rtol=0, atol=1e-9)
    # The shipped-file filter (no harmonics) has no load: its inputs are the filter's own.
    plain = StructuredEstimator(FourBarMechanism(), harmonics=0, calibrate=True, window=3)
    assert not plain._kalman.crank_state_run(pts)["cyclic_load"].any()


def test_a_file_from_before_net_of_load_keeps_the_inputs_it_was_trained_on():
    """A harmonic filter's file saved before ``net_of_load`` (no such key in its config) loads
    with the inputs as they were; new sensors and saved configs carry True."""
    from vsensor_env.apps.benchmark import REV_PER_S
    from vsensor_env.physics.motion import MultiSine

    law = MultiSine(2.0 * REV_PER_S, (0.25 * REV_PER_S,), (2.0,), (0.0,))
    data = datasets.simulate_dataset(law, seconds=2.0, uncertainty=paper_test_kwargs(), seed=1,
                                     physics="analytic")  # fmt: skip
    est = structured_sensor(history=20, dense=6, stride=3, hidden=(16,)).estimator
    assert est.net_of_load and est.config()["net_of_load"] is True
    old_config = {k: v for k, v in est.config().items() if k != "net_of_load"}
    old = StructuredEstimator.from_config(old_config, mechanism=est.mechanism, frame_rate=60.0)
    assert old.net_of_load is False and old._kalman.harmonics == 1
    pts = data["points"]
    run = old._kalman.crank_state_run(pts)
    x_old, x_new = old._run_inputs(pts, False)["x"], est._run_inputs(pts, False)["x"]
    n_lags = len(est.lags)
    from vsensor_env.sensors.structured import _ALPHA_S

    np.testing.assert_allclose(x_old[:, n_lags], run["state"][:, 2] / _ALPHA_S)
    assert np.abs(x_new[-30:, n_lags] - x_old[-30:, n_lags]).max() * _ALPHA_S > 5.0
