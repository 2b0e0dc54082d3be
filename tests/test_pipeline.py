"""SensorPipeline: one object (steps + estimator) in one file, batch == streaming, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import zoo
from vsensor_env import datasets
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors import (
    SensorFileError,
    SensorPipeline,
    available_sensors,
    load_sensor,
    make_sensor,
    sensor_from_regressor,
)

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def d3():
    return datasets.generate(3, seed=1, seconds=8.0, progress=False)


@pytest.fixture(scope="module")
def cal_gru(d3):
    """A small self-calibrating GRU sensor trained through the pipeline on a short Dataset 2."""
    d2 = datasets.generate(2, seed=3, seconds=60.0, episode_seconds=20.0, progress=False)
    reg = zoo.make("gru", n_neurons=8, max_epochs=2, batch_size=256, threads=1)
    sensor = sensor_from_regressor(reg, preprocess="self-calibrate", window=10)
    return sensor.fit(d2["points"], d2["reactions"], episode=d2["episode"])


def test_builtin_sensors_are_listed_with_their_kind():
    entries = {e.name: e for e in available_sensors()}
    assert {"multibody", "multibody-cal", "oracle", "oracle-angle"} <= set(entries)
    assert entries["multibody"].kind == "physics" and entries["oracle"].kind == "reference"
    assert all(e.description for e in entries.values())


@pytest.mark.parametrize("name", ["multibody", "multibody-cal"])
def test_physics_sensor_streams_like_its_batch_path(d3, name):
    sensor = make_sensor(name)
    batch = sensor.predict(d3["points"])
    sensor.reset()
    stream = np.array([sensor.update(r) for r in d3["points"]])
    np.testing.assert_allclose(stream, batch, rtol=0, atol=1e-9)


def test_self_calibrating_learned_sensor_streams_like_its_batch_path(cal_gru, d3):
    batch = cal_gru.predict(d3["points"])
    cal_gru.reset()
    stream = np.array([cal_gru.update(r) for r in d3["points"]])
    assert np.isnan(batch[:9]).all() and np.isfinite(batch[9:]).all()
    np.testing.assert_array_equal(stream, batch)


def test_saved_sensor_is_one_file_and_its_name_does_not_matter(cal_gru, d3, tmp_path):
    path = cal_gru.save(tmp_path / "a.pt")
    copy = tmp_path / "renamed-without-suffix"
    copy.write_bytes(path.read_bytes())
    reference = cal_gru.predict(d3["points"])
    for p in (path, copy):
        loaded = SensorPipeline.load(p)
        np.testing.assert_array_equal(loaded.predict(d3["points"]), reference)
    desc = SensorPipeline.load(copy).to_dict()
    assert desc["steps"] == [{"type": "self_calibration", "calibration_frames": [30, 60, 120, 240]}]
    assert desc["estimator"]["type"] == "zoo" and desc["estimator"]["window"] == 10
    assert desc["frame_rate_hz"] == 60.0 and desc["mechanism"] == FourBarMechanism().to_dict()


def test_physics_sensor_round_trips_through_a_file(d3, tmp_path):
    sensor = make_sensor("multibody-cal")
    loaded = SensorPipeline.load(sensor.save(tmp_path / "mb.sensor"))
    np.testing.assert_array_equal(loaded.predict(d3["points"]), sensor.predict(d3["points"]))


def test_runs_are_split_by_episode():
    d2 = datasets.generate(2, seed=5, seconds=6.0, episode_seconds=3.0, progress=False)
    sensor = make_sensor("multibody-cal")
    both = sensor.predict(d2["points"], episode=d2["episode"])
    second = d2["episode"] == 1
    np.testing.assert_array_equal(both[second], sensor.predict(d2["points"][second]))


def test_reference_sensors_read_the_true_crank_state(d3):
    oracle = make_sensor("oracle")
    forces = oracle.predict(d3["points"], crank=d3["crank"])
    half_ptp = np.ptp(d3["reactions"], axis=0) / 2
    assert (np.abs(forces - d3["reactions"]).max(axis=0) / half_ptp < 5e-4).all()
    with pytest.raises(ValueError, match="needs \\['crank'\\]"):
        oracle.predict(d3["points"])
    lagged = make_sensor("oracle-angle").predict(d3["points"], crank=d3["crank"])
    err = np.sqrt(np.mean((lagged[30:] - d3["reactions"][30:]) ** 2, axis=0)) / (2 * half_ptp)
    assert 0.002 < err.max() < 0.03  # the 3 Hz filter's lag alone: about 1 % of the range


def test_corrupt_file_bare_regressor_and_mismatch_get_one_line_errors(cal_gru, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    bare = tmp_path / "bare.pt"
    zoo.save(cal_gru.estimator.regressor, bare)
    path = cal_gru.save(tmp_path / "gru.pt")
    other = FourBarMechanism(ground_length=0.32)
    cases = [
        (lambda: SensorPipeline.load(bad), SensorFileError, "not a readable sensor file"),
        (lambda: load_sensor(bare), SensorFileError, "bare zoo regressor checkpoint, not a"),
        (lambda: SensorPipeline.load(tmp_path), SensorFileError, "is a directory"),
        (lambda: load_sensor(path, mechanism=other), ValueError, "another mechanism.*ground_"),
        (lambda: load_sensor(path, frame_rate=120.0), ValueError, "60 fps but the data is at 120"),
        (lambda: make_sensor("nope"), ValueError, "unknown sensor 'nope'"),
    ]
    for call, kind, match in cases:
        with pytest.raises(kind, match=match) as info:
            call()
        assert "\n" not in str(info.value)


def test_a_regressor_needs_its_preprocessing_said():
    reg = zoo.make("mlp")
    with pytest.raises(ValueError, match="preprocess='auto' must be one of"):
        sensor_from_regressor(reg, preprocess="auto", window=5)
    with pytest.raises(ValueError, match="give window="):
        sensor_from_regressor(reg, preprocess="none")


def test_sequence_trained_gru_sensor_carries_its_state_through_the_pipeline(d3, tmp_path):
    """mode='carry' trains on whole runs (TBPTT) through the steps and streams the same."""
    from vsensor_env.sensors.training import train_sensor

    d2 = datasets.generate(2, seed=3, seconds=90.0, episode_seconds=30.0, progress=False)
    reg = zoo.make("gru", n_neurons=8, max_epochs=2, batch_size=4, threads=1)
    sensor = sensor_from_regressor(reg, preprocess="self-calibrate", mode="carry")
    train_sensor(sensor, d2)
    assert reg.fit_mode_ == "sequences" and sensor.window == reg.burn_in
    batch = sensor.predict_dataset(d3)
    sensor.reset()
    stream = np.array([sensor.update(r) for r in d3["points"]])
    np.testing.assert_array_equal(stream, batch)
    assert np.isnan(batch[: reg.burn_in - 1]).all() and np.isfinite(batch[reg.burn_in :]).all()
    loaded = SensorPipeline.load(sensor.save(tmp_path / "seq.pt"))
    np.testing.assert_array_equal(loaded.predict_dataset(d3), batch)
    with pytest.raises(ValueError, match="trained on whole runs: it runs with mode='carry'"):
        sensor_from_regressor(reg, preprocess="none")


def test_train_sensor_sets_torch_threads_on_purpose_and_shows_progress(d3, capsys):
    """Like `vsensor train`: one torch thread while training (torch's default oversubscribes
    a shared machine: 20 s against 3 s per epoch on 2 cores) and a progress bar; both restored."""
    from vsensor_env.sensors.training import train_sensor

    seen: list[int] = []
    reg = zoo.make("mlp", n_neurons=8, n_layers=1, max_epochs=2)
    sensor = sensor_from_regressor(reg, preprocess="none", window=2)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        reg_fit = reg._train_loop

        def spy(*a, **k):
            seen.append(torch.get_num_threads())
            return reg_fit(*a, **k)

        reg._train_loop = spy
        train_sensor(sensor, d3)
        assert seen == [1] and torch.get_num_threads() == 2
        assert reg.verbose == 0  # the constructor argument comes back as given
        assert "2/2" in capsys.readouterr().err  # tqdm's epoch counter
        seen.clear()
        train_sensor(sensor, d3, threads=None, progress=False)
        assert seen == [2] and capsys.readouterr().err == ""
        with pytest.raises(ValueError, match="threads=0 must be an integer >= 1"):
            train_sensor(sensor, d3, threads=0)
    finally:
        torch.set_num_threads(before)


def test_the_frame_rate_has_one_owner_the_estimator_when_it_has_one():
    from vsensor_env.sensors.kalman import KalmanEstimator

    sensor = make_sensor("kalman", frame_rate=30.0)
    assert sensor.frame_rate == sensor.estimator.frame_rate == 30.0
    # Retargeting rebuilds one thing: a new estimator brings its own frame rate.
    sensor.estimator = KalmanEstimator(FourBarMechanism(), frame_rate=120.0)
    assert sensor.frame_rate == 120.0
    with pytest.raises(ValueError, match="sensor 'kalman' was made for 120 fps"):
        sensor.check_compatible(frame_rate=60.0)
    est = KalmanEstimator(FourBarMechanism(), frame_rate=60.0)
    assert SensorPipeline(est, mechanism=FourBarMechanism()).frame_rate == 60.0
    with pytest.raises(ValueError, match="frame_rate=30.0 Hz contradicts the estimator's 60.0"):
        SensorPipeline(est, mechanism=FourBarMechanism(), frame_rate=30.0)
    with pytest.raises(AttributeError):
        sensor.frame_rate = 60.0  # no second copy to get out of step


def test_a_pipeline_keeps_the_frame_rate_of_an_estimator_without_one(cal_gru):
    est = cal_gru.estimator
    assert getattr(est, "frame_rate", None) is None and cal_gru.frame_rate == 60.0
    with pytest.raises(ValueError, match="frame_rate is required: estimator ZooEstimator"):
        SensorPipeline(est, mechanism=FourBarMechanism())
    with pytest.raises(ValueError, match="frame_rate=-1.0 Hz must be positive"):
        SensorPipeline(est, mechanism=FourBarMechanism(), frame_rate=-1.0)


def test_sensors_are_made_for_the_plant_passed_whole():
    from vsensor_env.machine import Machine

    plant = Machine.default().with_camera(frame_rate=30.0)
    for sensor in (make_sensor("kalman", machine=plant), load_sensor("kalman", machine=plant)):
        assert sensor.mechanism is plant.mechanism and sensor.frame_rate == 30.0
    with pytest.raises(ValueError, match="give machine= or mechanism= / frame_rate=, not both"):
        make_sensor("kalman", machine=plant, frame_rate=30.0)
    with pytest.raises(ValueError, match="made for 60 fps but the request is at 30 fps"):
        load_sensor("paper-model2", machine=plant)
