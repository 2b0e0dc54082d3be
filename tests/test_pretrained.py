"""The pretrained sensors shipped inside the package load and work."""

from __future__ import annotations

import numpy as np
import pytest

from vsensor_env import datasets
from vsensor_env.evaluation.metrics import force_metrics
from vsensor_env.sensors import available_sensors, make_sensor


def test_shipped_paper_model2_loads_and_estimates_dataset3():
    entry = {e.name: e for e in available_sensors()}["paper-model2"]
    assert entry.kind == "learned" and entry.path.is_file()
    assert entry.path.stat().st_size < 1_000_000  # small enough to ship
    sensor = make_sensor("paper-model2")
    assert sensor.window == 5 and not sensor.steps  # the paper's protocol: no preprocessing
    data = datasets.generate(3, progress=False)
    pred = sensor.predict_dataset(data)
    assert np.isnan(pred[:4]).all() and np.isfinite(pred[4:]).all()
    nrmse = [force_metrics(data["reactions"][4:], pred[4:])[f]["nrmse_pct"] for f in
             ("F_xA", "F_yA", "F_xB", "F_yB")]  # fmt: skip
    assert max(nrmse) < 3.0, nrmse  # Model 2 on Dataset 3: about 2 % (README)
    with pytest.raises(ValueError, match="60 fps"):
        make_sensor("paper-model2", frame_rate=30.0)


def test_shipped_structured_sensor_gives_the_dataset3_figures_of_the_docs():
    """The shipped best learned sensor on D3-s0 (Dataset 3 itself), scored as the benchmark
    scores it: the per-force NRMSE docs/learned.md states, to 0.01 %."""
    from pathlib import Path

    from vsensor_env.apps.benchmark import _scored_frames, suite_scenarios

    entry = {e.name: e for e in available_sensors()}["structured"]
    assert entry.kind == "learned" and entry.path.is_file()
    assert entry.path.stat().st_size < 1_000_000
    sensor = make_sensor("structured")
    assert sensor.causal and sensor.estimator.supports_std
    data = suite_scenarios("default", names=["D3-s0"])[0].generate()
    pred, std = sensor.predict_dataset(data, return_std=True)
    ok = _scored_frames(data) & np.isfinite(pred).all(axis=1)
    assert ok.sum() == 870 and (std[ok] > 0).all()
    m = force_metrics(data["reactions"][ok], pred[ok])
    got = [round(m[f]["nrmse_pct"], 2) for f in ("F_xA", "F_yA", "F_xB", "F_yB")]
    docs = Path(__file__).resolve().parents[1] / "docs" / "learned.md"
    row = next(line for line in docs.read_text().splitlines() if line.startswith("| D3-s0 |"))
    stated = [float(v) for v in row.split("|")[2:6]]
    np.testing.assert_allclose(got, stated, rtol=0, atol=0.011)
    # Streaming gives the same forces as the batch path.
    sensor.reset()
    stream = np.array([sensor.update(r) for r in data["points"][:120]])
    np.testing.assert_allclose(stream, pred[:120], rtol=0, atol=1e-9)


def test_shipped_structured_sensor_is_retargeted_by_name_to_another_linkage_and_rate():
    """make_sensor('structured', mechanism=..., frame_rate=...) moves the physics head (and
    filter, self-calibration) to that linkage and the history to that rate; the networks stay."""
    from vsensor_env.physics.mechanism import FourBarMechanism
    from vsensor_env.physics.motion import Steps

    other = FourBarMechanism(ground_length=0.45, crank_length=0.10, coupler_length=0.40,
                             rocker_length=0.35)  # fmt: skip
    base = make_sensor("structured")
    moved = make_sensor("structured", mechanism=other, frame_rate=30.0)
    assert moved.mechanism == other and moved.frame_rate == 30.0
    # the filter (which calibrates the camera itself: no self-calibration step) moves too
    assert moved.estimator.mechanism == other and moved.estimator._kalman.mechanism == other
    assert moved.steps == ()
    assert moved.estimator.history == base.estimator.history // 2  # the same 1.6 s
    for (w0, b0), (w1, b1) in zip(base.estimator.params, moved.estimator.params, strict=True):
        np.testing.assert_array_equal(w0, w1)
        np.testing.assert_array_equal(b0, b1)
    data = datasets.simulate_dataset(Steps(), seconds=6.0, mechanism=other,
                                     env_kwargs={"frame_rate": 30.0})  # fmt: skip
    pred = moved.predict_dataset(data)
    ok = np.isfinite(pred).all(axis=1)
    ok[:30] = False
    worst = max(force_metrics(data["reactions"][ok], pred[ok])[f]["nrmse_pct"]
                for f in ("F_xA", "F_yA", "F_xB", "F_yB"))  # fmt: skip
    assert worst < 2.0, worst
    with pytest.raises(ValueError, match="no options"):
        make_sensor("structured", cutoff_hz=3.0)


def test_shipped_structured_sensor_takes_the_cameras_exposure_for_its_filter(tmp_path):
    """exposure_s goes to its Kalman filter (the motion-blur model), the networks stay, and it
    survives a save/load; the shipped file itself has none."""
    from vsensor_env.sensors import SensorPipeline

    plain = make_sensor("structured")
    assert plain.estimator.config()["exposure_s"] == 0.0
    blurred = make_sensor("structured", exposure_s=1 / 120)
    assert blurred.estimator._kalman.exposure_s == pytest.approx(1 / 120)
    for (w0, _), (w1, _) in zip(plain.estimator.params, blurred.estimator.params, strict=True):
        np.testing.assert_array_equal(w0, w1)
    again = SensorPipeline.load(blurred.save(tmp_path / "s.pt"))
    assert again.estimator.exposure_s == pytest.approx(1 / 120)
    with pytest.raises(ValueError, match="exposure_s"):
        make_sensor("structured", exposure_s=1.0)  # longer than a 60 fps frame


def test_shipped_structured_sensor_runs_the_cyclic_load_filter_net_of_the_load():
    """The shipped networks were trained on a filter without the cyclic load; the built-in
    sensor runs them on ``kalman``'s harmonic filter, reading its motion net of the learned
    load. Under a cyclic load that halves the error against the file's own filter; a file
    whose networks were trained on a harmonic filter keeps its filter and inputs."""
    from vsensor_env.apps.benchmark import REV_PER_S
    from vsensor_env.evaluation.metrics import score_estimates
    from vsensor_env.physics.motion import MultiSine
    from vsensor_env.sensors import SensorPipeline
    from vsensor_env.sensors.structured import StructuredEstimator, with_joint_calibration
    from vsensor_env.uncertainty.tables import paper_test_kwargs

    sensor = make_sensor("structured")
    est = sensor.estimator
    assert est._kalman.harmonics == 1 and est.net_of_load
    file_filter = SensorPipeline(
        StructuredEstimator.from_config({**est.config(), "harmonics": 0}, mechanism=est.mechanism,
                                        frame_rate=60.0, state=est.state()),
        mechanism=sensor.mechanism, frame_rate=60.0,
    )  # fmt: skip
    law = MultiSine(2.0 * REV_PER_S, (0.25 * REV_PER_S,), (2.0,), (0.0,))
    data = datasets.simulate_dataset(law, seconds=6.0, uncertainty=paper_test_kwargs(), seed=3,
                                     physics="analytic")  # fmt: skip
    worst = [
        score_estimates(data["reactions"], s.predict_dataset(data))["worst_nrmse_pct"]
        for s in (sensor, file_filter)
    ]
    assert worst[0] < 0.5 * worst[1], worst  # 1.81 against 5.50 % (seed 3)
    # A file trained on a harmonic filter (here: two harmonics, inputs as they are) keeps both.
    own = StructuredEstimator.from_config(
        {**est.config(), "harmonics": 2, "net_of_load": False, "calibrate": False},
        mechanism=est.mechanism, frame_rate=60.0, state=est.state(),
    )  # fmt: skip
    kept = with_joint_calibration(SensorPipeline(own, mechanism=est.mechanism, frame_rate=60.0))
    assert kept.estimator._kalman.harmonics == 2 and not kept.estimator.net_of_load
    assert kept.estimator.calibrate
