"""The paper's multibody virtual sensor (section 3.3): filtered crank derivatives, inverse dynamics.

Multibody virtual sensor. The tracked crank joint P1 (mm, relative to P0) gives the crank angle
``theta = atan2(y1, x1)``, unwrapped over revolutions. Numerical derivatives give the speed and
the acceleration; a causal low-pass filter (a Butterworth filter run in streaming form, so the
output at frame k uses only frames <= k) smooths them, because differentiation amplifies the
camera's centroid noise. The closed-form Newton-Euler model
(:func:`vsensor_env.physics.dynamics.inverse_dynamics`) then turns ``(theta, omega, alpha)``
into the ground reactions.

Filter (per frame, ``fs`` = frame rate [Hz]):

* ``omega_raw[k] = (theta[k] - theta[k-1]) * fs`` for k >= 1;
* ``omega[k] = LP(omega_raw)[k]``, a Butterworth low-pass of ``order`` and ``cutoff_hz``, its
  state started at rest on ``omega_raw[1]`` (no start-up transient for a steady crank);
* ``alpha[k] = (omega[k] - omega[k-1]) * fs``. The filter is linear and time-invariant, so this
  equals low-pass filtering the second difference of theta with the same filter;
* the angle itself is used unfiltered: it is not differentiated, so its noise stays small, and
  any lag on it would shift every force by ``omega * lag``.
* Frame 0 has no history: it reports the static reactions (omega = alpha = 0).

Default cutoff: :data:`DEFAULT_CUTOFF_HZ`, chosen on Dataset-3-like data (the Steps law, Table 5
camera, 2 px centroid noise); see docs/results.md for the sweep of accuracy against lag.

The camera self-calibration is a pipeline step of its own
(:class:`~vsensor_env.sensors.pipeline.SelfCalibration`): ``multibody-cal`` is that step plus
this estimator (:func:`~vsensor_env.sensors.registry.make_sensor`).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from scipy.signal import butter, lfilter, lfilter_zi

from vsensor_env.physics.dynamics import inverse_dynamics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.pipeline import Estimator, _as_points, _as_row

__all__ = ["DEFAULT_CUTOFF_HZ", "MultibodySensor"]

#: Default low-pass cutoff [Hz] of the multibody sensor (see the module docstring).
DEFAULT_CUTOFF_HZ = 3.0


class MultibodySensor(Estimator):
    """The paper's multibody virtual sensor: tracked points -> filtered crank state -> forces.

    Arguments:
        mechanism: the linkage model used for the inverse dynamics.
        frame_rate: camera frame rate [Hz].
        cutoff_hz: low-pass cutoff [Hz] for the speed and acceleration, below Nyquist.
        order: Butterworth order (1-8).

    :meth:`predict_run` processes a whole run; :meth:`reset` then :meth:`update` does the same
    one frame at a time, with the same results. A frame whose P1 was not measured (NaN) gets
    NaN forces: the filter bridges the gap by extrapolating the angle, but that guess is not
    reported as a measurement.
    """

    type_name: ClassVar[str] = "multibody"
    kind: ClassVar[str] = "physics"

    def __init__(
        self,
        mechanism: FourBarMechanism | None = None,
        *,
        frame_rate: float = 60.0,
        cutoff_hz: float = DEFAULT_CUTOFF_HZ,
        order: int = 2,
    ) -> None:
        self.mechanism = FourBarMechanism() if mechanism is None else mechanism
        fs = float(frame_rate)
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(f"frame_rate={frame_rate!r} Hz must be positive")
        fc = float(cutoff_hz)
        if not (math.isfinite(fc) and 0 < fc < fs / 2):
            raise ValueError(f"cutoff_hz={cutoff_hz!r} must lie in (0, {fs / 2}) Hz (Nyquist)")
        if int(order) != order or not 1 <= order <= 8:
            raise ValueError(f"order={order!r} must be an integer in 1..8")
        self.frame_rate = fs
        self.cutoff_hz = fc
        self.order = int(order)
        b, a = butter(self.order, fc, btype="low", fs=fs)
        self._b, self._a = b, a
        self._zi_unit = lfilter_zi(b, a)
        self.reset()

    def config(self) -> dict[str, Any]:
        return {"cutoff_hz": self.cutoff_hz, "order": self.order}

    # ------------------------------------------------------------------ batch
    def crank_state(self, points_mm: Any) -> np.ndarray:
        """Estimated (n, 3) crank angle [rad], speed [rad/s], acceleration [rad/s^2]."""
        pts = _as_points(points_mm)
        n = pts.shape[0]
        theta = self._angles_batch(pts)
        fs = self.frame_rate
        omega = np.zeros(n)
        alpha = np.zeros(n)
        if n >= 2:
            raw = np.diff(theta) * fs
            omega[1:], _ = lfilter(self._b, self._a, raw, zi=self._zi_unit * raw[0])
            alpha[2:] = np.diff(omega[1:]) * fs
        return np.stack([theta, omega, alpha], axis=1)

    def predict_run(self, points: Any, *, return_std: bool = False, **inputs: Any) -> np.ndarray:
        """Reactions (n, 4) [N] for every frame of a run of tracked points (n, 4) mm."""
        pts = _as_points(points)
        state = self.crank_state(pts)
        forces = inverse_dynamics(self.mechanism, state[:, 0], state[:, 1], state[:, 2]).reactions
        forces[~np.isfinite(pts[:, :2]).all(axis=1)] = np.nan
        return forces

    @staticmethod
    def _angles_batch(pts: np.ndarray) -> np.ndarray:
        raw = np.arctan2(pts[:, 1], pts[:, 0])
        if np.all(np.isfinite(raw)):
            d = (np.diff(raw) + np.pi) % (2.0 * np.pi) - np.pi
            return np.cumsum(np.concatenate([raw[:1], d]))
        # Lost markers: the same sequential rule as the streaming sensor.
        theta = np.empty(raw.shape[0])
        prev = prev2 = None
        for k, r in enumerate(raw):
            prev, prev2, theta[k] = _next_angle(r, prev, prev2)
        return theta

    # ------------------------------------------------------------------ streaming
    def reset(self) -> None:
        """Forget the history: the next :meth:`update` is frame 0 of a new run."""
        self._theta: float | None = None
        self._theta_prev2: float | None = None
        self._omega = 0.0
        self._zi: np.ndarray | None = None
        self._n_seen = 0

    def update_state(self, points_row: Any) -> np.ndarray:
        """Feed one frame [x1, y1, x2, y2] mm; returns (angle, speed, acceleration) now."""
        row = _as_row(points_row)
        r = math.atan2(row[1], row[0]) if np.all(np.isfinite(row[:2])) else math.nan
        prev = self._theta
        self._theta, self._theta_prev2, theta = _next_angle(r, self._theta, self._theta_prev2)
        k = self._n_seen
        self._n_seen += 1
        if k == 0:
            return np.array([theta, 0.0, 0.0])
        raw = (theta - prev) * self.frame_rate
        b, a = self._b, self._a
        if self._zi is None:
            self._zi = self._zi_unit * raw
        zi = self._zi
        # Direct form II transposed, as scipy.signal.lfilter computes it.
        y = b[0] * raw + zi[0]
        for i in range(len(zi) - 1):
            zi[i] = b[i + 1] * raw + zi[i + 1] - a[i + 1] * y
        zi[-1] = b[-1] * raw - a[-1] * y
        alpha = 0.0 if k == 1 else (y - self._omega) * self.frame_rate
        self._omega = y
        return np.array([theta, y, alpha])

    def update(self, row: Any, *, return_std: bool = False, **inputs: Any) -> np.ndarray:
        """Feed one frame [x1, y1, x2, y2] mm; returns the reactions (4,) [N] at this frame."""
        r = _as_row(row)
        s = self.update_state(r)
        if not np.isfinite(r[:2]).all():
            return np.full(4, np.nan)
        return np.asarray(inverse_dynamics(self.mechanism, s[0], s[1], s[2]).reactions)


def _next_angle(
    raw: float, prev: float | None, prev2: float | None
) -> tuple[float, float | None, float]:
    """Unwrap one angle sample; a lost sample (NaN) extrapolates at the last raw speed.

    Returns ``(new prev, new prev2, theta)``.
    """
    if prev is None:
        theta = 0.0 if not math.isfinite(raw) else raw
        return theta, None, theta
    if math.isfinite(raw):
        d = (raw - _wrap_ref(prev) + math.pi) % (2.0 * math.pi) - math.pi
        theta = prev + d
    else:
        theta = prev + (prev - prev2 if prev2 is not None else 0.0)
    return theta, prev, theta


def _wrap_ref(theta: float) -> float:
    return math.atan2(math.sin(theta), math.cos(theta))
