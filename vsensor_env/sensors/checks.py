"""The sensor contract: checks any sensor must pass, in the style of scikit-learn's
``check_estimator`` / ``parametrize_with_checks``.

A sensor (:class:`~vsensor_env.sensors.pipeline.SensorPipeline`) of any kind, on any linkage:

* :func:`check_output_shape`: one row of the mechanism's reactions per frame;
* :func:`check_batch_equals_streaming`: :meth:`update` frame by frame gives :meth:`predict`'s
  numbers (a causal sensor), or refuses with a one-line error (an offline one);
* :func:`check_save_load`: the file it writes loads back to the same predictions, exactly;
* :func:`check_std`: with ``supports_std`` a std of the forces' shape, positive and finite on
  (nearly) every estimated frame (NaN only where the sensor has no uncertainty yet); without
  it a clear refusal;
* :func:`check_lost_markers`: a gap of lost markers (NaN points) gives NaN or finite forces,
  never an error, the frames before it unchanged (causal) and estimates again after it;
* :func:`check_config_round_trip`: the estimator rebuilt from its ``config()`` and ``state()``
  predicts the same, and ``to_dict()`` is JSON;
* :func:`check_mechanism_mismatch`: data of another mechanism is refused with a one-line error.

``data`` is a dataset dict (:func:`vsensor_env.datasets.generate`) of one episode recorded on
the sensor's mechanism; ``other`` is another linkage. Use::

    @pytest.mark.parametrize("check", SENSOR_CHECKS, ids=lambda c: c.__name__)
    def test_my_sensor(check, tmp_path):
        check(my_sensor, data, other=FourBarMechanism(ground_length=0.31), tmp_path=tmp_path)
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env.sensors.pipeline import SensorPipeline

__all__ = [
    "SENSOR_CHECKS",
    "check_batch_equals_streaming",
    "check_config_round_trip",
    "check_lost_markers",
    "check_mechanism_mismatch",
    "check_output_shape",
    "check_save_load",
    "check_sensor",
    "check_std",
]

#: Frames of lost markers that :func:`check_lost_markers` inserts, and where.
_GAP = slice(60, 72)


def _inputs(sensor: SensorPipeline, data: Mapping[str, Any]) -> dict[str, np.ndarray]:
    return {k: np.asarray(data[k]) for k in sensor.requires}


def _predict(sensor: SensorPipeline, points: np.ndarray, data: Mapping[str, Any], **kw: Any):
    return sensor.predict(points, **_inputs(sensor, data), **kw)


def _same(a: np.ndarray, b: np.ndarray, what: str, *, exact: bool = False) -> None:
    if exact:
        assert np.array_equal(a, b, equal_nan=True), f"{what}: not identical"
    else:
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, equal_nan=True, err_msg=what)


def check_output_shape(sensor: SensorPipeline, data: Mapping[str, Any], **_: Any) -> None:
    pred = _predict(sensor, data["points"], data)
    want = (data["points"].shape[0], len(sensor.mechanism.reaction_names))
    assert pred.shape == want, f"{sensor.name}: forces of shape {pred.shape}, want {want}"
    assert np.isfinite(pred[-len(pred) // 2 :]).all(), f"{sensor.name}: no estimate late in run"


def check_batch_equals_streaming(sensor: SensorPipeline, data: Mapping[str, Any], **_: Any):
    points, inputs = data["points"], _inputs(sensor, data)
    sensor.reset()
    if not sensor.causal:
        try:
            sensor.update(points[0], **{k: v[0] for k, v in inputs.items()})
        except ValueError as exc:
            assert "\n" not in str(exc) and "offline" in str(exc), exc
            return
        raise AssertionError(f"{sensor.name}: an offline sensor accepted a streamed frame")
    batch = _predict(sensor, points, data)
    sensor.reset()
    rows = [sensor.update(p, **{k: v[i] for k, v in inputs.items()}) for i, p in enumerate(points)]
    _same(np.array(rows), batch, f"{sensor.name}: update() vs predict()")


def check_save_load(
    sensor: SensorPipeline, data: Mapping[str, Any], *, tmp_path: Path, **_: Any
) -> None:
    path = sensor.save(Path(tmp_path) / f"{sensor.name}.pt")
    loaded = SensorPipeline.load(path)
    assert loaded.mechanism == sensor.mechanism, f"{sensor.name}: mechanism changed on reload"
    a, b = _predict(sensor, data["points"], data), _predict(loaded, data["points"], data)
    _same(a, b, f"{sensor.name}: loaded sensor", exact=True)


def check_std(sensor: SensorPipeline, data: Mapping[str, Any], **_: Any) -> None:
    if not sensor.supports_std:
        try:
            _predict(sensor, data["points"], data, return_std=True)
        except ValueError as exc:
            assert "\n" not in str(exc), exc
            return
        raise AssertionError(f"{sensor.name}: return_std accepted without supports_std")
    pred, std = _predict(sensor, data["points"], data, return_std=True)
    assert std.shape == pred.shape, f"{sensor.name}: std {std.shape} vs forces {pred.shape}"
    # NaN says "no uncertainty yet" (e.g. frame 0 of a differentiating sensor); a std that is
    # there must be positive and finite, and there for nearly every estimate.
    ok = np.isfinite(pred)
    known = np.isfinite(std[ok])
    assert not np.isinf(std).any() and (std[ok][known] > 0).all(), f"{sensor.name}: std <= 0"
    assert known.mean() >= 0.95, f"{sensor.name}: std missing on {1 - known.mean():.0%} of frames"
    _same(pred, _predict(sensor, data["points"], data), f"{sensor.name}: forces with std")


def check_lost_markers(sensor: SensorPipeline, data: Mapping[str, Any], **_: Any) -> None:
    points = np.array(data["points"], dtype=float)
    points[_GAP] = np.nan
    pred = _predict(sensor, points, data)
    full = _predict(sensor, data["points"], data)
    assert pred.shape == full.shape
    assert not np.isinf(pred).any(), f"{sensor.name}: infinite forces around lost markers"
    if sensor.causal:
        before = slice(0, _GAP.start)
        _same(pred[before], full[before], f"{sensor.name}: frames before the gap")
    # Estimating again within two seconds after the gap (window sensors refill their window).
    resume = slice(_GAP.stop + 120, None)
    assert np.isfinite(pred[resume]).all(), f"{sensor.name}: no estimate after lost markers"


def check_config_round_trip(sensor: SensorPipeline, data: Mapping[str, Any], **_: Any):
    json.dumps(sensor.to_dict())  # a config a user can print, log or diff
    est = sensor.estimator
    twin = copy.copy(sensor)
    twin.estimator = type(est).from_config(
        est.config(), mechanism=sensor.mechanism, frame_rate=sensor.frame_rate, state=est.state()
    )
    twin.reset()
    _same(
        _predict(twin, data["points"], data),
        _predict(sensor, data["points"], data),
        f"{sensor.name}: estimator rebuilt from its config",
        exact=True,
    )


def check_mechanism_mismatch(
    sensor: SensorPipeline, data: Mapping[str, Any], *, other: Any, **_: Any
) -> None:
    foreign = {**data, "metadata": {**data["metadata"], "mechanism": other.to_dict()}}
    try:
        sensor.predict_dataset(foreign)
    except ValueError as exc:
        assert "\n" not in str(exc) and "mechanism" in str(exc), exc
        return
    raise AssertionError(f"{sensor.name}: predicted on data of another mechanism")


SENSOR_CHECKS: tuple[Callable[..., None], ...] = (
    check_output_shape,
    check_batch_equals_streaming,
    check_save_load,
    check_std,
    check_lost_markers,
    check_config_round_trip,
    check_mechanism_mismatch,
)


def check_sensor(
    sensor: SensorPipeline, data: Mapping[str, Any], *, other: Any, tmp_path: Path
) -> None:
    """Run every check of :data:`SENSOR_CHECKS` on ``sensor`` (an ``AssertionError`` names the
    first one that fails)."""
    for check in SENSOR_CHECKS:
        check(sensor, data, other=other, tmp_path=tmp_path)
