"""Physics sensors built by name for the slider-crank, on a short Dataset-3-like run."""

from __future__ import annotations

import numpy as np
import pytest

from vsensor_env.datasets.generation import generate
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.slider_crank import SliderCrankMechanism
from vsensor_env.sensors.registry import make_sensor

MECH = SliderCrankMechanism()


@pytest.fixture(scope="module")
def d3():
    return generate(3, seed=0, seconds=6.0, mechanism=MECH, progress=False)


def _nrmse(pred, true):
    return np.sqrt(np.nanmean((pred - true) ** 2, 0)) / np.ptp(true, 0) * 100


@pytest.mark.parametrize("name, worst", [("kalman", 1.5), ("multibody", 4.0)])
def test_sensors_by_name_estimate_the_three_reactions(d3, name, worst):
    sensor = make_sensor(name, mechanism=MECH, frame_rate=60.0)
    pred, std = sensor.predict_dataset(d3, return_std=True)
    assert pred.shape == d3["reactions"].shape == (360, 3)
    assert _nrmse(pred, d3["reactions"]).max() < worst
    ok = np.isfinite(std).all(1)
    assert ok.mean() > 0.9 and (std[ok] > 0).all()
    # Streaming gives the batch's numbers.
    sensor.reset()
    rows = np.array([sensor.update(p) for p in d3["points"][:40]])
    np.testing.assert_allclose(rows, pred[:40], rtol=1e-9, atol=1e-9, equal_nan=True)


def test_a_four_bar_sensor_refuses_slider_crank_data(d3):
    sensor = make_sensor("kalman", mechanism=FourBarMechanism(), frame_rate=60.0)
    with pytest.raises(ValueError, match="type"):
        sensor.predict_dataset(d3)


def test_a_learned_sensor_trains_on_slider_crank_data(d3, tmp_path):
    import zoo
    from vsensor_env.sensors.pipeline import SensorPipeline
    from vsensor_env.sensors.registry import sensor_from_regressor
    from vsensor_env.sensors.training import train_sensor

    reg = zoo.make("mlp", n_layers=2, n_neurons=16, max_epochs=3, threads=1)
    sensor = sensor_from_regressor(reg, preprocess="none", mechanism=MECH, window=5)
    train_sensor(sensor, d3, source="test")
    assert reg.n_outputs_ == 3  # learned from the mechanism's reactions
    pred = sensor.predict_dataset(d3)
    assert pred.shape == (360, 3) and np.isfinite(pred[4:]).all()
    same = SensorPipeline.load(sensor.save(tmp_path / "m.pt"))
    np.testing.assert_array_equal(same.predict_dataset(d3), pred)
    with pytest.raises(ValueError, match="estimates 3 forces but the four-bar has 4"):
        sensor_from_regressor(reg, preprocess="none", mechanism=FourBarMechanism())


def test_a_carried_gru_trains_on_slider_crank_runs(d3):
    import zoo
    from vsensor_env.sensors.registry import sensor_from_regressor
    from vsensor_env.sensors.training import train_sensor

    reg = zoo.make("gru", n_neurons=8, burn_in=10, max_epochs=2, threads=1)
    sensor = sensor_from_regressor(reg, preprocess="none", mechanism=MECH, mode="carry")
    train_sensor(sensor, d3, source="test")
    assert reg.n_outputs_ == 3
    pred = sensor.predict_dataset(d3)
    assert pred.shape == (360, 3) and np.isfinite(pred[10:]).all()


def test_cli_train_reports_its_test_episodes_with_the_slider_cranks_forces(tmp_path, capsys):
    from vsensor_env.cli import main
    from vsensor_env.datasets import save

    data = generate(2, seed=0, seconds=12, episode_seconds=4, mechanism=SliderCrankMechanism(),
                    progress=False)  # fmt: skip
    save(tmp_path / "d2.npz", data)
    args = ["train", "--data", str(tmp_path / "d2.npz"), "--out", str(tmp_path / "s.pt"),
            "--max-epochs", "2", "--test-fraction", "0.34", "--quiet"]  # fmt: skip
    assert main(args) == 0
    line = [t for t in capsys.readouterr().out.splitlines() if t.startswith("test (")][0]
    assert "F_N" in line and "F_xB" not in line
