"""Virtual force sensors: estimators from tracked points to ground reactions, and the online
Gymnasium wrapper.

* :mod:`~vsensor_env.sensors.multibody`: the paper's multibody sensor (section 3.3);
* :mod:`~vsensor_env.sensors.online`: :class:`VirtualForceSensor`, estimates inside an env loop.
"""

from __future__ import annotations

from vsensor_env.sensors.multibody import MultibodySensor
from vsensor_env.sensors.online import VirtualForceSensor

__all__ = ["MultibodySensor", "VirtualForceSensor"]
