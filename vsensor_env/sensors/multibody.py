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

Uncertainty (issue 18): an error model of the estimated crank state, propagated to the forces
through the Jacobian of the inverse dynamics (:func:`~vsensor_env.sensors.kalman.
reaction_jacobian`), gives a 1-sigma std per force (``return_std=True``):

* **noise**: the raw angle carries white noise of variance ``s2`` [rad^2], measured from the
  data (the running mean of ``(second difference of the raw angle)^2 / 6`` over frames with P1
  seen, after a weak prior); the filter chain is linear, so the state errors it causes have
  the covariance ``s2 N``, ``N`` the sum of the outer products of the chain's impulse responses
  (angle, speed, acceleration), exact for this frame rate, cutoff and order;
* **lag**: the Butterworth filter delays the speed and the acceleration by its group delay
  ``tau`` at low frequency [s], so the speed is off by about ``tau alpha`` and the acceleration
  by ``tau jerk``; their squares, with ``alpha^2`` and ``jerk^2`` estimated from the sensor's own
  acceleration (the jerk over 0.1 s) less the part that noise explains, enter as variances;
* the three terms are scaled by ``noise_scale`` (1: the noise part is exact, the data's
  error covariance at constant speed matches ``s2 N`` within 10 %), ``speed_lag_scale`` and
  ``accel_lag_scale``, the two lag scales fitted by Gaussian maximum likelihood on generated
  data (:meth:`MultibodySensor.fit_runs`, through the pipeline's steps;
  :func:`~vsensor_env.sensors.error_models.fit_default_error_models` made
  :data:`DEFAULT_ERROR_MODELS`) and stored in the sensor's configuration (``error_model``),
  hence in its file.

Frame 0 (no speed yet) has no std (NaN), nor has a frame whose P1 is lost.

The camera self-calibration is a pipeline step of its own
(:class:`~vsensor_env.sensors.pipeline.SelfCalibration`): ``multibody-cal`` is that step plus
this estimator (:func:`~vsensor_env.sensors.registry.make_sensor`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from vsensor_env.physics.joints import ground_reactions, inverse_dynamics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.kalman import reaction_table
from vsensor_env.sensors.pipeline import Estimator, _as_points, _as_row

__all__ = [
    "DEFAULT_CUTOFF_HZ",
    "DEFAULT_ERROR_MODEL",
    "DEFAULT_ERROR_MODELS",
    "ERROR_MODEL_KEYS",
    "MultibodySensor",
]

#: Default low-pass cutoff [Hz] of the multibody sensor (see the module docstring).
DEFAULT_CUTOFF_HZ = 3.0
#: Keys of an error model (module docstring): the three fitted scales, and the prior of the
#: angle noise: its std [rad] and its weight [frames].
ERROR_MODEL_KEYS = (
    "noise_scale",
    "speed_lag_scale",
    "accel_lag_scale",
    "noise_prior_rad",
    "noise_prior_frames",
)
#: The error models of the built-in sensors, fitted by
#: :func:`~vsensor_env.sensors.error_models.fit_default_error_models` on the runs of
#: :func:`~vsensor_env.sensors.error_models.error_model_training_data` (the noise scale stays 1:
#: that part is exact):
#: ``python -c "from vsensor_env.sensors.error_models import fit_default_error_models as f;
#: print(f())"``. ``multibody`` does not model the camera's distortion of the plane (that is
#: what ``multibody-cal``'s self-calibration removes), so its std is too small there.
DEFAULT_ERROR_MODELS: dict[str, dict[str, float]] = {
    "multibody": {
        "noise_scale": 1.0,
        "speed_lag_scale": 0.5765,
        "accel_lag_scale": 1.6734,
        "noise_prior_rad": 0.03,
        "noise_prior_frames": 3.0,
    },
    "multibody-cal": {
        "noise_scale": 1.0,
        "speed_lag_scale": 0.7153,
        "accel_lag_scale": 0.3984,
        "noise_prior_rad": 0.03,
        "noise_prior_frames": 3.0,
    },
}
#: The constructor's default: ``multibody-cal``'s model.
DEFAULT_ERROR_MODEL: dict[str, float] = DEFAULT_ERROR_MODELS["multibody-cal"]
#: The speed over which the jerk is estimated for the lag of the acceleration [s].
_JERK_WINDOW_S = 0.1
#: Frames from a run's start that fitting skips (the filter's start-up is not modelled).
_FIT_WARMUP_FRAMES = 30
#: Length of the impulse responses summed for the noise gains [s].
_IMPULSE_S = 10.0


def _check_error_model(model: Mapping[str, Any] | None) -> dict[str, float] | None:
    if model is None:
        return None
    if not isinstance(model, Mapping):
        raise ValueError(f"error_model={model!r} must be a dict with keys {ERROR_MODEL_KEYS}")
    unknown = sorted(set(model) - set(ERROR_MODEL_KEYS))
    if unknown:
        raise ValueError(f"error_model has unknown keys {unknown}; allowed: {ERROR_MODEL_KEYS}")
    out = dict(DEFAULT_ERROR_MODEL)
    for key, value in model.items():
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not (math.isfinite(value) and value >= 0)
        ):
            raise ValueError(f"error_model[{key!r}]={value!r} must be a number >= 0")
        out[key] = float(value)
    if out["noise_prior_rad"] <= 0 or out["noise_prior_frames"] <= 0:
        raise ValueError("error_model's noise_prior_rad and noise_prior_frames must be positive")
    return out


class MultibodySensor(Estimator):
    """The paper's multibody virtual sensor: tracked points -> filtered crank state -> forces.

    Arguments:
        mechanism: the linkage model used for the inverse dynamics.
        frame_rate: camera frame rate [Hz].
        cutoff_hz: low-pass cutoff [Hz] for the speed and acceleration, below Nyquist.
        order: Butterworth order (1-8).
        error_model: the scales of the error model (:data:`ERROR_MODEL_KEYS`, missing keys
            from :data:`DEFAULT_ERROR_MODEL`); None: no std (``supports_std`` False).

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
        error_model: Mapping[str, Any] | None = DEFAULT_ERROR_MODEL,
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
        from scipy.signal import butter, lfilter_zi  # here: scipy.signal takes 1.7 s to import

        b, a = butter(self.order, fc, btype="low", fs=fs)
        self._b, self._a = b, a
        self._zi_unit = lfilter_zi(b, a)
        self.error_model = _check_error_model(error_model)
        self._gains = self._noise_gains()
        self.reset()

    @property
    def supports_std(self) -> bool:  # type: ignore[override]
        """True with an error model (the default one, or one fitted by :meth:`fit_runs`)."""
        return self.error_model is not None

    def config(self) -> dict[str, Any]:
        return {"cutoff_hz": self.cutoff_hz, "order": self.order, "error_model": self.error_model}

    # ------------------------------------------------------------------ error model
    def _noise_gains(self) -> dict[str, Any]:
        """What white angle noise of unit variance does to the estimates (module docstring):
        the covariance ``N`` of (angle, speed, acceleration) as its upper triangle, the
        variances of the acceleration and of the jerk estimate, and the group delay [s]."""
        from scipy.signal import group_delay, lfilter

        fs = self.frame_rate
        n = max(int(_IMPULSE_S * fs), 64)
        imp = np.zeros(n)
        imp[0] = 1.0
        speed = lfilter(self._b, self._a, np.diff(imp, prepend=0.0) * fs)
        accel = np.diff(speed, prepend=0.0) * fs
        m = max(2, int(round(_JERK_WINDOW_S * fs)))
        jerk = (accel - np.r_[np.zeros(m), accel[:-m]]) * fs / m
        v = np.stack([imp, speed, accel])
        cov = v @ v.T
        _, delay = group_delay((self._b, self._a), w=[1e-4 * fs], fs=fs)
        return {
            "N": tuple(
                float(cov[i, j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
            ),
            "accel": float(cov[2, 2]),
            "jerk": float(jerk @ jerk),
            "jerk_frames": m,
            # The backward differences add half a frame each to the filter's own delay.
            "delay_s": (float(delay[0]) + 0.5) / fs,
        }

    def _force_var_terms(self, d, s2, alpha, jerk):
        """Noise, speed-lag and acceleration-lag variances [N^2] of one force (floats or
        arrays): ``d`` its (dF/dtheta, dF/domega, dF/dalpha), ``s2`` the angle noise variance,
        ``alpha`` and ``jerk`` the sensor's estimates."""
        g = self._gains
        n00, n01, n02, n11, n12, n22 = g["N"]
        dt_, dw, da = d
        noise = s2 * (
            dt_ * dt_ * n00 + dw * dw * n11 + da * da * n22
            + 2.0 * (dt_ * dw * n01 + dt_ * da * n02 + dw * da * n12)
        )  # fmt: skip
        tau = g["delay_s"]
        a2 = alpha * alpha - s2 * g["accel"]
        j2 = jerk * jerk - s2 * g["jerk"]
        if isinstance(a2, float):
            a2, j2 = max(a2, 0.0), max(j2, 0.0)
        else:
            a2, j2 = np.maximum(a2, 0.0), np.maximum(j2, 0.0)
        return noise, (dw * tau) ** 2 * a2, (da * tau) ** 2 * j2

    def _std_from_terms(self, terms) -> Any:
        em = self.error_model
        noise, lag_w, lag_a = terms
        var = em["noise_scale"] * noise + em["speed_lag_scale"] * lag_w
        return (var + em["accel_lag_scale"] * lag_a) ** 0.5

    def _noise_prior(self) -> tuple[float, float]:
        em = self.error_model or DEFAULT_ERROR_MODEL
        n = em["noise_prior_frames"]
        return em["noise_prior_rad"] ** 2 * n, n

    def _std_features(self, pts: np.ndarray, state: np.ndarray) -> tuple:
        """Per frame of one run: the angle noise variance estimate (n,), the jerk estimate
        (n,) and the Jacobian (each (n, 4)), as the streaming path computes them."""
        n = state.shape[0]
        seen = np.isfinite(pts[:, :2]).all(axis=1)
        theta = state[:, 0]
        d2 = np.zeros(n)
        ok = np.zeros(n, dtype=bool)
        if n >= 3:
            ok[2:] = seen[2:] & seen[1:-1] & seen[:-2]
            d2[2:] = np.where(ok[2:], theta[2:] - 2.0 * theta[1:-1] + theta[:-2], 0.0)
        prior_sum, prior_n = self._noise_prior()
        s2 = (prior_sum + np.cumsum(d2 * d2 / 6.0)) / (prior_n + np.cumsum(ok))
        m = self._gains["jerk_frames"]
        alpha = state[:, 2]
        jerk = np.zeros(n)
        jerk[m:] = (alpha[m:] - alpha[:-m]) * self.frame_rate / m
        jac = reaction_table(self.mechanism).jacobian_batch(theta, state[:, 1], alpha)
        return s2, jerk, jac

    def _batch_terms(self, pts: np.ndarray, state: np.ndarray) -> tuple:
        s2, jerk, jac = self._std_features(pts, state)
        return self._force_var_terms(jac, s2[:, None], state[:, 2, None], jerk[:, None])

    def fit_runs(self, runs: Sequence[tuple], *, epoch_callback: Any = None) -> None:
        """Fit the error model's two lag scales by Gaussian maximum likelihood of the true
        reactions on ``runs`` (``SensorPipeline.training_runs``: points seen through the
        pipeline's steps, reactions, first frame of each segment); frames in the first
        :data:`_FIT_WARMUP_FRAMES` of a run are left out. ``SensorPipeline.fit`` calls it."""
        from scipy.optimize import minimize

        parts: list[list[np.ndarray]] = [[], [], [], []]
        for points, reactions, k0 in runs:
            pts = _as_points(points)
            state = self.crank_state(pts)
            forces = inverse_dynamics(self.mechanism, state[:, 0], state[:, 1], state[:, 2])
            terms = self._batch_terms(pts, state)
            rows = np.arange(pts.shape[0])
            use = (rows >= max(int(k0), _FIT_WARMUP_FRAMES)) & np.isfinite(pts[:, :2]).all(1)
            err2 = (forces.reactions - np.asarray(reactions, dtype=float)) ** 2
            for i, part in enumerate((*terms, err2)):
                parts[i].append(np.asarray(part)[use].ravel())
        noise, lag_w, lag_a, err2 = (np.concatenate(p) for p in parts)
        if err2.size < 10:
            raise ValueError(f"fitting the error model needs at least 10 frames, got {err2.size}")

        kn = (self.error_model or DEFAULT_ERROR_MODEL)["noise_scale"]

        def nll(log_scales: np.ndarray) -> float:
            kw, ka = np.exp(log_scales)
            var = kn * noise + kw * lag_w + ka * lag_a + 1e-300
            return float(np.mean(np.log(var) + err2 / var))

        start = np.zeros(2)
        best = minimize(nll, start, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-8})
        kw, ka = (float(v) for v in np.exp(best.x))
        model = dict(self.error_model or DEFAULT_ERROR_MODEL)
        model.update(speed_lag_scale=kw, accel_lag_scale=ka)
        self.error_model = _check_error_model(model)
        self.reset()

    # ------------------------------------------------------------------ batch
    def crank_state(self, points_mm: Any) -> np.ndarray:
        """Estimated (n, 3) crank angle [rad], speed [rad/s], acceleration [rad/s^2]."""
        pts = _as_points(points_mm)
        n = pts.shape[0]
        theta, raw = self._angles_batch(pts, self.frame_rate)
        fs = self.frame_rate
        omega = np.zeros(n)
        alpha = np.zeros(n)
        if n >= 2:
            from scipy.signal import lfilter

            omega[1:], _ = lfilter(self._b, self._a, raw, zi=self._zi_unit * raw[0])
            alpha[2:] = np.diff(omega[1:]) * fs
        return np.stack([theta, omega, alpha], axis=1)

    def predict_run(self, points: Any, *, return_std: bool = False, **inputs: Any):
        """Reactions (n, 4) [N] for every frame of a run of tracked points (n, 4) mm [, and
        their 1-sigma std (n, 4) N with ``return_std`` (module docstring)]."""
        pts = _as_points(points)
        state = self.crank_state(pts)
        forces = inverse_dynamics(self.mechanism, state[:, 0], state[:, 1], state[:, 2]).reactions
        lost = ~np.isfinite(pts[:, :2]).all(axis=1)
        forces[lost] = np.nan
        if not return_std:
            return forces
        self._require_model()
        std = self._std_from_terms(self._batch_terms(pts, state))
        std[lost] = np.nan
        std[:1] = np.nan  # frame 0 has no speed yet
        return forces, std

    def _require_model(self) -> None:
        if self.error_model is None:
            raise ValueError("this multibody sensor has no error model (error_model=None): "
                             "call it with return_std=False")  # fmt: skip

    @staticmethod
    def _angles_batch(pts: np.ndarray, fs: float) -> tuple[np.ndarray, np.ndarray]:
        """The unwrapped angle (n,) and the filter's raw speed input (n - 1,) of a run."""
        raw = np.arctan2(pts[:, 1], pts[:, 0])
        if np.all(np.isfinite(raw)):
            d = (np.diff(raw) + np.pi) % (2.0 * np.pi) - np.pi
            theta = np.cumsum(np.concatenate([raw[:1], d]))
            return theta, np.diff(theta) * fs
        # Lost markers: the same sequential rule as the streaming sensor.
        unwrap = _CrankUnwrapper(fs)
        theta, rate = np.empty(raw.shape[0]), np.empty(raw.shape[0])
        for k, r in enumerate(raw):
            theta[k], rate[k] = unwrap.step(r)
        return theta, rate[1:]

    # ------------------------------------------------------------------ streaming
    def reset(self) -> None:
        """Forget the history: the next :meth:`update` is frame 0 of a new run."""
        self._unwrap = _CrankUnwrapper(self.frame_rate)
        self._omega = 0.0
        self._zi: np.ndarray | None = None
        self._n_seen = 0
        # Error model: the last two angles (None: P1 lost), the noise sums, past accelerations.
        self._angles: list[float | None] = [None, None]
        self._noise_sum, self._noise_n = self._noise_prior()
        self._alphas: list[float] = []

    def update_state(self, points_row: Any) -> np.ndarray:
        """Feed one frame [x1, y1, x2, y2] mm; returns (angle, speed, acceleration) now."""
        row = _as_row(points_row)
        r = math.atan2(row[1], row[0]) if np.all(np.isfinite(row[:2])) else math.nan
        theta, raw = self._unwrap.step(r)
        k = self._n_seen
        self._n_seen += 1
        if k == 0:
            return np.array([theta, 0.0, 0.0])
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

    def update(self, row: Any, *, return_std: bool = False, **inputs: Any):
        """Feed one frame [x1, y1, x2, y2] mm; returns the reactions (4,) [N] at this frame
        [, and their 1-sigma std (4,) N with ``return_std``]."""
        r = _as_row(row)
        s = self.update_state(r)
        seen = math.isfinite(r[0]) and math.isfinite(r[1])
        if return_std:
            return self._update_std(s, seen)
        if self.supports_std:
            self._track(float(s[0]), float(s[2]), seen)
        if not seen:
            return np.full(4, np.nan)
        return np.asarray(inverse_dynamics(self.mechanism, s[0], s[1], s[2]).reactions)

    def _track(self, theta: float, alpha: float, seen: bool) -> float:
        """Advance the error model's statistics by one frame; returns the jerk estimate."""
        a1, a2 = self._angles
        if seen and a1 is not None and a2 is not None:
            d2 = theta - 2.0 * a1 + a2
            self._noise_sum += d2 * d2 / 6.0
            self._noise_n += 1.0
        self._angles = [theta if seen else None, a1]
        alphas = self._alphas
        alphas.append(alpha)
        m = self._gains["jerk_frames"]
        if len(alphas) > m + 1:
            del alphas[0]
        return (alpha - alphas[0]) * self.frame_rate / m if len(alphas) == m + 1 else 0.0

    def _update_std(self, s: np.ndarray, seen: bool):
        self._require_model()
        th, w, al = float(s[0]), float(s[1]), float(s[2])
        jerk = self._track(th, al, seen)
        if not seen:
            nan = np.full(4, np.nan)
            return nan, nan.copy()
        forces = np.array(ground_reactions(self.mechanism, th, w, al))
        if self._n_seen == 1:
            return forces, np.full(4, np.nan)  # frame 0 has no speed yet
        s2 = self._noise_sum / self._noise_n
        dth, dw, dal = reaction_table(self.mechanism).jacobian(th, w, al)
        # _force_var_terms and _std_from_terms written out for the four forces (hot path).
        g, em = self._gains, self.error_model
        n00, n01, n02, n11, n12, n22 = g["N"]
        tau = g["delay_s"]
        kn = em["noise_scale"] * s2
        kw = em["speed_lag_scale"] * tau * tau * max(al * al - s2 * g["accel"], 0.0)
        ka = em["accel_lag_scale"] * tau * tau * max(jerk * jerk - s2 * g["jerk"], 0.0)
        std = []
        for a, b, c in zip(dth, dw, dal):
            noise = (
                a * a * n00
                + b * b * n11
                + c * c * n22
                + 2.0 * (a * b * n01 + a * c * n02 + b * c * n12)
            )
            std.append((kn * noise + kw * b * b + ka * c * c) ** 0.5)
        return forces, np.array(std)


#: Speeds [rad/s] between seen frames averaged into the speed held through a gap.
_HOLD_FRAMES = 4


class _CrankUnwrapper:
    """The crank angle unwrapped frame by frame, and the raw speed the derivative filter gets.

    Through a gap (P1 lost) the angle is extrapolated at the speed held from before it (the
    mean of the last :data:`_HOLD_FRAMES` frame-to-frame speeds) and the filter is fed that
    speed; the frame that finds P1 again is unwrapped about the extrapolation and feeds the
    filter the gap's mean speed, ``(theta - theta_last_seen) / (gap + 1) fs``. The filter thus
    sees the real change of speed over the gap, not the extrapolation's error: no restart and no
    spike after a reacquisition (a spike of ``error x fs`` in the speed, differentiated once
    more, gave accelerations hundreds of newtons off).
    """

    def __init__(self, frame_rate: float) -> None:
        self.fs = float(frame_rate)
        self.theta: float | None = None  # the last angle given (extrapolated in a gap)
        self.seen: float | None = None  # the last measured angle
        self.gap = 0
        self.speeds: list[float] = []

    def step(self, raw: float) -> tuple[float, float]:
        """``(theta, speed fed to the filter)`` for one raw angle (NaN: lost) [rad, rad/s]."""
        if self.theta is None or (self.seen is None and math.isfinite(raw)):
            self.theta = raw if math.isfinite(raw) else 0.0
            if math.isfinite(raw):
                self.seen = self.theta
            return self.theta, 0.0
        if not math.isfinite(raw):
            hold = sum(self.speeds) / len(self.speeds) if self.speeds else 0.0
            self.theta += hold / self.fs
            self.gap += 1
            return self.theta, hold
        d = (raw - _wrap_ref(self.theta) + math.pi) % (2.0 * math.pi) - math.pi
        theta = self.theta + d
        if self.gap:
            speed = (theta - self.seen) * self.fs / (self.gap + 1)
            self.speeds = [speed]
        else:
            speed = (theta - self.theta) * self.fs
            self.speeds = [*self.speeds[-(_HOLD_FRAMES - 1) :], speed]
        self.theta, self.seen, self.gap = theta, theta, 0
        return theta, speed


def _wrap_ref(theta: float) -> float:
    return math.atan2(math.sin(theta), math.cos(theta))
