"""Virtual force sensors: preprocessing plus an estimator, saved as one file, used the same way
by every tool.

* :mod:`~vsensor_env.sensors.pipeline`: :class:`SensorPipeline` (batch ``predict``, streaming
  ``reset``/``update``, ``save``/``load``), the :class:`SelfCalibration` step and the
  :class:`~vsensor_env.sensors.pipeline.Estimator` interface;
* :mod:`~vsensor_env.sensors.registry`: sensors by name (:func:`make_sensor`), any sensor by
  name or file (:func:`load_sensor`), regressors as sensors (:func:`sensor_from_regressor`);
* estimators: :mod:`~vsensor_env.sensors.multibody` (the paper's),
  :mod:`~vsensor_env.sensors.learned` (zoo regressors), :mod:`~vsensor_env.sensors.reference`
  (oracles that read the true crank state);
* :mod:`~vsensor_env.sensors.online`: :class:`VirtualForceSensor`, estimates inside an env loop.
"""

from __future__ import annotations

from vsensor_env.sensors.multibody import MultibodySensor
from vsensor_env.sensors.online import VirtualForceSensor
from vsensor_env.sensors.pipeline import SelfCalibration, SensorFileError, SensorPipeline
from vsensor_env.sensors.registry import (
    available_sensors,
    load_sensor,
    make_sensor,
    register_sensor,
    sensor_from_regressor,
)

__all__ = [
    "MultibodySensor",
    "SelfCalibration",
    "SensorFileError",
    "SensorPipeline",
    "VirtualForceSensor",
    "available_sensors",
    "load_sensor",
    "make_sensor",
    "register_sensor",
    "sensor_from_regressor",
]
