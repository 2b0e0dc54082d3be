"""Physics-structured learned sensor: a network corrects a state estimator, the closed-form
inverse dynamics turns the corrected crank state into forces.

The black-box regressors of the zoo learn the mechanism, the camera and the motion at once.
Here the learned part is only what is not known exactly: how the crank moves between frames
and how the measurement noise hides it. :class:`StructuredEstimator`:

1. runs the ``kalman`` filter (:class:`~vsensor_env.sensors.kalman.KalmanEstimator`, its
   public ``update``/``crank_state``/``mode_probabilities``/``noise_std_mm``) on the
   self-calibrated points;
2. builds mechanism-free features of the filter's output ``lags`` frames back (every frame
   for the last ``dense`` frames, then every ``stride``-th up to ``history`` frames; the run's
   first estimate repeated before it), net of the cyclic load a filter with ``harmonics``
   predicts (:attr:`~vsensor_env.sensors.kalman.KalmanEstimator.cyclic_load`: a ripple the
   filter tracks without lag is no transient to correct): per lag its speed minus the newest
   speed, its acceleration and the share of markers seen (``inputs``; optional: its angle minus the
   constant-speed extrapolation of the newest frame, and the innovation of P1's measured angle
   ``atan2(y1, x1)`` in units of the angle noise), then the filter's mode probabilities, log
   angle noise and the run's age (:func:`_features`, one function for batch and streaming).
   No absolute speed: a correction that depended on it would learn the training law's speed
   distribution;
3. a small MLP maps them to a correction of the crank state (``correct="state"``: angle, speed
   and acceleration) or of the filter's forces (``correct="forces"``, a hybrid kept for
   comparison);
4. the corrected state goes through the closed-form inverse dynamics of the sensor's mechanism
   (:func:`~vsensor_env.physics.dynamics.ground_reactions_torch` in training, differentiable;
   the numpy :func:`~vsensor_env.physics.dynamics.inverse_dynamics` at inference).

Training (:meth:`StructuredEstimator.fit_runs`, or :func:`train_structured` on a dataset) is
end to end on the force error in units of each force's training spread, plus an optional
auxiliary loss on the crank state (datasets record the true one). A second small MLP then
learns a per-force log standard deviation with a Gaussian negative log-likelihood on the
frozen model's residuals (inputs: the features and the filter's own force std), and one scale
per force calibrates it on the validation runs; ``return_std=True`` gives it.

The network sees no length, mass or pixel: the physics head takes the mechanism as a
parameter, so :meth:`StructuredEstimator.retarget` runs a trained sensor on another linkage
without retraining (:func:`retarget_sensor` for a whole pipeline). The windows count frames,
so a retargeted sensor keeps its frame rate's meaning of ``lags``.

Inference runs the MLPs in numpy float64 (:func:`_mlp_forward`, tested equal to the torch
module); batch (:meth:`~StructuredEstimator.predict_run`) and streaming
(:meth:`~StructuredEstimator.update`) build the same features and agree to rounding.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from vsensor_env.datasets.windows import episode_runs
from vsensor_env.physics.joints import inverse_dynamics
from vsensor_env.physics.linkage import Linkage
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.kalman import DEFAULT_MODES, KALMAN_ONLINE, KalmanEstimator
from vsensor_env.sensors.pipeline import (
    Estimator,
    SelfCalibration,
    SensorPipeline,
    _as_points,
    _as_row,
    _nan_forces,
)

__all__ = [
    "CORRECTIONS",
    "DEFAULT_INPUTS",
    "DEFAULT_TRAINING",
    "INPUTS",
    "StructuredEstimator",
    "default_lags",
    "retarget_sensor",
    "structured_sensor",
    "train_structured",
    "with_joint_calibration",
]

#: What the network corrects.
CORRECTIONS = ("state", "forces")
#: Feature scales: angle [rad], speed [rad/s], acceleration [rad/s^2], reference speed.
_THETA_S, _OMEGA_S, _ALPHA_S = 0.01, 0.5, 20.0
#: What one unit of network output changes: angle [rad], speed [rad/s], acceleration [rad/s^2].
_STATE_STEP = np.array([0.01, 0.1, 1.0])
_S0, _S1, _S2 = (float(v) for v in _STATE_STEP)
#: One unit of output in ``correct="forces"``: this share of the force's training spread.
_FORCE_STEP = 0.01
#: Raw values kept per frame: theta, omega, alpha, innovation, seen.
_RAW = 5
#: Per-lag inputs the network may see, and the default choice.
INPUTS = ("angle", "speed", "acceleration", "innovation", "seen")
DEFAULT_INPUTS = ("speed", "acceleration", "seen")
#: Training defaults (keyword arguments of :meth:`StructuredEstimator.fit_runs`).
DEFAULT_TRAINING: dict[str, Any] = {
    "epochs": 300,
    "lr": 2e-3,
    "batch_size": 512,
    "aux_weight": 0.1,
    "weight_decay": 1e-4,
    "warmup_frames": 30,
    "val_fraction": 0.2,
    "patience": 25,
    "seed": 0,
    "std_epochs": 80,
    "fine_tune": False,
}
#: Span [s] of the local peak-to-peak that scales each training frame's force error.
_LOCAL_SPAN_S = 10.0
#: Auxiliary state loss scales: angle [rad], speed [rad/s], acceleration [rad/s^2].
_AUX_SCALES = np.array([0.01, 0.1, 2.0])


# ====================================================================== features
def _features(
    hist: np.ndarray, glob: np.ndarray, lag_dt: np.ndarray, inputs: Sequence[str]
) -> np.ndarray:
    """Features ``(..., F)`` from raw rows at the lags ``(..., L, 5)`` and globals ``(..., G)``.

    ``hist[..., j, :]`` is ``[theta, omega, alpha, innovation, seen]`` of the frame
    ``lags[j]`` frames before the newest (``lags[0] = 0``); ``lag_dt`` (L,) is
    ``lags / frame_rate`` [s]. The same elementwise arithmetic for a batch of frames and for
    one, so batch and streaming features are equal.
    """
    parts = []
    for name in inputs:
        if name == "angle":
            th0, w0 = hist[..., :1, 0], hist[..., :1, 1]
            parts.append((hist[..., 0] - th0 + w0 * lag_dt) / _THETA_S)
        elif name == "speed":
            parts.append((hist[..., 1] - hist[..., :1, 1]) / _OMEGA_S)
        elif name == "acceleration":
            parts.append(hist[..., 2] / _ALPHA_S)
        elif name == "innovation":
            parts.append(hist[..., 3])
        else:
            parts.append(hist[..., 4])
    parts.append(glob)
    return np.concatenate(parts, axis=-1)


def default_lags(history: int, dense: int, stride: int) -> tuple[int, ...]:
    """Frame lags ``0 .. dense - 1``, then every ``stride``-th frame below ``history``."""
    for name, v in (("history", history), ("dense", dense), ("stride", stride)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name}={v!r} must be a positive number of frames")
    dense = min(dense, history)
    return tuple(range(dense)) + tuple(range(dense, history, stride))


def _angle_noise(noise_std_mm, crank_length_m: float):
    """Std [rad] of P1's measured angle: the filter's centroid noise of P1 - P0 across the
    crank (variance 2 s^2 per coordinate). A float gives a float (the streaming path: numpy's
    scalar arithmetic costs microseconds), with the same operations."""
    if isinstance(noise_std_mm, float):
        return math.sqrt(2.0) * noise_std_mm / (1000.0 * crank_length_m)
    return np.sqrt(2.0) * np.asarray(noise_std_mm) / (1000.0 * crank_length_m)


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _load_state(cyclic_load: np.ndarray) -> np.ndarray:
    """The filter's cyclic load (n, 2) (speed, acceleration) as a crank-state offset (n, 3).

    The correction sees the filter's motion net of the load it predicts: a load periodic in
    the angle is tracked without the random-walk modes' lag that the network learned to
    correct, and the training law has none (it would read the ripple as a transient and
    over-correct it; ``ripple-2hz`` 2.66 % with it removed against 3.25 % with it in, the
    shipped networks on the harmonic filter)."""
    return np.column_stack([np.zeros(len(cyclic_load)), cyclic_load])


# ====================================================================== networks
def _mlp_forward(params: Sequence[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """The MLP in numpy: ``x`` (F,) or (n, F) -> (out,) or (n, out); ReLU between layers."""
    h = x
    last = len(params) - 1
    for i, (w, b) in enumerate(params):
        h = h @ w + b
        if i != last:
            h = np.maximum(h, 0.0)
    return h


def _torch_mlp(n_in: int, hidden: Sequence[int], n_out: int):
    """The same MLP as a torch module (float64); its last layer starts at zero, so an
    untrained correction is none (the filter as it is)."""
    import torch
    from torch import nn

    layers: list[Any] = []
    width = n_in
    for h in hidden:
        layers += [nn.Linear(width, int(h)), nn.ReLU()]
        width = int(h)
    last = nn.Linear(width, n_out)
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)
    layers.append(last)
    return nn.Sequential(*layers).to(torch.float64)


def _module_params(module) -> list[tuple[np.ndarray, np.ndarray]]:
    from torch import nn

    return [
        (m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy())
        for m in module
        if isinstance(m, nn.Linear)
    ]


def _params_state(params) -> list[dict[str, Any]]:
    import torch

    return [{"w": torch.from_numpy(np.array(w)), "b": torch.from_numpy(np.array(b))}
            for w, b in params]  # fmt: skip


def _params_from_state(entries) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(np.asarray(e["w"], dtype=np.float64), np.asarray(e["b"], dtype=np.float64))
            for e in entries]  # fmt: skip


def _load_module(module, params) -> None:
    import torch
    from torch import nn

    lins = [m for m in module if isinstance(m, nn.Linear)]
    with torch.no_grad():
        for m, (w, b) in zip(lins, params, strict=True):
            m.weight.copy_(torch.from_numpy(np.ascontiguousarray(w.T)))
            m.bias.copy_(torch.from_numpy(b))


# ====================================================================== the estimator
class StructuredEstimator(Estimator):
    """Kalman filter + learned state correction + closed-form inverse dynamics (module
    docstring).

    Arguments:
        mechanism: the linkage of the physics head (and of the filter's kinematics).
        frame_rate: camera frame rate [Hz].
        history: frames of filter output the network looks back over (newest included).
        dense: the newest frames it sees one by one; older ones every ``stride``-th frame.
        stride: frames between the older lags.
        inputs: per-lag inputs, a subset of :data:`INPUTS` (default :data:`DEFAULT_INPUTS`).
        lags: the frame lags themselves, instead of ``dense`` and ``stride`` (a sensor moved to
            another frame rate keeps their times: :meth:`retarget`).
        hidden: widths of the correction MLP's hidden layers.
        correct: ``"state"`` (angle, speed, acceleration) or ``"forces"`` (a residual on the
            filter's forces).
        std_hidden: widths of the hidden layers of the log-std MLP.
        modes: the filter's IMM motion modes (:data:`~vsensor_env.sensors.kalman.
            DEFAULT_MODES`).
        exposure_s: the camera's exposure [s] the filter models (motion blur; 0: none).
        calibrate: the filter estimates the camera's plane correction jointly with the crank
            state (rows as measured; :class:`~vsensor_env.sensors.kalman.KalmanEstimator`);
            False: rows are already self-calibrated by a pipeline step.
        window: the filter's start-up window [frames] before estimates are given.
        harmonics: crank-angle harmonics of a cyclic load the filter learns (0: none;
            :class:`~vsensor_env.sensors.kalman.KalmanEstimator`).
        net_of_load: the correction's inputs are the filter's motion net of its learned cyclic
            load (:func:`_load_state`; no effect without ``harmonics``). A file saved before
            this option loads with False, the inputs its networks were trained on.

    Untrained, the correction is zero: the forces are the filter's. ``fit_runs`` trains it.
    """

    type_name: ClassVar[str] = "structured"
    #: Optional per-frame input: the tracker's confidence in P0, P1, P2, for its filter
    #: (:attr:`~vsensor_env.sensors.kalman.KalmanEstimator.accepts`).
    accepts: ClassVar[tuple[str, ...]] = ("confidence",)
    kind: ClassVar[str] = "learned"

    def __init__(
        self,
        mechanism: FourBarMechanism,
        *,
        frame_rate: float = 60.0,
        history: int = 96,
        dense: int = 24,
        stride: int = 4,
        inputs: Sequence[str] = DEFAULT_INPUTS,
        lags: Sequence[int] | None = None,
        hidden: Sequence[int] = (64, 64),
        correct: str = "state",
        std_hidden: Sequence[int] = (32,),
        modes: Sequence[Mapping[str, Any]] = DEFAULT_MODES,
        exposure_s: float = 0.0,
        calibrate: bool = False,
        window: int = 1,
        harmonics: int = 0,
        net_of_load: bool = True,
    ) -> None:
        if not isinstance(mechanism, Linkage):
            raise ValueError(f"mechanism={mechanism!r} must be a linkage (e.g. FourBarMechanism)")
        if correct not in CORRECTIONS:
            raise ValueError(f"correct={correct!r} must be one of {CORRECTIONS}")
        if lags is None:
            lags = default_lags(history, dense, stride)
        lags = tuple(int(v) for v in lags)
        if not lags or lags[0] != 0 or any(b < a for a, b in zip(lags, lags[1:])):
            raise ValueError(f"lags={list(lags)!r} must start at 0 and never decrease")
        bad = [i for i in inputs if i not in INPUTS]
        if bad or not inputs or len(set(inputs)) != len(inputs):
            raise ValueError(f"inputs={list(inputs)!r} must be distinct names from {INPUTS}")
        for name, widths in (("hidden", hidden), ("std_hidden", std_hidden)):
            if not all(isinstance(h, int) and not isinstance(h, bool) and h > 0 for h in widths):
                raise ValueError(f"{name}={list(widths)!r} must be positive layer widths")
        self.mechanism = mechanism
        self.frame_rate = float(frame_rate)
        self.history, self.dense, self.stride = int(history), int(dense), int(stride)
        self.inputs = tuple(inputs)
        self.lags = np.array(lags)
        self.hidden = tuple(int(h) for h in hidden)
        self.correct = correct
        self.std_hidden = tuple(int(h) for h in std_hidden)
        self.causal = True
        self.net_of_load = bool(net_of_load)
        # The filter models the camera's exposure (motion blur) as the kalman sensor does; the
        # correction sees its state, so it needs no retraining for it.
        # Its std network was trained on the filter's mean-absolute-deviation std (an input
        # that must not change under it).
        self._kalman = KalmanEstimator(
            mechanism, frame_rate=self.frame_rate, modes=modes, exposure_s=exposure_s,
            calibrate=calibrate, window=window, harmonics=harmonics, mixture_std="mean_abs",
        )  # fmt: skip
        self.window = self._kalman.window
        self._lag_dt = self.lags / self.frame_rate
        n_forces = self.n_forces
        n_out = 3 if correct == "state" else n_forces
        n_in = self.n_features
        self.params = [
            (np.zeros((w_in, w_out)), np.zeros(w_out))
            for w_in, w_out in zip((n_in, *self.hidden), (*self.hidden, n_out))
        ]
        self.x_mean, self.x_scale = np.zeros(n_in), np.ones(n_in)
        self.force_scale = np.ones(n_forces)
        self.std_params: list[tuple[np.ndarray, np.ndarray]] | None = None
        self.std_mean, self.std_scale = np.zeros(n_in + n_forces), np.ones(n_in + n_forces)
        self.std_calibration = np.ones(n_forces)
        self.training_info: dict[str, Any] = {}
        self.reset()

    # ------------------------------------------------------------------ properties
    @property
    def modes(self) -> tuple[dict[str, Any], ...]:
        """The filter's motion modes (:data:`~vsensor_env.sensors.kalman.DEFAULT_MODES`)."""
        return self._kalman.modes

    @property
    def exposure_s(self) -> float:
        """The camera's exposure [s] its filter models."""
        return self._kalman.exposure_s

    @property
    def calibrate(self) -> bool:
        """Whether its filter estimates the camera's plane correction (no pipeline step)."""
        return self._kalman.calibrate

    @property
    def n_forces(self) -> int:
        """The number of the mechanism's ground reactions (its ``reaction_names``)."""
        return len(self.mechanism.reaction_names)

    @property
    def n_features(self) -> int:
        return len(self.inputs) * len(self.lags) + 2 + len(self.modes)

    @property
    def supports_std(self) -> bool:  # type: ignore[override]
        """True once the log-std head is trained."""
        return self.std_params is not None

    def __repr__(self) -> str:
        return (
            f"StructuredEstimator(history={self.history}, lags={len(self.lags)}, "
            f"inputs={list(self.inputs)}, hidden={list(self.hidden)}, "
            f"correct={self.correct!r}, std={'yes' if self.supports_std else 'no'})"
        )

    # ------------------------------------------------------------------ one run, batch
    def _run_inputs(
        self, points: np.ndarray, with_std: bool, confidence: Any = None
    ) -> dict[str, np.ndarray]:
        """The filter over one run and the features of every frame (``valid``: frames with a
        filter state); ``confidence`` (n, 3): the tracker's, for the filter."""
        kal = self._kalman
        run = kal.crank_state_run(points, confidence=confidence)
        state = run["state"]
        n = state.shape[0]
        valid = np.isfinite(state[:, 0])
        out: dict[str, np.ndarray] = {"valid": valid, "state": state, "output_ok": run["output_ok"]}
        if with_std:
            out["kalman_std"] = kal.forces_of_run(run, return_std=True)[1]
        if not valid.any():
            out["x"] = np.zeros((n, self.n_features))
            return out
        first = int(np.argmax(valid))
        if self.net_of_load:
            state = state - _load_state(run["cyclic_load"])
        raw = self._raw_rows(points, state, run["noise_std_mm"])
        k = np.arange(n)
        idx = np.maximum(k[:, None] - self.lags[None, :], first)
        idx[~valid] = first
        hist = raw[idx]
        glob = self._globals(run["mode_probabilities"], run["noise_std_mm"], k - first)
        x = _features(hist, glob, self._lag_dt, self.inputs)
        x[~valid] = 0.0
        out["x"] = x
        return out

    def _raw_rows(self, points: np.ndarray, state: np.ndarray, noise_mm) -> np.ndarray:
        """``[theta, omega, alpha, innovation, seen]`` per frame (n, 5); ``state``: the
        filter's, net of its cyclic load (:func:`_load_state`)."""
        seen1 = np.isfinite(points[:, 0]) & np.isfinite(points[:, 1])
        seen2 = np.isfinite(points[:, 2]) & np.isfinite(points[:, 3])
        sigma = _angle_noise(noise_mm, self.mechanism.crank_length)
        with np.errstate(invalid="ignore"):
            nu = _wrap(np.arctan2(points[:, 1], points[:, 0]) - state[:, 0]) / sigma
        nu = np.where(seen1 & np.isfinite(nu), nu, 0.0)
        seen = 0.5 * (seen1.astype(float) + seen2.astype(float))
        return np.column_stack([state, nu, seen])

    def _raw_row(self, row: np.ndarray, state: tuple[float, float, float], sigma: float):
        """:meth:`_raw_rows` of one frame in floats (the streaming hot path), the same
        arithmetic; ``sigma``: the filter's angle noise [rad] (:func:`_angle_noise`)."""
        x1, y1, x2, y2 = row.tolist()
        seen1 = math.isfinite(x1) and math.isfinite(y1)
        seen2 = math.isfinite(x2) and math.isfinite(y2)
        nu = 0.0
        if seen1:
            nu = float(_wrap(math.atan2(y1, x1) - state[0]) / sigma)
            nu = nu if math.isfinite(nu) else 0.0
        return (*state, nu, 0.5 * (float(seen1) + float(seen2)))

    def _globals(self, mode_probabilities, noise_mm, age) -> np.ndarray:
        """Mode probabilities, log angle noise and the age of the run (frames since its first
        estimate over ``history``, at most 1: how much of the history is real)."""
        sigma = _angle_noise(noise_mm, self.mechanism.crank_length)
        log_noise = np.log(np.asarray(sigma) / _THETA_S)[..., None]
        age = np.minimum(np.asarray(age, dtype=float), self.history)[..., None] / self.history
        return np.concatenate([np.asarray(mode_probabilities), log_noise, age], axis=-1)

    def _head(self, x: np.ndarray, base: np.ndarray) -> np.ndarray:
        """Forces from features and filter states (n, ...) through the correction."""
        out = _mlp_forward(self.params, (x - self.x_mean) / self.x_scale)
        if self.correct == "state":
            s = base + out * _STATE_STEP
            return inverse_dynamics(self.mechanism, s[:, 0], s[:, 1], s[:, 2]).reactions
        f = inverse_dynamics(self.mechanism, base[:, 0], base[:, 1], base[:, 2]).reactions
        return f + out * (_FORCE_STEP * self.force_scale)

    def _std(self, x: np.ndarray, kalman_std: np.ndarray) -> np.ndarray:
        z = np.concatenate([x, np.log(kalman_std / self.force_scale)], axis=-1)
        log_s = _mlp_forward(self.std_params, (z - self.std_mean) / self.std_scale)
        return np.exp(log_s) * self.force_scale * self.std_calibration

    def predict_run(self, points: Any, *, return_std: bool = False, **inputs: Any):
        """One run (n, 4) mm -> reactions (n, 4) N [, 1-sigma std (n, 4) N]; NaN before the
        first frame whose P1 is seen."""
        pts = _as_points(points)
        if return_std and not self.supports_std:
            raise ValueError("this structured sensor has no trained std head")
        run = self._run_inputs(pts, return_std, inputs.get("confidence"))
        valid = run["valid"] & run["output_ok"]  # the filter's start-up window and coast bound
        forces, std = (_nan_forces(pts.shape[0], self.n_forces) for _ in range(2))
        if valid.any():
            forces[valid] = self._head(run["x"][valid], run["state"][valid])
            if return_std:
                std[valid] = self._std(run["x"][valid], run["kalman_std"][valid])
        return (forces, std) if return_std else forces

    # ------------------------------------------------------------------ streaming
    def reset(self) -> None:
        self._kalman.reset()
        self._hist = np.zeros((int(self.lags[-1]) + 1, _RAW))
        self._age = 0  # frames with a filter state since the reset

    def update(self, row: Any, *, return_std: bool = False, **inputs: Any):
        """One frame ``[x1, y1, x2, y2]`` mm -> reactions (4,) N [, their std (4,) N]."""
        r = _as_row(row)
        if return_std and not self.supports_std:
            raise ValueError("this structured sensor has no trained std head")
        kal = self._kalman
        conf = inputs.get("confidence")
        if return_std:
            kalman_std = kal.update(r, return_std=True, confidence=conf)[1]
        else:
            kal.advance(r, confidence=conf)  # the filter's own forces are not needed
        st = kal.crank_state
        if st is None:
            nan = _nan_forces(forces=self.n_forces)
            return (nan, nan.copy()) if return_std else nan
        sigma = _angle_noise(kal.noise_std_mm, self.mechanism.crank_length)
        if self.net_of_load and kal.harmonics:
            w_load, a_load = kal.cyclic_load
            raw = self._raw_row(r, (st[0], st[1] - w_load, st[2] - a_load), sigma)
        else:
            raw = self._raw_row(r, st, sigma)
        hist = self._hist
        if self._age:
            hist[1:] = hist[:-1]
            hist[0] = raw
        else:  # the first state fills the history
            hist[:] = raw
        age = min(float(self._age), self.history) / self.history
        glob = np.array([*kal.mode_probabilities, math.log(sigma / _THETA_S), age])
        self._age += 1
        if not kal.output_ok:  # the history moves on, the estimate is withheld
            nan = _nan_forces(forces=self.n_forces)
            return (nan, nan.copy()) if return_std else nan
        x = _features(hist[self.lags], glob, self._lag_dt, self.inputs)
        net = _mlp_forward(self.params, (x - self.x_mean) / self.x_scale)
        th, w, al = st
        # The filter's float reactions: ground_reactions' numbers to the bit, without its array
        # path's per-call cost (test_dynamics).
        reactions = kal._reactions
        if self.correct == "state":
            th, w, al = th + _S0 * net[0], w + _S1 * net[1], al + _S2 * net[2]
            forces = np.array(reactions(float(th), float(w), float(al)))
        else:
            forces = np.array(reactions(th, w, al))
            forces += net * (_FORCE_STEP * self.force_scale)
        if not return_std:
            return forces
        return forces, self._std(x, kalman_std)

    # ------------------------------------------------------------------ transfer
    def retarget(
        self, mechanism: FourBarMechanism, *, frame_rate: float | None = None
    ) -> StructuredEstimator:
        """The same trained networks with the physics head (and filter) of another linkage,
        and optionally another frame rate: then the lags and the history keep their times
        (``round(lag * new / old)`` frames; at a lower rate some lags repeat). A linkage with
        other reactions (a slider-crank from a four-bar) keeps the state correction only: the
        std head, learned per force, is dropped (``supports_std`` is then False)."""
        fps = self.frame_rate if frame_rate is None else float(frame_rate)
        config = self.config()
        ratio = fps / self.frame_rate
        if ratio != 1.0:
            config["lags"] = [int(round(v * ratio)) for v in self.lags]
            config["history"] = max(int(round(self.history * ratio)), 1)
        state = self.state()
        names = tuple(mechanism.reaction_names)
        if names != tuple(self.mechanism.reaction_names):
            # The state correction carries over (it sees no force); a force correction or a
            # std head learned per force of another reaction set does not.
            if self.correct != "state":
                raise ValueError(
                    f"a correct={self.correct!r} structured sensor learned corrections of "
                    f"{', '.join(self.mechanism.reaction_names)}: it cannot retarget to a "
                    f"{mechanism.type} ({', '.join(names)}); only correct='state' can"
                )
            state = {k: v for k, v in state.items() if not k.startswith("std_")}
            state["force_scale"] = np.ones(len(names))
        new = type(self).from_config(config, mechanism=mechanism, frame_rate=fps,
                                     state=state)  # fmt: skip
        new.training_info = {**self.training_info, "retargeted_from": self.mechanism.to_dict()}
        return new

    # ------------------------------------------------------------------ training
    def training_arrays(
        self,
        runs: Sequence[tuple[np.ndarray, np.ndarray, int]],
        crank: Sequence[np.ndarray] | None = None,
        *,
        warmup_frames: int = 30,
    ) -> dict[str, Any]:
        """Features, filter states, the filter's force std, true forces and crank states of
        every frame the training scores (frames >= ``warmup_frames`` of a run and >= each
        segment's first, with a filter state and finite truth), and each one's run index."""
        from scipy.ndimage import maximum_filter1d, minimum_filter1d

        cols: dict[str, list] = {k: [] for k in ("x", "base", "kstd", "y", "crank", "run", "scale")}
        span = max(int(round(_LOCAL_SPAN_S * self.frame_rate)), 1)
        run_id = -1
        for i, (points, reactions, k0) in enumerate(runs):
            if k0 == 0:
                run_id += 1
            inp = self._run_inputs(np.asarray(points, dtype=float), True)
            n = points.shape[0]
            truth = np.zeros((n, 3)) if crank is None else np.asarray(crank[i], dtype=float)
            keep = inp["valid"] & (np.arange(n) >= max(k0, warmup_frames))
            keep &= np.isfinite(reactions).all(1) & np.isfinite(truth).all(1)
            keep &= np.isfinite(inp["kalman_std"]).all(1) & (inp["kalman_std"] > 0).all(1)
            cols["x"].append(inp["x"][keep])
            cols["base"].append(inp["state"][keep])
            cols["kstd"].append(inp["kalman_std"][keep])
            y = np.asarray(reactions, dtype=float)
            cols["y"].append(y[keep])
            # Each frame's error counts in units of the forces' local peak-to-peak (as the
            # benchmark's NRMSE does per scenario), so slow stretches weigh as much as fast.
            filled = np.where(np.isfinite(y), y, np.nanmean(y, axis=0))
            p2p = maximum_filter1d(filled, span, axis=0) - minimum_filter1d(filled, span, axis=0)
            cols["scale"].append(np.maximum(p2p[keep], 1e-9))
            # The true angle on the filter's revolution count (datasets unwrap from the law's
            # start, the filter from atan2 of the first frame).
            truth = truth[keep].copy()
            base = inp["state"][keep]
            truth[:, 0] = base[:, 0] + _wrap(truth[:, 0] - base[:, 0])
            cols["crank"].append(truth)
            cols["run"].append(np.full(int(keep.sum()), run_id))
        out = {k: np.concatenate(v) for k, v in cols.items()}
        if out["x"].shape[0] == 0:
            raise ValueError("no training frame: every run is shorter than the warm-up")
        out["has_crank"] = crank is not None
        return out

    def fit_runs(
        self,
        runs: Sequence[tuple[np.ndarray, np.ndarray, int]],
        *,
        crank: Sequence[np.ndarray] | None = None,
        epoch_callback: Callable[[int, float, float], None] | None = None,
        time_budget_s: float | None = None,
        **settings: Any,
    ) -> StructuredEstimator:
        """Train on a pipeline's training runs ``[(points, reactions, k0), ...]`` and, for the
        auxiliary loss, the true crank states of the same frames (``crank``, one (n, 3) array
        per run; without it the auxiliary loss is off). ``settings`` override
        :data:`DEFAULT_TRAINING`; ``time_budget_s`` [s] caps the wall time of both stages
        (the force stage gets 80 % of it). ``fine_tune=True`` starts from the current
        correction weights and input scaling (e.g. a retargeted sensor on a little data of
        its new linkage) instead of a zero correction."""
        unknown = sorted(set(settings) - set(DEFAULT_TRAINING))
        if unknown:
            raise ValueError(f"unknown training settings {unknown}; allowed: "
                             f"{', '.join(DEFAULT_TRAINING)}")  # fmt: skip
        cfg = {**DEFAULT_TRAINING, **settings}
        t0 = time.perf_counter()
        arrays = self.training_arrays(runs, crank, warmup_frames=int(cfg["warmup_frames"]))
        n_runs = int(arrays["run"].max()) + 1
        n_val = int(round(n_runs * float(cfg["val_fraction"])))
        if n_runs - n_val < 1:
            raise ValueError(f"{n_runs} run(s) are too few for val_fraction={cfg['val_fraction']}")
        val = arrays["run"] >= n_runs - n_val
        train = ~val if n_val else np.ones_like(val)
        if not n_val:
            val = train
        self.force_scale = arrays["y"][train].std(axis=0)
        self.force_scale[~(self.force_scale > 0)] = 1.0
        if not cfg["fine_tune"]:  # a fine-tune keeps the input scaling its weights were made for
            x = arrays["x"]
            self.x_mean = x[train].mean(axis=0)
            self.x_scale = x[train].std(axis=0)
            self.x_scale[~(self.x_scale > 1e-12)] = 1.0
        budget = None if time_budget_s is None else float(time_budget_s)
        info = _train_mean(self, arrays, train, val, cfg, budget and 0.8 * budget, epoch_callback)
        left = None if budget is None else max(budget - (time.perf_counter() - t0), 1.0)
        info.update(_train_std(self, arrays, train, val, cfg, left))
        info.update(
            settings=cfg,
            frames=int(train.sum()),
            val_frames=int(val.sum()) if n_val else 0,
            runs=n_runs,
            train_seconds=round(time.perf_counter() - t0, 3),
            time_budget_s=budget,
        )
        self.training_info = info
        self.reset()
        return self

    # ------------------------------------------------------------------ persistence
    def config(self) -> dict[str, Any]:
        return {
            "history": self.history,
            "dense": self.dense,
            "stride": self.stride,
            "inputs": list(self.inputs),
            "lags": [int(v) for v in self.lags],
            "hidden": list(self.hidden),
            "correct": self.correct,
            "std_hidden": list(self.std_hidden),
            "modes": [dict(m) for m in self.modes],
            "exposure_s": self.exposure_s,
            "calibrate": self.calibrate,
            "window": self.window,
            "harmonics": self._kalman.harmonics,
            "net_of_load": self.net_of_load,
        }

    def state(self) -> dict[str, Any]:
        import torch

        def t(a):
            return torch.from_numpy(np.array(a, dtype=np.float64))

        out: dict[str, Any] = {
            "params": _params_state(self.params),
            "x_mean": t(self.x_mean),
            "x_scale": t(self.x_scale),
            "force_scale": t(self.force_scale),
            "training": copy.deepcopy(self.training_info),
        }
        if self.std_params is not None:
            out.update(
                std_params=_params_state(self.std_params),
                std_mean=t(self.std_mean),
                std_scale=t(self.std_scale),
                std_calibration=t(self.std_calibration),
            )
        return out

    @classmethod
    def from_config(
        cls,
        config: Mapping[str, Any],
        *,
        mechanism: FourBarMechanism,
        frame_rate: float,
        state: Mapping[str, Any] | None = None,
    ) -> StructuredEstimator:
        # Files from before ``net_of_load`` were trained on the filter's motion as it is.
        est = cls(mechanism, frame_rate=frame_rate, **{"net_of_load": False, **config})
        if state:
            params = _params_from_state(state["params"])
            shapes = [w.shape for w, _ in est.params]
            if [w.shape for w, _ in params] != shapes:
                raise ValueError(f"the saved network's layers {[w.shape for w, _ in params]} do "
                                 f"not fit this configuration {shapes}")  # fmt: skip
            est.params = params
            est.x_mean = np.asarray(state["x_mean"], dtype=float)
            est.x_scale = np.asarray(state["x_scale"], dtype=float)
            est.force_scale = np.asarray(state["force_scale"], dtype=float)
            est.training_info = dict(state.get("training") or {})
            if "std_params" in state:
                est.std_params = _params_from_state(state["std_params"])
                est.std_mean = np.asarray(state["std_mean"], dtype=float)
                est.std_scale = np.asarray(state["std_scale"], dtype=float)
                est.std_calibration = np.asarray(state["std_calibration"], dtype=float)
        return est


# ====================================================================== training stages
def _batches(n: int, size: int, gen) -> list:
    import torch

    perm = torch.randperm(n, generator=gen)
    return [perm[i : i + size] for i in range(0, n, size)]


def _torch_closed_form(mechanism: Linkage) -> Callable[..., Any]:
    """The mechanism's differentiable reactions (its closed-form module's
    ``ground_reactions_torch``), which training runs end to end through.

    Raises:
        ValueError: for a mechanism without one (train on a four-bar and retarget instead).
    """
    module = getattr(type(mechanism), "closed_form", None)
    fn = getattr(module, "ground_reactions_torch", None)
    if fn is None:
        raise ValueError(
            f"training a structured sensor needs the mechanism's reactions in torch, which a "
            f"{mechanism.type} does not provide; retarget a trained one (retarget_sensor, or "
            "make_sensor('structured', mechanism=...)) or train a zoo sensor on its data"
        )
    return fn


def _train_mean(est, arrays, train, val, cfg, budget, epoch_callback) -> dict[str, Any]:
    """Stage 1: the correction MLP, end to end through the torch inverse dynamics."""
    import torch

    ground_reactions_torch = _torch_closed_form(est.mechanism)

    def tensors(mask):
        xs = (arrays["x"][mask] - est.x_mean) / est.x_scale
        return tuple(
            torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64))
            for a in (xs, arrays["base"][mask], arrays["y"][mask], arrays["crank"][mask],
                      arrays["scale"][mask])
        )  # fmt: skip

    tr, va = tensors(train), tensors(val)
    fscale = torch.from_numpy(est.force_scale)
    step = torch.from_numpy(_STATE_STEP)
    aux_scale = torch.from_numpy(_AUX_SCALES)
    aux_w = float(cfg["aux_weight"]) if arrays["has_crank"] else 0.0
    mech = est.mechanism

    def losses(module, x, base, y, crank, scale):
        out = module(x)
        if est.correct == "state":
            s = base + out * step
            f = ground_reactions_torch(mech, s[:, 0], s[:, 1], s[:, 2])
            aux = (((s - crank) / aux_scale) ** 2).mean() if aux_w else torch.zeros(())
        else:
            f = ground_reactions_torch(mech, base[:, 0], base[:, 1], base[:, 2])
            f = f + out * (_FORCE_STEP * fscale)
            aux = torch.zeros(())
        force = (((f - y) / scale) ** 2).mean()
        return force, aux

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(cfg["seed"]))
        module = _torch_mlp(
            est.n_features, est.hidden, 3 if est.correct == "state" else est.n_forces
        )
        if cfg["fine_tune"]:
            _load_module(module, est.params)
        gen = torch.Generator().manual_seed(int(cfg["seed"]))
        opt = torch.optim.AdamW(
            module.parameters(), lr=float(cfg["lr"]), weight_decay=float(cfg["weight_decay"])
        )
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=int(cfg["epochs"]))
        t0 = time.perf_counter()
        with torch.no_grad():
            start = float(losses(module, *va)[0])
        best, best_epoch, best_state, since = start, -1, copy.deepcopy(module.state_dict()), 0
        hist: dict[str, list[float]] = {"train_loss": [], "val_loss": []}
        stop = "epochs"
        for epoch in range(int(cfg["epochs"])):
            module.train()
            total, count = 0.0, 0
            for idx in _batches(tr[0].shape[0], int(cfg["batch_size"]), gen):
                opt.zero_grad(set_to_none=True)
                force, aux = losses(module, *(a[idx] for a in tr))
                (force + aux_w * aux).backward()
                opt.step()
                total += float(force.detach()) * idx.shape[0]
                count += idx.shape[0]
            sched.step()
            module.eval()
            with torch.no_grad():
                v = float(losses(module, *va)[0])
            hist["train_loss"].append(total / count)
            hist["val_loss"].append(v)
            if epoch_callback is not None:
                epoch_callback(epoch, total / count, v)
            if v < best:
                best, best_epoch, since = v, epoch, 0
                best_state = copy.deepcopy(module.state_dict())
            else:
                since += 1
            if since >= int(cfg["patience"]):
                stop = "patience"
                break
            if budget is not None and time.perf_counter() - t0 > budget:
                stop = "time_budget"
                break
        module.load_state_dict(best_state)
    est.params = _module_params(module)
    return {
        "val_force_loss_filter": start,
        "val_force_loss": best,
        "best_epoch": best_epoch,
        "epochs": len(hist["train_loss"]),
        "stop_reason": stop,
        "history": hist,
    }


def _train_std(est, arrays, train, val, cfg, budget) -> dict[str, Any]:
    """Stage 2: the log-std MLP by Gaussian NLL on the frozen model's residuals, then one
    calibration scale per force on the validation frames."""
    import torch

    x = arrays["x"]
    resid = (est._head(x, arrays["base"]) - arrays["y"]) / est.force_scale
    z = np.concatenate([x, np.log(arrays["kstd"] / est.force_scale)], axis=-1)
    est.std_mean = z[train].mean(axis=0)
    est.std_scale = z[train].std(axis=0)
    est.std_scale[~(est.std_scale > 1e-12)] = 1.0
    zs = (z - est.std_mean) / est.std_scale

    def t(a):
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64))

    ztr, rtr, zva, rva = t(zs[train]), t(resid[train]), t(zs[val]), t(resid[val])

    def nll(module, zz, rr):
        log_s = module(zz)
        return (log_s + 0.5 * rr**2 * torch.exp(-2.0 * log_s)).mean()

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(cfg["seed"]) + 1)
        module = _torch_mlp(zs.shape[1], est.std_hidden, est.n_forces)
        with torch.no_grad():  # start at the residuals' overall spread
            module[-1].bias.copy_(torch.log(torch.sqrt((rtr**2).mean(0))))
        gen = torch.Generator().manual_seed(int(cfg["seed"]) + 1)
        opt = torch.optim.Adam(module.parameters(), lr=float(cfg["lr"]))
        t0 = time.perf_counter()
        best, best_state, since, epochs = math.inf, None, 0, 0
        for _ in range(int(cfg["std_epochs"])):
            module.train()
            for idx in _batches(ztr.shape[0], int(cfg["batch_size"]), gen):
                opt.zero_grad(set_to_none=True)
                nll(module, ztr[idx], rtr[idx]).backward()
                opt.step()
            epochs += 1
            module.eval()
            with torch.no_grad():
                v = float(nll(module, zva, rva))
            if v < best:
                best, best_state, since = v, copy.deepcopy(module.state_dict()), 0
            else:
                since += 1
            if since >= int(cfg["patience"]):
                break
            if budget is not None and time.perf_counter() - t0 > budget:
                break
        module.load_state_dict(best_state)
    est.std_params = _module_params(module)
    est.std_calibration = np.ones(est.n_forces)
    sigma = est._std(x[val], arrays["kstd"][val])
    est.std_calibration = _calibration_scale(np.abs(resid[val] * est.force_scale) / sigma)
    return {"std_epochs": epochs, "val_nll": best,
            "std_calibration": est.std_calibration.tolist()}  # fmt: skip


def _calibration_scale(z: np.ndarray) -> np.ndarray:
    """Per-column scale c of the std so that ``|error| / (c sigma)`` covers about 68 % within
    1 and 95 % within 2: the c in a fine grid that minimises the squared misses of both."""
    grid = np.exp(np.linspace(np.log(0.3), np.log(3.0), 241))
    out = np.ones(z.shape[1])
    for j in range(z.shape[1]):
        zz = np.sort(z[:, j])
        c1 = np.searchsorted(zz, grid[:, None] * 1.0) / zz.size
        c2 = np.searchsorted(zz, grid[:, None] * 2.0) / zz.size
        miss = (c1[:, 0] - 0.683) ** 2 + (c2[:, 0] - 0.954) ** 2
        out[j] = grid[int(np.argmin(miss))]
    return out


# ====================================================================== pipelines
def structured_sensor(
    *,
    mechanism: FourBarMechanism | None = None,
    frame_rate: float = 60.0,
    name: str = "structured",
    description: str = "",
    **config: Any,
) -> SensorPipeline:
    """An (untrained) structured sensor: :class:`StructuredEstimator` (``config``: its keyword
    arguments) on the built-in ``kalman`` sensor's filter settings (the camera correction
    estimated with the crank state, the start-up window); with ``calibrate=False``, the
    camera self-calibration step before it instead."""
    mech = FourBarMechanism() if mechanism is None else mechanism
    est = StructuredEstimator(mech, frame_rate=frame_rate, **{**KALMAN_ONLINE, **config})
    return SensorPipeline(
        est,
        mechanism=mech,
        frame_rate=frame_rate,
        steps=() if est.calibrate else (SelfCalibration(mech),),
        name=name,
        description=description
        or f"kalman filter + learned {est.correct} correction over {est.history} frames + "
        "closed-form inverse dynamics"
        + (", camera correction estimated with the crank state" if est.calibrate
           else ", self-calibrated points"),
    )  # fmt: skip


def with_joint_calibration(sensor: SensorPipeline) -> SensorPipeline:
    """A structured sensor whose filter estimates the camera correction jointly with the crank
    state from the first frame and learns the cyclic load (the built-in ``kalman`` sensor's
    settings) instead of a ``SelfCalibration`` step that refits and restarts; the same trained
    networks.

    Networks trained on a filter without the load (``harmonics`` 0, the shipped file) read the
    filter's motion net of the learned load (``net_of_load``): without a cyclic load that is the
    motion they were trained on, and under one they no longer take the predicted ripple for a
    transient (docs/learned.md). Networks trained on a harmonic filter keep theirs.
    """
    est = sensor.estimator
    if not isinstance(est, StructuredEstimator):
        raise ValueError(
            f"sensor {sensor.name!r} ({type(est).__name__}) is not a structured sensor"
        )
    if est.calibrate:
        return sensor
    trained = est.config()
    config = {**trained, **KALMAN_ONLINE}
    if trained["harmonics"]:
        config["harmonics"] = trained["harmonics"]  # the filter the networks know
    else:
        config["net_of_load"] = True
    new = type(est).from_config(
        config, mechanism=sensor.mechanism, frame_rate=sensor.frame_rate, state=est.state()
    )
    return SensorPipeline(
        new,
        mechanism=sensor.mechanism,
        frame_rate=sensor.frame_rate,
        steps=[s for s in sensor.steps if not isinstance(s, SelfCalibration)],
        name=sensor.name,
        description=sensor.description,
        info=sensor.info,
        machine=sensor.machine,
    )


def retarget_sensor(
    sensor: SensorPipeline,
    *,
    mechanism: FourBarMechanism,
    frame_rate: float | None = None,
    name: str | None = None,
    machine: Mapping[str, Any] | None = None,
) -> SensorPipeline:
    """A trained structured sensor for another linkage (and frame rate) without retraining:
    the same networks, the physics head, filter and self-calibration of ``mechanism``."""
    est = sensor.estimator
    if not isinstance(est, StructuredEstimator):
        raise ValueError(
            f"sensor {sensor.name!r} ({type(est).__name__}) is not a structured sensor: only "
            "a physics head can take another mechanism"
        )
    fps = sensor.frame_rate if frame_rate is None else float(frame_rate)
    steps = [type(s).from_config(s.config(), mechanism=mechanism) for s in sensor.steps]
    return SensorPipeline(
        est.retarget(mechanism, frame_rate=fps),
        mechanism=mechanism,
        frame_rate=fps,
        steps=steps,
        name=name or sensor.name,
        description=sensor.description,
        info={**sensor.info, "retargeted_from": sensor.mechanism.to_dict()},
        machine=machine,
    )


def train_structured(
    sensor: SensorPipeline,
    data: Mapping[str, Any],
    *,
    time_budget_s: float | None = None,
    source: str = "",
    **settings: Any,
) -> SensorPipeline:
    """Train a structured sensor on a dataset (``points``, ``reactions``, ``crank``,
    ``episode``), through its preprocessing steps exactly as at inference; returns it.
    ``settings``: see :data:`DEFAULT_TRAINING`."""
    from vsensor_env.datasets.format import dataset_frame_rate, dataset_mechanism

    if not isinstance(sensor.estimator, StructuredEstimator):
        raise ValueError(f"sensor {sensor.name!r} is not a structured sensor")
    sensor.check_compatible(
        mechanism=dataset_mechanism(data), frame_rate=dataset_frame_rate(data),
        source=source or "the training data",
    )  # fmt: skip
    points, episode = data["points"], data.get("episode")
    runs = sensor.training_runs(points, data["reactions"], episode=episode)
    crank = None
    if data.get("crank") is not None:  # the same frames of the true crank state, per segment
        true_crank = np.asarray(data["crank"], dtype=float)
        starts = iter(s for s, _ in episode_runs(episode, len(points)))
        crank, start = [], 0
        for _, reactions, k0 in runs:
            if k0 == 0:  # a run's segments come in order, the first from its frame 0
                start = next(starts)
            crank.append(true_crank[start : start + len(reactions)])
    sensor.estimator.fit_runs(runs, crank=crank, time_budget_s=time_budget_s, **settings)
    info = sensor.estimator.training_info
    sensor.info.update(
        trained_on=source,
        train_seconds=info["train_seconds"],
        epochs=info["epochs"],
        best_epoch=info["best_epoch"],
        stop_reason=info["stop_reason"],
        best_val_loss=info["val_force_loss"],
        time_budget_s=time_budget_s,
    )
    sensor.reset()
    return sensor
