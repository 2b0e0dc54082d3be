"""Reference sensors that read the true crank state: the limits a benchmark shows beside others.

* :class:`OracleEstimator` (``oracle``): the closed-form reactions of the true crank angle,
  speed and acceleration. Zero error by construction, up to the simulator's own fidelity
  (about 0.005 % of the half peak-to-peak): it checks the benchmark's pipeline.
* :class:`OracleAngleEstimator` (``oracle-angle``): the multibody sensor's own differentiation
  (Butterworth-filtered finite differences) applied to the true crank angle, then the inverse
  dynamics: what remains is the filter's lag, the limit of that kind of sensor without noise.

Both need ``crank`` (n, 3) ``[angle rad, speed rad/s, acceleration rad/s^2]`` beside the points,
which only a simulation has; the points are ignored.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from vsensor_env.physics.joints import inverse_dynamics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.multibody import DEFAULT_CUTOFF_HZ, MultibodySensor
from vsensor_env.sensors.pipeline import Estimator

__all__ = ["OracleAngleEstimator", "OracleEstimator"]


def _crank(value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape[-1:] != (3,) or arr.shape[:-1] != shape:
        raise ValueError(
            f"crank must have shape {(*shape, 3)} as [angle rad, speed rad/s, accel rad/s^2], "
            f"got {arr.shape}"
        )
    return arr


class OracleEstimator(Estimator):
    """The closed-form reactions of the true crank state (module docstring)."""

    type_name: ClassVar[str] = "oracle"
    kind: ClassVar[str] = "reference"
    requires = ("crank",)

    def __init__(self, mechanism: FourBarMechanism, *, frame_rate: float = 60.0) -> None:
        self.mechanism = mechanism
        self.frame_rate = float(frame_rate)

    def predict_run(self, points: Any, *, return_std: bool = False, **inputs: Any):
        crank = _crank(inputs["crank"], (np.shape(points)[0],))
        return inverse_dynamics(self.mechanism, crank[:, 0], crank[:, 1], crank[:, 2]).reactions

    def reset(self) -> None:
        """Nothing to forget."""

    def update(self, row: Any, *, return_std: bool = False, **inputs: Any):
        c = _crank(inputs["crank"], ())
        return np.asarray(inverse_dynamics(self.mechanism, c[0], c[1], c[2]).reactions)


class OracleAngleEstimator(Estimator):
    """The multibody sensor's differentiation on the true crank angle (module docstring)."""

    type_name: ClassVar[str] = "oracle-angle"
    kind: ClassVar[str] = "reference"
    requires = ("crank",)

    def __init__(
        self,
        mechanism: FourBarMechanism,
        *,
        frame_rate: float = 60.0,
        cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    ) -> None:
        self.mechanism = mechanism
        self._multibody = MultibodySensor(mechanism, frame_rate=frame_rate, cutoff_hz=cutoff_hz)

    @staticmethod
    def _ideal_p1(angle: Any) -> np.ndarray:
        # The multibody sensor reads the angle off P1; any radius gives the same angle.
        a = np.asarray(angle, dtype=float)
        return np.stack([np.cos(a), np.sin(a), np.zeros_like(a), np.zeros_like(a)], -1)

    def predict_run(self, points: Any, *, return_std: bool = False, **inputs: Any):
        crank = _crank(inputs["crank"], (np.shape(points)[0],))
        return self._multibody.predict_run(self._ideal_p1(crank[:, 0]))

    def reset(self) -> None:
        self._multibody.reset()

    def update(self, row: Any, *, return_std: bool = False, **inputs: Any):
        c = _crank(inputs["crank"], ())
        return self._multibody.update(self._ideal_p1(c[0]))

    def config(self) -> dict[str, Any]:
        return {"cutoff_hz": self._multibody.cutoff_hz}
