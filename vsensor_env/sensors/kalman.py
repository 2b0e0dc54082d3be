"""State-estimation virtual sensor: an adaptive Kalman filter (causal) and smoother (offline).

The four-bar has one degree of freedom, so its ground reactions are a closed-form function of
the crank angle, speed and acceleration (:func:`vsensor_env.physics.dynamics.inverse_dynamics`).
:class:`KalmanEstimator` estimates that state from the tracked joints and turns it into forces.

Model (frame k at t = k / fps, dt = 1 / fps; docs/kalman.md has the derivation):

* State ``x = (theta, omega, alpha)``: crank angle [rad, unwrapped], speed [rad/s] and the
  acceleration over the last frame interval [rad/s^2] (the env's drive ramps the speed linearly
  over each frame, so the acceleration is constant between frames).
* Motion modes, mixed by an interacting multiple model (IMM) filter:

  - ``constant_speed``: ``alpha = 0``, the speed drifts as white acceleration noise ``q``;
  - ``accelerating``: ``alpha`` is a random walk with increments of variance ``q dt`` at each
    frame (``theta += omega dt + alpha dt^2/2``, ``omega += alpha dt`` with the new ``alpha``).

  Each mode has a mean sojourn time; the mode probabilities follow the innovation likelihoods,
  so the process noise adapts online: low in holds, high through fast transitions.
* Cyclic load (``harmonics``, 1 in the built-in sensor): a load that repeats every revolution
  makes the speed ripple at harmonics of the crank angle. The acceleration is modelled as
  ``U(theta) + r`` with ``U`` a few learned harmonics of the angle: the accelerating modes'
  random walk is around ``U``, the constant-speed mode's acceleration is ``U``. ``U`` is learned
  from the angle measurements themselves (the acceleration of a quadratic fit to the last 11,
  regressed on the harmonics by least mean squares), not from the filter's belief, and each
  harmonic is shrunk by its significance (:meth:`KalmanEstimator._learn_load`). With the camera
  correction the 11 angles are kept on its current map: its early, noisy steps would otherwise
  reach the fits as an acceleration twice per revolution.
* Measurement: P1 and P2 [mm] through the exact kinematics,
  ``z = 1000 (p1(theta), p2(theta)) + v``. Points are P - P0, so the centroid noise of P0 is in
  all four coordinates: ``cov(v) = s R0`` with ``R0 = [[2I, I], [I, 2I]]`` (equal, independent
  noise on each marker). The measurement depends on the angle only, so the extended Kalman
  update reduces to one scalar measurement of the angle (Gauss-Newton on the frame's points,
  linearised at the predicted angle): ``y = theta_lin + b / J`` with variance ``s / J``, where
  ``J = g' R0^-1 g`` and ``g = dz/dtheta``. What the angle cannot explain (the residual
  orthogonal to ``g``, 3 degrees of freedom) is pure measurement noise, and its running mean
  sets ``s`` from the data.
* Lost markers (NaN): a joint that is lost drops out of the measurement; with both lost the
  filter predicts. Estimates are still given, with a wider standard deviation.
* Forces: ``inverse_dynamics(theta, omega, alpha)`` of the combined state. Their standard
  deviation propagates each mode's mean and covariance through the Jacobian of the inverse
  dynamics (linear in ``alpha`` and in ``omega^2`` at a fixed angle, so two of its three
  columns are exact) and reports the Gaussian-equivalent std of the mixture's central
  interval (the sigma whose +- 1.5 sigma holds the mixture's 86.6 %, see :func:`_mixture_std`).

The smoother (``smoother=True``, offline) runs the IMM forwards and backwards in time, takes the
normalised product of the two mode probabilities as each frame's smoothed mode probability and
their expected process noise as a first guess, runs a Rauch-Tung-Striebel smoother on the
accelerating model with it, then refits the process noise of each frame from the smoothed
acceleration increments (one expectation-maximisation step, pooled over a 0.1 s window) and
smooths again.

Why no library: pykalman, filterpy and simdkalman were considered. simdkalman vectorises many
linear filters and has no nonlinear measurement or adaptive noise; pykalman is linear or
unscented with offline EM for the noise; filterpy has an EKF and an IMM but runs generic numpy
matrices (tens of microseconds per step for 3 x 3 matrices, several times the 50 us budget with
three modes) and is unmaintained since 2018. The reduction to a scalar angle measurement makes
the filter a few hundred float operations, written here in plain Python.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from vsensor_env.physics.joints import (
    float_functions,
    ground_reactions,
    inverse_dynamics,
)
from vsensor_env.physics.linkage import Linkage
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.pipeline import Estimator

__all__ = [
    "DEFAULT_MAX_COAST_S",
    "KALMAN_ONLINE",
    "DEFAULT_MODES",
    "MODE_KINDS",
    "KalmanEstimator",
    "MIXTURE_STD_RULES",
    "force_std",
    "reaction_jacobian",
]

MODE_KINDS = ("constant_speed", "accelerating")
#: The IMM's motion modes: kind, process noise q and mean sojourn time [s]. ``q`` is the
#: spectral density of the white acceleration [rad^2/s^3] (constant_speed) or of the
#: acceleration's random walk [rad^2/s^5] (accelerating). See docs/kalman.md for the choice.
DEFAULT_MODES: tuple[dict[str, Any], ...] = (
    {"kind": "constant_speed", "q": 1e-4, "sojourn_s": 10.0},
    {"kind": "accelerating", "q": 100.0, "sojourn_s": 0.83},
    {"kind": "accelerating", "q": 2000.0, "sojourn_s": 0.33},
)
#: Prior of the centroid-noise variance s [mm^2] per marker coordinate: its std [mm] and its
#: weight in degrees of freedom (one frame of both joints has 3). It only matters for the
#: first frames; the data take over after that.
_NOISE_PRIOR_MM = 1.0
_NOISE_PRIOR_DOF = 3.0
#: The noise estimate is the a-posteriori residual (what the camera correction cannot explain;
#: the a-priori residuals of the first frames, under a camera still being corrected, would
#: stay in it for the whole run). While the map is still far off, the filter hands over to it
#: from the a-priori residuals with this time constant [s], and the correction's own first
#: steps are damped the same way with ``_CAL_DAMPING_S`` [s] (Levenberg-Marquardt-like).
_NOISE_HANDOVER_S = 0.25
_CAL_DAMPING_S = 0.05
#: Floor of the a-posteriori noise variance [mm^2 per degree of freedom].
_NOISE_FLOOR_MM2 = 1e-6
#: Initial standard deviations of speed [rad/s] and acceleration [rad/s^2].
_INITIAL_STD = (30.0, 50.0)
#: Gauss-Newton on the frame's points re-linearises while its step exceeds this [rad]: at
#: start-up, when the predicted angle is still uncertain. Below it the linearisation error is
#: about step^3 / 6 (1e-4 rad), far below the angle noise of one frame (~0.02 rad).
_RELINEARISE_RAD = 0.1
_MAX_ITERATIONS = 6
#: Step [rad] of the finite difference of the forces in the angle.
_ANGLE_STEP = 1e-6
#: Step [rad] of the finite difference of the joint paths' derivatives (their curvature).
_CURVATURE_STEP = 1e-4
#: Variance kept on the pinned acceleration of the constant-speed mode [rad^2/s^4].
_PINNED_VAR = 1e-10
#: Smoother: the process noise [rad^2/s^5] that stands for the constant-speed mode in the
#: Rauch-Tung-Striebel pass (all modes become random-walk accelerations there), the number of
#: expectation-maximisation refits of the per-frame process noise, the std [s] of the
#: Gaussian window that pools the smoothed increments, and the floor of the refitted noise.
_SMOOTH_CV_Q = 0.01
_EM_ITERATIONS = 1
_EM_WINDOW_S = 0.1
_EM_FLOOR_Q = 1e-3
#: Joint camera self-calibration (``calibrate=True``): prior std of the entries of the 2 x 2
#: correction of the plane map [-] (the nominal camera is the identity; the Table 3 draws are
#: up to about 0.2 off).
_CAL_PRIOR_STD = 0.2
#: Gating. A frame is treated as lost when its orthogonal residual (what the angle cannot
#: explain) exceeds this many times its expected value under the noise and the calibration
#: uncertainty, or when its angle innovation exceeds ``_GATE_SIGMA`` predicted stds.
_GATE_RESIDUAL = 25.0
_GATE_SIGMA = 6.0
_GATE_SIGMA_SQ = _GATE_SIGMA * _GATE_SIGMA
#: After this many consecutive frames rejected by the innovation gate alone (the residual
#: test passed: the frame is consistent with the linkage) the filter restarts from the data.
_GATE_RESTART = 5
#: A coordinate farther than this from P0 [multiples of the linkage's reach] is not a
#: measurement of this linkage (a glitch, or garbage such as 1e300).
_RANGE_REACH = 3.0
#: Default bound [s] of predicting through frames without a measurement; then NaN.
DEFAULT_MAX_COAST_S = 1.0
#: Cyclic load (``harmonics``): the memory [s] of the learned harmonic coefficients, the most
#: harmonics, and the crank speed [rad/s] below which the load term fades out (a crank at
#: rest has no cyclic acceleration: ``(omega / _LOAD_FADE_RAD_S)^2``, capped at 1).
DEFAULT_HARMONIC_MEMORY_S = 2.0
_MAX_HARMONICS = 4
_LOAD_FADE_RAD_S = 3.0
_LOAD_FADE_SQ = _LOAD_FADE_RAD_S * _LOAD_FADE_RAD_S
#: Half-width [frames] of the quadratic fit the cyclic load is learned from, and the least
#: response of that fit to a harmonic for it to be learned.
_SG_HALF = 5
_SG_SIZE = 2 * _SG_HALF + 1
_SG_MIN_GAIN = 0.3
#: How many times its noise variance a harmonic's squared amplitude is shrunk against.
_LOAD_SIGNIFICANCE = 16.0
#: Weight [frames] of the coefficients' prior (zero) in the least-squares start.
_LOAD_PRIOR_SAMPLES = 1.0
#: The built-in causal ``kalman`` sensor's settings beyond the estimator's defaults: the camera
#: correction estimated jointly with the crank state from the first frame, and estimates from
#: the third frame of a run on (two frames measure a speed; one frame does not).
KALMAN_ONLINE: dict[str, Any] = {"calibrate": True, "window": 3, "harmonics": 1}
#: The tracker's confidence in a marker [0, 1] below which its centroid variance stops growing:
#: a marker at confidence c counts with variance 1 / c^2 (2x the std at the tracker's 0.5).
_MIN_CONFIDENCE = 0.25
#: A camera correction moves the cyclic load's window of past angles with it
#: (:meth:`KalmanEstimator._calibration_update`) while it moves the frame's angle by more than
#: this fraction of the angle's noise std: about the first second of a run (55 frames of the
#: benchmark's). Later corrections are smaller still, and carrying them back is as good as not
#: (the same scores over 20 noise seeds of three scenarios) for a loop of 11 frames each frame.
_REMAP_MIN = 0.01
_REMAP_MIN_SQ = _REMAP_MIN * _REMAP_MIN


def marker_variance_factors(confidence: Any) -> tuple[float, float, float] | None:
    """The centroid variance of P0, P1, P2 as multiples of the filter's noise, from the
    tracker's per-marker confidence (3,) in [0, 1]: ``1 / c^2`` for ``0 < c < 1`` (at least
    :data:`_MIN_CONFIDENCE`), 1 for a fully confident marker and for one not measured
    (``c = 0``: lost, its coordinates NaN; or P0 held at its fixed place). None when all
    are 1 (the filter's own model, bit for bit)."""
    if confidence is None:
        return None
    c = [float(v) for v in np.asarray(confidence, dtype=float).reshape(-1)]
    if len(c) != 3:
        raise ValueError(f"confidence must have 3 values (P0, P1, P2), got {len(c)}")
    out = tuple(1.0 / max(v, _MIN_CONFIDENCE) ** 2 if 0.0 < v < 1.0 else 1.0 for v in c)
    return None if out == (1.0, 1.0, 1.0) else out  # type: ignore[return-value]


def _marker_weights(var: tuple[float, float, float], see1: bool, see2: bool) -> tuple:
    """``(w11, w12, w22)``: R^-1 of the P0-relative points P1, P2 for marker variances
    ``var`` (P0, P1, P2, in units of the noise), cov = [[v0 + v1, v0], [v0, v0 + v2]] with
    both seen; one seen: its own ``1 / (v0 + vi)``. All 1: ``(2/3, -1/3, 2/3)``, the
    filter's R0^-1."""
    v0, v1, v2 = var
    if see1 and see2:
        det = v0 * v1 + v0 * v2 + v1 * v2
        return (v0 + v2) / det, -v0 / det, (v0 + v1) / det
    return 1.0 / (v0 + v1), 0.0, 1.0 / (v0 + v2)


def _confidence_rows(confidence: Any, n: int) -> list | None:
    """Per-frame :func:`marker_variance_factors` of a run's (n, 3) confidences (None: all 1)."""
    if confidence is None:
        return None
    conf = np.asarray(confidence, dtype=float)
    if conf.shape != (n, 3):
        raise ValueError(f"confidence must have shape ({n}, 3) (P0, P1, P2), got {conf.shape}")
    rows = [marker_variance_factors(c) for c in conf]
    return None if all(r is None for r in rows) else rows


#: Upper-triangle entries of a 3 x 3 covariance, in the order the filter stores them.
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _check_modes(modes: Sequence[Mapping[str, Any]]) -> tuple[dict[str, Any], ...]:
    out = []
    for i, mode in enumerate(modes):
        if not isinstance(mode, Mapping):
            raise ValueError(f"modes[{i}]={mode!r} must be a dict with kind, q and sojourn_s")
        kind, q, tau = mode.get("kind"), mode.get("q"), mode.get("sojourn_s")
        if kind not in MODE_KINDS:
            raise ValueError(f"modes[{i}]['kind']={kind!r} must be one of {MODE_KINDS}")
        for name, value in (("q", q), ("sojourn_s", tau)):
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value) and value > 0)
            ):
                raise ValueError(f"modes[{i}][{name!r}]={value!r} must be a positive number")
        out.append({"kind": kind, "q": float(q), "sojourn_s": float(tau)})
    if not out:
        raise ValueError("modes must hold at least one motion mode")
    return tuple(out)


def force_std(mechanism: FourBarMechanism, state, cov) -> np.ndarray:
    """1-sigma std [N] of the reactions for Gaussian crank states ``(theta, omega, alpha)``
    with covariance ``cov``: ``(3,)``/``(3, 3)`` give ``(4,)``, ``(n, 3)``/``(n, 3, 3)`` give
    ``(n, 4)``. First-order propagation through the inverse dynamics (see :func:`_jacobian`).
    """
    state = np.asarray(state, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if state.ndim == 1:
        th, w, al = (float(v) for v in state)
        comps = [(1.0, 0.0, 0.0, 0.0, *(float(cov[a, b]) for a, b in _UPPER))]
        _, dth, dw, dal = reaction_jacobian(mechanism, th, w, al)
        return np.array([_mixture_std(c, comps) for c in zip(dth, dw, dal)])
    _, dth, dw, dal = reaction_jacobian(mechanism, state[:, 0], state[:, 1], state[:, 2])
    d = tuple(np.stack(c, -1) for c in (dth, dw, dal))
    return _mixture_std_batch(d, state, state[:, None, :], cov[:, None], None)


@functools.lru_cache(maxsize=16)  # a few linkages per process at most; keep it bounded
def reaction_table(mechanism: FourBarMechanism) -> ReactionTable:
    """The :class:`ReactionTable` of a mechanism, built once per process (25 ms)."""
    return ReactionTable(mechanism)


def reaction_jacobian(mechanism: FourBarMechanism, theta, omega, alpha) -> tuple:
    """Reactions and their derivatives in the crank state: ``(F, dF/dtheta, dF/domega,
    dF/dalpha)``, each a tuple of the 4 components (floats for float states, arrays of the
    state's shape otherwise). ``dF/domega`` and ``dF/dalpha`` are exact (see
    :func:`_jacobian`), ``dF/dtheta`` a forward difference."""
    f0, fa, fw, ft = _jacobian_samples(mechanism, theta, omega, alpha)
    if isinstance(omega, float):
        w_safe = omega if omega != 0.0 else 1.0
    else:
        w_safe = np.where(np.asarray(omega) != 0.0, omega, 1.0)
    d = [_jacobian(f0[i], fa[i], fw[i], ft[i], w_safe) for i in range(len(f0))]
    return f0, tuple(x[0] for x in d), tuple(x[1] for x in d), tuple(x[2] for x in d)


class ReactionTable:
    """The reactions' coefficients over one crank revolution, for a fast Jacobian.

    At a fixed angle the reactions are ``A(theta) alpha + B(theta) omega^2 + C(theta)``; this
    tabulates ``A, B, C`` and their angle derivatives at ``size`` angles over ``[0, 2 pi)``
    (exact closed form, derivatives by a 1e-6 rad forward difference) and interpolates them
    linearly, so the Jacobian ``(dF/dtheta, dF/domega, dF/dalpha)`` of a frame costs a table
    look-up instead of four evaluations of the inverse dynamics. With 4096 angles the
    interpolation error is below 1e-5 of each derivative's range.
    """

    def __init__(self, mechanism: FourBarMechanism, *, size: int = 4096) -> None:
        self.size = int(size)
        th = np.arange(self.size) * (2.0 * math.pi / self.size)
        cols = []
        for t in (th, th + _ANGLE_STEP):
            c = np.stack(ground_reactions(mechanism, t, 0.0 * t, 0.0 * t), -1)
            a = np.stack(ground_reactions(mechanism, t, 0.0 * t, 0.0 * t + 1.0), -1) - c
            b = np.stack(ground_reactions(mechanism, t, 0.0 * t + 1.0, 0.0 * t), -1) - c
            cols.append(np.concatenate([a, b, c], axis=1))
        # A, B and the angle derivatives of A, B, C: (n, 5 k) for k reactions (20 for the
        # four-bar's 4); C itself is never needed
        self._k = k = cols[0].shape[1] // 3
        values = np.concatenate([cols[0][:, : 2 * k], (cols[1] - cols[0]) / _ANGLE_STEP], axis=1)
        values = np.vstack([values, values[:1]])  # one more row: the revolution wraps
        self._values = values
        self._slopes = np.diff(values, axis=0)
        self._rows = [tuple(r) for r in values[:-1].tolist()]
        self._drows = [tuple(r) for r in self._slopes.tolist()]
        self._scale = self.size / (2.0 * math.pi)

    def jacobian(self, theta: float, omega: float, alpha: float) -> tuple:
        """One state (floats) -> ``(dF/dtheta, dF/domega, dF/dalpha)``, each 4 floats."""
        u = (theta % (2.0 * math.pi)) * self._scale
        i = int(u)
        if i >= self.size:  # theta a hair below 2 pi
            i = self.size - 1
        f = u - i
        v = [r + f * d for r, d in zip(self._rows[i], self._drows[i])]
        w2 = omega * omega
        two_w = 2.0 * omega
        n = self._k
        return (
            tuple(v[2 * n + k] * alpha + v[3 * n + k] * w2 + v[4 * n + k] for k in range(n)),
            tuple(two_w * v[n + k] for k in range(n)),
            tuple(v[:n]),
        )

    def jacobian_batch(self, theta, omega, alpha) -> tuple:
        """Arrays (n,) -> ``(dF/dtheta, dF/domega, dF/dalpha)``, each (n, 4); the same numbers
        as :meth:`jacobian` frame by frame."""
        th = np.asarray(theta, dtype=float)
        u = np.mod(th, 2.0 * math.pi) * self._scale
        i = np.minimum(u.astype(int), self.size - 1)
        f = (u - i)[:, None]
        v = self._values[i] + f * self._slopes[i]
        w = np.asarray(omega, dtype=float)[:, None]
        al = np.asarray(alpha, dtype=float)[:, None]
        n = self._k
        return (
            v[:, 2 * n : 3 * n] * al + v[:, 3 * n : 4 * n] * (w * w) + v[:, 4 * n : 5 * n],
            2.0 * w * v[:, n : 2 * n],
            v[:, 0:n],
        )


def _mixture_std_batch(d, state, mode_states, mode_covs, weights, rule="central") -> np.ndarray:
    """Arrays: the Jacobian ``d`` (3 arrays (n, 4)), combined states (n, 3), per-mode means
    (n, M, 3), covariances (n, M, 3, 3) and weights (n, M) (None: one mode) -> std (n, 4)."""
    comps = []
    for j in range(mode_states.shape[1]):
        dx = mode_states[:, j] - state
        mu = 1.0 if weights is None else weights[:, j, None]
        # Each entry as a column, to broadcast against the (n, 4) forces.
        c = [mode_covs[:, j, a, b, None] for a, b in _UPPER]
        comps.append((mu, dx[:, 0, None], dx[:, 1, None], dx[:, 2, None], *c))
    return _mixture_std(d, comps, rule)


def _jacobian_samples(mechanism: FourBarMechanism, th, w, al) -> tuple:
    """Reactions at the state, with alpha + 1, with omega = 0 and with theta + step: each a
    tuple of 4 components (floats, or arrays for array states)."""
    return (
        ground_reactions(mechanism, th, w, al),
        ground_reactions(mechanism, th, w, al + 1.0),
        ground_reactions(mechanism, th, 0.0 * w, al),
        ground_reactions(mechanism, th + _ANGLE_STEP, w, al),
    )


def _jacobian(f0, fa, fw, ft, w_safe) -> tuple:
    """``(dF/dtheta, dF/domega, dF/dalpha)`` from the samples (floats or arrays).

    The reactions are ``A(theta) alpha + B(theta) omega^2 + C(theta)``, so ``dF/dalpha =
    F(alpha + 1) - F`` and ``dF/domega = 2 (F - F(omega = 0)) / omega`` are exact (0 when omega
    is 0, with ``w_safe`` = 1 there); dF/dtheta is a forward difference.
    """
    return (ft - f0) / _ANGLE_STEP, 2.0 * (f0 - fw) / w_safe, fa - f0


#: How the std of a force sums up the IMM's modes (:func:`_mixture_std`).
MIXTURE_STD_RULES = ("central", "mean_abs")


def _mixture_std(d, comps, rule: str = "central"):
    """Scale of a reaction under a mixture of Gaussian states (floats or arrays).

    ``comps``: per mode ``(weight, dtheta, domega, dalpha, c00, c01, c02, c11, c12, c22)``, its
    mean minus the combined state and its covariance. Each mode gives the force an offset
    ``m_j`` from the combined estimate and a variance ``v_j``. For one mode the scale is the
    usual std ``sqrt(v + m^2)``. For several, ``rule``:

    * ``"central"``: the Gaussian-equivalent std of the mixture's central interval, the
      ``sigma`` whose ``+- 1.5 sigma`` about the estimate holds the mixture's 86.6 %, as it
      does for one Gaussian (:func:`_central_std`). The coverage is scored at 1 and 2 sigma;
      a heavy-tailed mixture cannot match a Gaussian at both, so it is matched between them.
    * ``"mean_abs"``: ``sum_j w_j sqrt(v_j + m_j^2)``, the mixture's mean-absolute-deviation
      scale (the rule before the central interval; the ``structured`` sensor's std network
      was trained on it). Where one mode dominates, the improbable wide modes still add their
      weight times their width, so the interval is wider than the mixture's.
    """
    d_th, d_w, d_al = d
    # The quadratic form d' P d from the products of d, shared by the modes.
    tt, ww, aa = d_th * d_th, d_w * d_w, d_al * d_al
    tw, ta, wa = 2.0 * d_th * d_w, 2.0 * d_th * d_al, 2.0 * d_w * d_al
    modes = []
    for mu, e_th, e_w, e_al, c00, c01, c02, c11, c12, c22 in comps:
        m = d_th * e_th + d_w * e_w + d_al * e_al
        v = tt * c00 + ww * c11 + aa * c22 + tw * c01 + ta * c02 + wa * c12
        modes.append((mu, m, v))
    if len(modes) == 1 or rule == "mean_abs":
        total = 0.0
        for mu, m, v in modes:
            total = total + mu * (v + m * m) ** 0.5
        return total
    if not isinstance(modes[0][1], float):
        return _central_std_batch(modes)
    if len(modes) == 3:
        return _central_std3(*modes[0], *modes[1], *modes[2])
    return _central_std(modes)


#: The central interval (:func:`_mixture_std`): matched to a Gaussian's at this many sigma,
#: the mass of that interval; Newton's iterations stop after a step below this fraction of
#: the half-width (the root is then about the step's square off: within 0.1 % on the
#: benchmark's runs, at 2-3 evaluations per force).
_CENTRAL_K = 1.5
_CENTRAL_MASS = math.erf(_CENTRAL_K / math.sqrt(2.0))
_CENTRAL_TOL = 1e-2
_CENTRAL_MAX_ITERATIONS = 60
#: Floor of a mode's force variance [N^2] (a mode that does not move the force).
_CENTRAL_MIN_VAR = 1e-24
#: Beyond |m| + this many s every mode holds more than the mass: an upper bracket.
_CENTRAL_EDGE = 3.5
_INV_SQRT2 = 1.0 / math.sqrt(2.0)
_SLOPE = _INV_SQRT2 / math.sqrt(math.pi)


def _central_std(modes: list[tuple[float, float, float]]) -> float:
    """Floats: modes ``(weight, offset m, variance v)`` of a force about its estimate -> the
    std ``t / K`` of the central interval ``[-t, t]`` holding ``_CENTRAL_MASS`` of the mixture.

    ``t`` solves ``sum_j w_j (Phi((t - m_j) / s_j) - Phi((-t - m_j) / s_j)) = mass``: Newton's
    method inside a bracket (bisection when a step leaves it), from ``K`` times the weighted
    geometric mean of the modes' ``sqrt(v + m^2)``, to ``_CENTRAL_TOL``.
    """
    erf, exp = math.erf, math.exp
    terms = []
    t = 1.0
    hi = 0.0
    for mu, m, v in modes:
        if v < _CENTRAL_MIN_VAR:
            v = _CENTRAL_MIN_VAR
        s = math.sqrt(v)
        c = _INV_SQRT2 / s
        terms.append((mu, m, c, mu * _SLOPE / s))
        t *= (v + m * m) ** (0.5 * mu)
        edge = abs(m) + _CENTRAL_EDGE * s
        if edge > hi:
            hi = edge
    t *= _CENTRAL_K
    lo = 0.0
    if t > hi:
        t = 0.5 * hi
    twice = 2.0 * _CENTRAL_MASS
    for _ in range(_CENTRAL_MAX_ITERATIONS):
        excess = -twice
        slope = 0.0
        for mu, m, c, w in terms:
            a, b = (t - m) * c, (t + m) * c
            excess += mu * (erf(a) + erf(b))
            slope += w * (exp(-a * a) + exp(-b * b))
        if excess > 0.0:
            hi = t
        else:
            lo = t
        new = t - 0.5 * excess / slope if slope > 0.0 else -1.0
        if not lo <= new <= hi:
            new = 0.5 * (lo + hi)
        elif abs(new - t) <= _CENTRAL_TOL * new:
            return new / _CENTRAL_K
        t = new
    return t / _CENTRAL_K


def _central_std3(w0, m0, v0, w1, m1, v1, w2, m2, v2) -> float:
    """:func:`_central_std` of three modes, written out (the built-in sensor's hot path with
    ``return_std``): the same arithmetic."""
    erf, exp, sqrt = math.erf, math.exp, math.sqrt
    floor = _CENTRAL_MIN_VAR
    v0, v1, v2 = (v0 if v0 >= floor else floor), (v1 if v1 >= floor else floor), (
        v2 if v2 >= floor else floor)  # fmt: skip
    s0, s1, s2 = sqrt(v0), sqrt(v1), sqrt(v2)
    c0, c1, c2 = _INV_SQRT2 / s0, _INV_SQRT2 / s1, _INV_SQRT2 / s2
    g0, g1, g2 = w0 * _SLOPE / s0, w1 * _SLOPE / s1, w2 * _SLOPE / s2
    k = _CENTRAL_EDGE
    hi = max(abs(m0) + k * s0, abs(m1) + k * s1, abs(m2) + k * s2)
    t = 1.0 * (v0 + m0 * m0) ** (0.5 * w0)
    t *= (v1 + m1 * m1) ** (0.5 * w1)
    t *= (v2 + m2 * m2) ** (0.5 * w2)
    t *= _CENTRAL_K
    lo = 0.0
    if t > hi:
        t = 0.5 * hi
    twice = 2.0 * _CENTRAL_MASS
    for _ in range(_CENTRAL_MAX_ITERATIONS):
        a0, b0 = (t - m0) * c0, (t + m0) * c0
        a1, b1 = (t - m1) * c1, (t + m1) * c1
        a2, b2 = (t - m2) * c2, (t + m2) * c2
        excess = ((-twice + w0 * (erf(a0) + erf(b0))) + w1 * (erf(a1) + erf(b1))) + w2 * (
            erf(a2) + erf(b2))  # fmt: skip
        slope = ((0.0 + g0 * (exp(-a0 * a0) + exp(-b0 * b0))) + g1 * (exp(-a1 * a1) + exp(
            -b1 * b1))) + g2 * (exp(-a2 * a2) + exp(-b2 * b2))  # fmt: skip
        if excess > 0.0:
            hi = t
        else:
            lo = t
        new = t - 0.5 * excess / slope if slope > 0.0 else -1.0
        if not lo <= new <= hi:
            new = 0.5 * (lo + hi)
        elif abs(new - t) <= _CENTRAL_TOL * new:
            return new / _CENTRAL_K
        t = new
    return t / _CENTRAL_K


def _central_std_batch(modes: list[tuple]) -> np.ndarray:
    """:func:`_central_std` on arrays (weights (n, 1), offsets and variances (n, F)): the same
    iterations, each element frozen at the step that meets the tolerance."""
    from scipy.special import erf

    shape = np.shape(modes[0][1])
    mu = np.stack([np.broadcast_to(np.asarray(w, dtype=float), shape) for w, _, _ in modes])
    m = np.stack([np.asarray(x, dtype=float) for _, x, _ in modes])
    v = np.maximum(np.stack([np.asarray(x, dtype=float) for _, _, x in modes]), _CENTRAL_MIN_VAR)
    s = np.sqrt(v)
    c = _INV_SQRT2 / s
    g = mu * _SLOPE / s
    hi = np.max(np.abs(m) + _CENTRAL_EDGE * s, axis=0)
    t = np.ones(shape)
    for j in range(len(modes)):
        t = t * (v[j] + m[j] * m[j]) ** (0.5 * mu[j])
    t = t * _CENTRAL_K
    t = np.where(t > hi, 0.5 * hi, t)
    lo = np.zeros(shape)
    out = np.full(shape, np.nan)
    active = np.ones(shape, dtype=bool)
    twice = 2.0 * _CENTRAL_MASS
    for _ in range(_CENTRAL_MAX_ITERATIONS):
        a, b = (t - m) * c, (t + m) * c
        excess = np.full(shape, -twice)
        slope = np.zeros(shape)
        for j in range(len(modes)):  # in mode order, as the float path sums
            excess = excess + mu[j] * (erf(a[j]) + erf(b[j]))
            slope = slope + g[j] * (np.exp(-a[j] * a[j]) + np.exp(-b[j] * b[j]))
        above = excess > 0.0
        hi = np.where(above, t, hi)
        lo = np.where(above, lo, t)
        with np.errstate(divide="ignore", invalid="ignore"):
            new = np.where(slope > 0.0, t - 0.5 * excess / slope, -1.0)
        inside = (lo <= new) & (new <= hi)
        done = active & inside & (np.abs(new - t) <= _CENTRAL_TOL * new)
        out = np.where(done, new / _CENTRAL_K, out)
        active &= ~done
        if not active.any():
            return out
        t = np.where(inside, new, 0.5 * (lo + hi))
    return np.where(active, t / _CENTRAL_K, out)


def _forces_and_std(
    reactions: Any,
    table: ReactionTable,
    th: float,
    w: float,
    al: float,
    comps: list[tuple],
    rule: str = "central",
) -> tuple[np.ndarray, np.ndarray]:
    """One state (floats) -> reactions (4,) and their std (4,), with float arithmetic (the
    Jacobian from the table; ``reactions``: the mechanism's float reactions,
    :func:`~vsensor_env.physics.joints.float_functions`; ``rule``: :func:`_mixture_std`)."""
    dth, dw, dal = table.jacobian(th, w, al)
    std = [_mixture_std(c, comps, rule) for c in zip(dth, dw, dal)]
    return np.array(reactions(th, w, al)), np.array(std)


class KalmanEstimator(Estimator):
    """Crank-state estimator (IMM extended Kalman filter, or its smoother) -> ground reactions.

    Arguments:
        mechanism: the linkage model (kinematics and inverse dynamics).
        frame_rate: camera frame rate [Hz].
        smoother: offline fixed-interval smoother over a whole run instead of the causal filter.
        modes: the IMM's motion modes, each ``{"kind", "q", "sojourn_s"}`` (see
            :data:`DEFAULT_MODES`); one configuration for every motion.
        exposure_s: the camera's exposure [s] (motion blur; 0: none).
        calibrate: estimate the camera's plane correction jointly with the crank state, from
            the first frame (rows as measured, the nominal camera as the prior); False: rows
            are already in the mechanism frame (e.g. after a ``SelfCalibration`` step).
        window: frames from the start of the filter before estimates are given (the first
            frames measure the angle but not yet the speed: NaN there rather than a guess).
        max_coast_s: longest stretch [s] without an accepted measurement that is predicted
            through; after it the estimates are NaN until the markers are measured again
            (None: no bound).
        gate: treat a frame as lost when it is inconsistent with the linkage or with the
            predicted motion (innovation gating) or outside the linkage's reach.
        harmonics: crank-angle harmonics of a cyclic load to learn and predict (0: none; the
            built-in ``kalman`` sensor uses 1).
        harmonic_memory_s: memory [s] of the learned load's coefficients.
        mixture_std: how the forces' std sums up the modes (:data:`MIXTURE_STD_RULES`):
            ``"central"``, the std of the mixture's central interval (its ``+- 1.5 sigma``
            holds 86.6 %), or ``"mean_abs"``, the rule before it (see ``_mixture_std``).

    Input rows are ``[x1, y1, x2, y2]`` mm (in the mechanism frame unless ``calibrate``),
    NaN for a lost joint. ``update(row)`` streams one frame (the filter only);
    ``predict_run(points)`` processes one run and equals streaming for the filter.
    """

    type_name: ClassVar[str] = "kalman"
    kind: ClassVar[str] = "physics"
    supports_std: ClassVar[bool] = True
    #: Optional per-frame inputs: the tracker's confidence in P0, P1, P2 widens a marker's
    #: measurement std (:func:`marker_variance_factors`).
    accepts: ClassVar[tuple[str, ...]] = ("confidence",)

    def __init__(
        self,
        mechanism: FourBarMechanism,
        *,
        frame_rate: float = 60.0,
        smoother: bool = False,
        modes: Sequence[Mapping[str, Any]] = DEFAULT_MODES,
        exposure_s: float = 0.0,
        calibrate: bool = False,
        window: int = 1,
        max_coast_s: float | None = DEFAULT_MAX_COAST_S,
        gate: bool = True,
        harmonics: int = 0,
        harmonic_memory_s: float = DEFAULT_HARMONIC_MEMORY_S,
        mixture_std: str = "central",
    ) -> None:
        if not isinstance(mechanism, Linkage):
            raise ValueError(f"mechanism={mechanism!r} must be a linkage (e.g. FourBarMechanism)")
        if isinstance(window, bool) or not isinstance(window, int) or not 1 <= window <= 60:
            raise ValueError(f"window={window!r} must be a whole number of frames in [1, 60]")
        if max_coast_s is not None and not (_is_real(max_coast_s) and max_coast_s >= 0):
            raise ValueError(f"max_coast_s={max_coast_s!r} s must be None or a number >= 0")
        fs = frame_rate
        if not (_is_real(fs) and fs > 0):
            raise ValueError(f"frame_rate={frame_rate!r} Hz must be a positive number")
        e = exposure_s
        if not (_is_real(e) and 0.0 <= e <= 1.0 / fs):
            raise ValueError(
                f"exposure_s={exposure_s!r} s must lie in [0, 1 / frame_rate = {1.0 / fs:g}]"
            )
        if (
            isinstance(harmonics, bool)
            or not isinstance(harmonics, int)
            or not (0 <= harmonics <= _MAX_HARMONICS)
        ):
            raise ValueError(
                f"harmonics={harmonics!r} must be a whole number in [0, {_MAX_HARMONICS}]"
            )
        hm = harmonic_memory_s
        if not (_is_real(hm) and hm > 0):
            raise ValueError(f"harmonic_memory_s={hm!r} s must be a positive number")
        if mixture_std not in MIXTURE_STD_RULES:
            raise ValueError(
                f"mixture_std={mixture_std!r} must be one of {', '.join(MIXTURE_STD_RULES)}"
            )
        self.mechanism = mechanism
        # The joint path and the reactions of one float state, with the linkage's constants
        # bound once (the per-frame path; dropped when pickled, see __getstate__).
        self._path, self._reactions = float_functions(mechanism)
        self.frame_rate = float(fs)
        self.exposure_s = float(e)
        self.smoother = bool(smoother)
        self.modes = _check_modes(modes)
        self.calibrate = bool(calibrate)
        self.window = int(window)
        self.max_coast_s = None if max_coast_s is None else float(max_coast_s)
        self.gate = bool(gate)
        self.harmonics = int(harmonics)
        self.harmonic_memory_s = float(hm)
        self.mixture_std = mixture_std
        # LMS gain of the harmonic coefficients: memory harmonic_memory_s; the 2 is 1 / the
        # mean square of a cosine over a revolution.
        self._harmonic_gain = 2.0 * (1.0 - math.exp(-1.0 / (self.frame_rate * hm)))
        self._sg_weights = _sg_weights(1.0 / self.frame_rate)
        self.causal = not self.smoother
        # Frames predicted through before the output is NaN (a hair over: 0.5 s at 60 fps is
        # 30 frames, not 29).
        self._max_coast = math.inf if max_coast_s is None else math.floor(max_coast_s * fs + 1e-9)
        reach = max(abs(v) for v in mechanism.swept_bounds())  # from A, where P0 sits
        self._reach_mm = _RANGE_REACH * 1000.0 * reach
        dt = 1.0 / self.frame_rate
        self._dt = dt
        n_modes = len(self.modes)
        # Mode transitions: stay with probability exp(-dt / sojourn), else move evenly.
        stay = [math.exp(-dt / m["sojourn_s"]) for m in self.modes]
        self._trans = [
            [stay[i] if i == j else (1.0 - stay[i]) / max(n_modes - 1, 1) for j in range(n_modes)]
            for i in range(n_modes)
        ]
        if n_modes == 1:
            self._trans = [[1.0]]  # nowhere else to go
        # Per mode: transition probabilities into it (a column), and its process noise terms.
        self._into = [[self._trans[i][j] for i in range(n_modes)] for j in range(n_modes)]
        h = 0.5 * dt * dt
        self._dt_terms = (h, 2.0 * dt, dt * dt)  # the prediction's products of dt
        # Exposure [t - e, t]: the centroid sees the mean angle over it,
        # theta - omega e / 2 + alpha e^2 / 6 (alpha is constant over the frame interval).
        self._h = (-0.5 * self.exposure_s, self.exposure_s**2 / 6.0)
        self._blur = self.exposure_s**2 / 24.0  # (1/2) Var(angle over the exposure) / omega^2
        self._noise_terms = []
        for m in self.modes:
            q = m["q"]
            if m["kind"] == "accelerating":  # q dt G G' with G = (dt^2/2, dt, 1)
                qd = q * dt
                terms = (qd * h * h, qd * h * dt, qd * h, qd * dt * dt, qd * dt, qd)
            else:  # white acceleration on (theta, omega); alpha pinned
                terms = (q * dt**3 / 3.0, q * dt * dt / 2.0, 0.0, q * dt, 0.0, _PINNED_VAR)
            self._noise_terms.append((m["kind"] == "accelerating", terms))
        self.reset()

    def __getstate__(self) -> dict[str, Any]:
        # The float functions are closures (not picklable): rebuilt from the mechanism.
        state = self.__dict__.copy()
        del state["_path"], state["_reactions"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._path, self._reactions = float_functions(self.mechanism)

    # ------------------------------------------------------------------ config
    def config(self) -> dict[str, Any]:
        """JSON-able configuration (the mechanism and frame rate are stored by the sensor)."""
        return {
            "smoother": self.smoother,
            "modes": [dict(m) for m in self.modes],
            "exposure_s": self.exposure_s,
            "calibrate": self.calibrate,
            "window": self.window,
            "max_coast_s": self.max_coast_s,
            "gate": self.gate,
            "harmonics": self.harmonics,
            "harmonic_memory_s": self.harmonic_memory_s,
            "mixture_std": self.mixture_std,
        }

    def to_dict(self) -> dict[str, Any]:
        """:meth:`config` with the estimator's name."""
        return {"estimator": "kalman", **self.config()}

    @classmethod
    def from_config(
        cls,
        config: Mapping[str, Any],
        *,
        mechanism: FourBarMechanism,
        frame_rate: float,
        state: Mapping[str, Any] | None = None,
    ) -> KalmanEstimator:
        """Rebuild from :meth:`config` (or :meth:`to_dict`). A file written before the joint
        calibration, the start-up window and the coast bound existed gets their old behaviour
        (``calibrate=False``, ``window=1``, no coast bound); one written before the central-
        interval std gets it (the std only: the estimates are the same)."""
        if config.get("estimator", "kalman") != "kalman":
            raise ValueError(f"config['estimator']={config.get('estimator')!r} must be 'kalman'")
        return cls(
            mechanism,
            frame_rate=frame_rate,
            smoother=bool(config.get("smoother", False)),
            modes=config.get("modes", DEFAULT_MODES),
            exposure_s=float(config.get("exposure_s", 0.0)),
            calibrate=bool(config.get("calibrate", False)),
            window=int(config.get("window", 1)),
            max_coast_s=config.get("max_coast_s"),
            gate=bool(config.get("gate", True)),
            harmonics=int(config.get("harmonics", 0)),
            harmonic_memory_s=float(config.get("harmonic_memory_s", DEFAULT_HARMONIC_MEMORY_S)),
            mixture_std=config.get("mixture_std", "central"),
        )

    from_dict = from_config

    def offline(self) -> KalmanEstimator:
        """The fixed-interval smoother on the same model (itself when it is one)."""
        if self.smoother:
            return self
        return type(self).from_config(
            # The smoother sees the whole run: the cyclic load is in its smoothed acceleration.
            {**self.config(), "smoother": True, "window": 1, "harmonics": 0},
            mechanism=self.mechanism,
            frame_rate=self.frame_rate,
        )  # fmt: skip

    # ------------------------------------------------------------------ streaming
    def reset(self) -> None:
        """Forget the run: the next :meth:`update` is its frame 0."""
        self._var: tuple[float, float, float] | None = None  # this frame's marker variances
        self._x: list[list[float]] | None = None  # per mode: state and covariance (_step)
        self._mu: list[float] = [1.0 / len(self.modes)] * len(self.modes)
        # Sums of the a-posteriori and a-priori orthogonal residuals [mm^2] over noise_dof.
        self._noise_sum = _NOISE_PRIOR_MM**2 * _NOISE_PRIOR_DOF
        self._noise_apriori = self._noise_sum
        self._noise_dof = _NOISE_PRIOR_DOF
        self._state: tuple[float, float, float] | None = None
        self._age = 0  # frames since the filter started (its first frame: 0)
        # Frames since its first start: a restart (coast bound, gate) keeps the calibration and
        # the noise estimate, so the start-up handover (_start_up_noise) is not run again.
        self._run_age = 0
        self._since = 0  # frames since the last accepted measurement
        self._rejected = 0  # consecutive frames rejected by the innovation gate alone
        self._accepted = False  # whether the last frame's measurement was used
        # Joint calibration: the inverse plane map (measured -> mechanism frame), the
        # information matrix of its correction (4 x 4, the upper triangle in _CAL_UPPER
        # order) and what the angle variance it leaves needs (_cal_theta_var).
        self._cal_inv = (1.0, 0.0, 0.0, 1.0)
        self._cal_map = (1.0, 0.0, 0.0, 1.0)
        prior = 1.0 / _CAL_PRIOR_STD**2
        self._cal_info = [prior, 0.0, 0.0, 0.0, prior, 0.0, 0.0, prior, 0.0, prior]
        self._cal_terms: tuple | None = None  # (Cholesky factor of L, c, jj) of the last update
        # Cyclic load: the coefficients (cos h theta, sin h theta per harmonic h) [rad/s^2]
        # and the acceleration they gave at the last prediction.
        self._harmonic = [0.0] * (2 * self.harmonics)
        self._load_coef = [0.0] * (2 * self.harmonics)  # shrunk (_learn_load)
        self._load_last = 0.0
        # The last frames' angle measurements [rad] (on the current camera map), (cos, sin) of
        # their predicted angle, the load's fade and the speed [rad/s] there, and how each
        # angle moves with a correction of the map (c / jj of its frame; None: not remapped).
        self._load_history: tuple[list[float], list[Any], list[Any]] = ([], [], [])
        self._load_at = (1.0, 0.0, 0.0, 0.0)
        self._load_count = 0
        self._load_err2 = 0.0

    def update(self, row: Any, *, return_std: bool = False, confidence: Any = None):
        """One frame ``[x1, y1, x2, y2]`` mm -> reactions (4,) N [, their 1-sigma std (4,) N].

        NaN before the first frame whose P1 is seen. The smoother raises (it is offline).
        ``confidence``: the tracker's (3,) confidence in P0, P1, P2 (None: full).
        """
        if self.smoother:
            raise RuntimeError(
                "the Kalman smoother is offline: it needs the whole run, use predict_run(points)"
            )
        self.advance(row, confidence=confidence)
        if not self.output_ok:
            nan = np.full(len(self.mechanism.reaction_names), np.nan)
            return (nan, nan.copy()) if return_std else nan
        th, w, al = self._state
        if not return_std:
            return np.array(self._reactions(th, w, al))
        cv = self._cal_theta_var  # the calibration's share of the angle's uncertainty
        comps = [(m, x[0] - th, x[1] - w, x[2] - al, x[3] + cv, *x[4:])
                 for m, x in zip(self._mu, self._x)]  # fmt: skip
        table = reaction_table(self.mechanism)
        return _forces_and_std(self._reactions, table, th, w, al, comps, self.mixture_std)

    def advance(self, row: Any, *, confidence: Any = None) -> None:
        """Advance the filter by one frame ``[x1, y1, x2, y2]`` mm without computing forces
        (for a sensor that reads :attr:`crank_state` and makes its own)."""
        z = np.asarray(row, dtype=float).reshape(-1)
        if z.shape != (4,):
            raise ValueError(f"row must have 4 values [x1, y1, x2, y2] mm, got {np.shape(row)}")
        self._var = None if confidence is None else marker_variance_factors(confidence)
        self._step(z.tolist())

    @property
    def _cal_theta_var(self) -> float:
        """The angle variance [rad^2] the calibration's remaining uncertainty leaves, ``c' L^-1
        c / jj^2`` at its last update (0 before one). Only the std needs it: it is computed
        when asked, not every frame."""
        if self._cal_terms is None:
            return 0.0
        low, cc, jj = self._cal_terms
        v = _solve4(low, cc)
        return (cc[0] * v[0] + cc[1] * v[1] + cc[2] * v[2] + cc[3] * v[3]) / (jj * jj)

    @property
    def output_ok(self) -> bool:
        """Whether the current frame has an estimate: the filter has run ``window`` frames
        and the last accepted measurement is at most ``max_coast_s`` old."""
        return (
            self._state is not None
            and self._age >= self.window - 1
            and self._since <= self._max_coast
        )

    @property
    def measurement_accepted(self) -> bool:
        """Whether the last frame's measurement was used (False: lost, or gated out)."""
        return self._accepted

    @property
    def plane_map(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The joint calibration's current plane map ``measured = M @ true`` (2 x 2; the
        identity without ``calibrate``)."""
        a, b, c, d = self._cal_map
        return ((a, b), (c, d))

    @property
    def noise_std_mm(self) -> float:
        """Current estimate of the centroid noise per marker coordinate [mm]."""
        return math.sqrt(self._noise_sum / self._noise_dof)

    @property
    def mode_probabilities(self) -> tuple[float, ...]:
        """Current IMM mode probabilities, in the order of ``modes``."""
        return tuple(self._mu)

    @property
    def crank_state(self) -> tuple[float, float, float] | None:
        """Current ``(angle rad, speed rad/s, acceleration rad/s^2)`` estimate after the last
        :meth:`update`; None before the first frame whose P1 is seen."""
        return self._state

    @property
    def cyclic_load(self) -> tuple[float, float]:
        """The learned cyclic load's share of the current crank state (``harmonics``):
        ``(speed rad/s, acceleration rad/s^2)``, the acceleration ``U(theta)`` and the speed
        ripple it drives, ``sum_h (a_h sin h theta - b_h cos h theta) / (h omega)`` (the
        integral of ``U`` over the angle at the current speed and fade). (0, 0) without
        harmonics, before the first state or at standstill; it moves no estimate (the
        ``structured`` sensor's correction sees the motion net of it)."""
        st = self._state
        if not self.harmonics or st is None:
            return 0.0, 0.0
        theta, omega = st[0], st[1]
        fade = min(omega * omega / _LOAD_FADE_SQ, 1.0)
        if fade == 0.0:
            return 0.0, 0.0
        coef = self._load_coef
        c1, s1 = math.cos(theta), math.sin(theta)
        cos_h, sin_h = c1, s1
        load = ripple = 0.0
        for k in range(self.harmonics):
            if k:  # cos/sin of (k + 1) theta by angle addition, as in _load
                cos_h, sin_h = cos_h * c1 - sin_h * s1, sin_h * c1 + cos_h * s1
            a, b = coef[2 * k], coef[2 * k + 1]
            load += a * cos_h + b * sin_h
            ripple += (a * sin_h - b * cos_h) / (k + 1)
        return fade * ripple / omega, fade * load

    # ------------------------------------------------------------------ batch
    def crank_state_run(self, points: Any, *, confidence: Any = None) -> dict[str, np.ndarray]:
        """One run (n, 4) mm -> ``{"state": (n, 3) angle rad, speed rad/s, acceleration
        rad/s^2, "cov": (n, 3, 3), "mode_probabilities": (n, modes), "noise_std_mm": (n,)}``.

        The filter adds each mode's ``"mode_states"`` (n, modes, 3) and ``"mode_covs"``
        (n, modes, 3, 3) and ``"cyclic_load"`` (n, 2) (:attr:`cyclic_load`); the smoother its
        per-frame ``"process_noise"`` (n,) [rad^2/s^5].
        Rows before the first frame with P1 seen are NaN. ``confidence`` (n, 3): the
        tracker's confidence in P0, P1, P2 per frame (None: full).
        """
        pts = _as_points(points)
        var = _confidence_rows(confidence, pts.shape[0])
        fwd = self._forward(pts, var=var)
        if not self.smoother:
            return fwd
        if not self.calibrate:
            return self._smooth(pts, fwd, var)
        # Offline, the camera correction is the batch fit on the whole run (what the offline
        # SelfCalibration step fits: the same forces as the built-in kalman-smoother), or the
        # forward pass's last map when the run is too short to fit.
        from vsensor_env.measurement.self_calibration import (
            PlaneCalibration,
            fit_plane_calibration,
        )

        try:
            cal = fit_plane_calibration(pts, self.mechanism)
        except ValueError:
            cal = PlaneCalibration(fwd["plane_map"])
        mapped = cal.to_mechanism(pts)
        saved = self.calibrate
        self.calibrate = False
        try:
            smoothed = self._smooth(mapped, self._forward(mapped, var=var), var)
            return {**smoothed, "plane_map": cal.matrix}
        finally:
            self.calibrate = saved

    def predict_run(self, points: Any, *, return_std: bool = False, confidence: Any = None):
        """One run (n, 4) mm -> reactions (n, 4) N [, 1-sigma std (n, 4) N]; ``confidence``
        (n, 3) as for :meth:`crank_state_run`."""
        run = self.crank_state_run(points, confidence=confidence)
        return self.forces_of_run(run, return_std=return_std)

    def forces_of_run(self, run: dict[str, np.ndarray], *, return_std: bool = False):
        """Reactions (n, 4) N [, 1-sigma std (n, 4) N] of a :meth:`crank_state_run` result
        (for a caller that has the run already: the filter is not run again)."""
        state, cov = run["state"], run["cov"]
        ok = np.isfinite(state[:, 0])
        if "output_ok" in run:
            ok &= run["output_ok"]
        forces = np.full((state.shape[0], len(self.mechanism.reaction_names)), np.nan)
        std = np.full_like(forces, np.nan)
        if ok.any():
            s = state[ok]
            forces[ok] = inverse_dynamics(self.mechanism, s[:, 0], s[:, 1], s[:, 2]).reactions
            if return_std and "mode_states" in run:
                d = reaction_table(self.mechanism).jacobian_batch(s[:, 0], s[:, 1], s[:, 2])
                covs = run["mode_covs"][ok].copy()
                covs[:, :, 0, 0] += run["cal_theta_var"][ok, None]
                std[ok] = _mixture_std_batch(
                    d, s, run["mode_states"][ok], covs, run["mode_probabilities"][ok],
                    self.mixture_std,
                )  # fmt: skip
            elif return_std:
                std[ok] = force_std(self.mechanism, s, cov[ok])
        return (forces, std) if return_std else forces

    def _forward(
        self, pts: np.ndarray, *, reverse: bool = False, var: list | None = None
    ) -> dict[str, np.ndarray]:
        """The causal filter over a run, from a fresh state (leaves the streaming state
        untouched). ``reverse``: the rows are in reverse time order (the smoother's backward
        pass: the speed changes sign, so the exposure's mean angle is theta - h1 omega + ...).
        ``var``: per frame, the markers' variance factors (:func:`_confidence_rows`).
        """
        saved = self.__dict__.copy()
        try:
            self.reset()
            if reverse:
                self._h = (-self._h[0], self._h[1])
            n = pts.shape[0]
            state = np.full((n, 3), np.nan)
            cov = np.full((n, 3, 3), np.nan)
            n_modes = len(self.modes)
            mu = np.full((n, n_modes), np.nan)
            moments = np.full((n, n_modes, 9), np.nan)
            noise = np.full(n, np.nan)
            output_ok = np.zeros(n, dtype=bool)
            accepted = np.zeros(n, dtype=bool)
            cal_var = np.zeros(n)
            load = np.zeros((n, 2))
            for k, row in enumerate(pts.tolist()):
                if var is not None:
                    self._var = var[k]
                self._step(row)
                accepted[k] = self._accepted
                if self._state is not None:
                    state[k] = self._state
                    cov[k] = _full_cov(self._mixture_cov())
                    mu[k] = self._mu
                    moments[k] = self._x
                    noise[k] = self.noise_std_mm
                    output_ok[k] = self.output_ok
                    cal_var[k] = self._cal_theta_var
                    if self.harmonics:
                        load[k] = self.cyclic_load
            plane_map = self.plane_map
        finally:
            self.__dict__.update(saved)
        return {
            "output_ok": output_ok,
            "measurement_accepted": accepted,
            "cal_theta_var": cal_var,
            "plane_map": plane_map,
            "state": state,
            "cov": cov,
            "mode_probabilities": mu,
            "mode_states": moments[:, :, :3],
            "mode_covs": _full_cov(tuple(moments[:, :, 3 + i] for i in range(6))),
            "noise_std_mm": noise,
            "cyclic_load": load,
        }

    # ------------------------------------------------------------------ one frame
    def _measure(self, row: list[float], theta: float, omega: float = 0.0):
        """Reduce a frame to a measurement of the angle, linearised at ``theta``.

        Returns None when no joint is seen, else ``(y, jj, orth, dof, geom)``: the angle
        ``y`` [rad] with variance ``s / jj`` (``s``: the centroid noise variance [mm^2]), the
        residual the angle cannot explain ``orth`` [mm^2, in units of ``R0``] with ``dof``
        degrees of freedom, and ``geom``: what the calibration update needs,
        ``(see1, see2, p1x, p1y, p2x, p2y, g1x, g1y, g2x, g2y, e1x, e1y, e2x, e2y, b)`` [mm,
        mm/rad] at the final linearisation (zeros for a joint not seen). With an exposure,
        ``y`` measures the mean angle over it, and the pull of the blurred centroids towards
        the centres of curvature of their paths (``p'' Var(angle) / 2``, the variance from
        the speed ``omega``) is taken off the points first.
        """
        x1, y1, x2, y2 = row
        see1 = math.isfinite(x1) and math.isfinite(y1)
        see2 = math.isfinite(x2) and math.isfinite(y2)
        if not (see1 or see2):
            return None
        path = self._path
        lin = theta
        var = self._var  # the markers' variances from the tracker's confidence (None: 1)
        if var is not None:
            w11, w12, w22 = _marker_weights(var, see1, see2)
        if self._blur > 0.0 and omega != 0.0:
            c = 1000.0 * self._blur * omega * omega
            d0 = path(lin)
            d1 = path(lin + _CURVATURE_STEP)
            x1 -= c * (d1[4] - d0[4]) / _CURVATURE_STEP
            y1 -= c * (d1[5] - d0[5]) / _CURVATURE_STEP
            x2 -= c * (d1[6] - d0[6]) / _CURVATURE_STEP
            y2 -= c * (d1[7] - d0[7]) / _CURVATURE_STEP
        iterations = _MAX_ITERATIONS if see1 else 1
        for it in range(iterations):
            p1x, p1y, p2x, p2y, g1x, g1y, g2x, g2y = path(lin)
            p1x, p1y, p2x, p2y = 1000.0 * p1x, 1000.0 * p1y, 1000.0 * p2x, 1000.0 * p2y  # mm
            e1x, e1y = x1 - p1x, y1 - p1y
            e2x, e2y = x2 - p2x, y2 - p2y
            g1x, g1y, g2x, g2y = 1000.0 * g1x, 1000.0 * g1y, 1000.0 * g2x, 1000.0 * g2y
            if see1 and see2 and var is not None:
                # Quadratic forms in R^-1 for P0, P1, P2 variances v0, v1, v2 (relative to
                # P0: cov = [[v0 + v1, v0], [v0, v0 + v2]] I).
                jj = (
                    w11 * (g1x * g1x + g1y * g1y)
                    + 2.0 * w12 * (g1x * g2x + g1y * g2y)
                    + w22 * (g2x * g2x + g2y * g2y)
                )
                b = (w11 * (g1x * e1x + g1y * e1y) + w12 * (g1x * e2x + g1y * e2y + g2x * e1x
                     + g2y * e1y) + w22 * (g2x * e2x + g2y * e2y))  # fmt: skip
                ee = (
                    w11 * (e1x * e1x + e1y * e1y)
                    + 2.0 * w12 * (e1x * e2x + e1y * e2y)
                    + w22 * (e2x * e2x + e2y * e2y)
                )
                dof = 3.0
            elif see1 and see2:
                # Quadratic forms in R0^-1 = [[2I, -I], [-I, 2I]] / 3.
                jj = (2.0 * (g1x * g1x + g1y * g1y + g2x * g2x + g2y * g2y)
                      - 2.0 * (g1x * g2x + g1y * g2y)) / 3.0  # fmt: skip
                b = (2.0 * (g1x * e1x + g1y * e1y + g2x * e2x + g2y * e2y)
                     - (g1x * e2x + g1y * e2y + g2x * e1x + g2y * e1y)) / 3.0  # fmt: skip
                ee = (2.0 * (e1x * e1x + e1y * e1y + e2x * e2x + e2y * e2y)
                      - 2.0 * (e1x * e2x + e1y * e2y)) / 3.0  # fmt: skip
                dof = 3.0
            elif see1:
                w = 0.5 if var is None else w11
                jj = w * (g1x * g1x + g1y * g1y)
                b = w * (g1x * e1x + g1y * e1y)
                ee = w * (e1x * e1x + e1y * e1y)
                dof = 1.0
            else:
                w = 0.5 if var is None else w22
                jj = w * (g2x * g2x + g2y * g2y)
                b = w * (g2x * e2x + g2y * e2y)
                ee = w * (e2x * e2x + e2y * e2y)
                dof = 1.0
            step = b / jj
            if abs(step) <= _RELINEARISE_RAD or it == iterations - 1:
                break
            lin += step
        if not see1:
            p1x = p1y = g1x = g1y = e1x = e1y = 0.0
        if not see2:
            p2x = p2y = g2x = g2y = e2x = e2y = 0.0
        geom = (see1, see2, p1x, p1y, p2x, p2y, g1x, g1y, g2x, g2y, e1x, e1y, e2x, e2y, b)
        return lin + step, jj, max(ee - b * step, 0.0), dof, geom

    def _prepare(self, row: list[float]) -> list[float]:
        """The physical-range check (a coordinate beyond the linkage's reach loses its joint)
        and, with ``calibrate``, the current plane map into the mechanism frame."""
        x1, y1, x2, y2 = row
        if self.gate:
            reach = self._reach_mm
            if not (abs(x1) <= reach and abs(y1) <= reach):  # also NaN and inf
                x1 = y1 = math.nan
            if not (abs(x2) <= reach and abs(y2) <= reach):
                x2 = y2 = math.nan
        if self.calibrate:
            a, b, c, d = self._cal_inv
            x1, y1 = a * x1 + b * y1, c * x1 + d * y1
            x2, y2 = a * x2 + b * y2, c * x2 + d * y2
        return [x1, y1, x2, y2]

    def _consistent(self, orth: float, dof: float, geom: tuple) -> bool:
        """The residual test of the gate: what the angle cannot explain against its expected
        size under the centroid noise and the calibration's remaining uncertainty."""
        expected = dof * self._noise_sum / self._noise_dof
        if self.calibrate:
            _, _, p1x, p1y, p2x, p2y = geom[:6]
            info = self._cal_info
            spread = 4.0 / (info[0] + info[4] + info[7] + info[9])
            expected += spread * (p1x * p1x + p1y * p1y + p2x * p2x + p2y * p2y)
        return orth <= _GATE_RESIDUAL * expected

    def _start(self, meas: tuple) -> None:
        """Start the filter on a frame's measurement (P1 seen): the angle is measured, the
        speed and acceleration come from the wide prior."""
        y, jj, orth, dof, geom = meas
        self._noise_sum += orth
        self._noise_apriori += orth
        self._noise_dof += dof
        r = self._start_up_noise(_NOISE_HANDOVER_S) / jj
        sw, sa = _INITIAL_STD
        h1, h2 = self._h
        self._x = []
        for ca, _ in self._noise_terms:
            # theta = y - h1 omega - h2 alpha, with omega and alpha still unknown.
            va = sa * sa if ca else _PINNED_VAR
            p00 = r + h1 * h1 * sw * sw + h2 * h2 * va
            self._x.append([y, 0.0, 0.0, p00, -h1 * sw * sw, -h2 * va, sw * sw, 0.0, va])
        self._mu = [1.0 / len(self.modes)] * len(self.modes)
        self._age = self._since = self._rejected = 0
        self._accepted = True
        self._load_last = 0.0  # the load fades in with the speed, from 0
        self._load_history = ([], [], [])
        if self.calibrate:
            self._calibration_update(jj, geom)
        self._combine()

    def _step(self, row: list[float]) -> None:
        """Advance the IMM filter by one frame (floats only: this is the hot path).

        Each mode's moments are a flat list ``[theta, omega, alpha, p00, p01, p02, p11, p12,
        p22]`` (the upper triangle of its covariance).
        """
        row = self._prepare(row)
        self._accepted = False
        n_modes = len(self.modes)
        if self._x is not None and self._since > self._max_coast:
            # Lost for longer than the coast bound: start again from the data, as at frame 0
            # (the prediction no longer knows the turns made meanwhile).
            self._x = None
        if self._x is None:
            if not (math.isfinite(row[0]) and math.isfinite(row[1])):
                return  # no angle to start from before P1 is seen
            meas = self._measure(row, math.atan2(row[1], row[0]))
            if self.gate and not self._consistent(meas[2], meas[3], meas[4]):  # type: ignore[index]
                return
            self._start(meas)  # type: ignore[arg-type]
            return
        load = step_load = 0.0
        if self.harmonics:
            # The load over the coming frame interval: at its middle angle.
            th, om = self._state[0], self._state[1]
            load = self._load(th + 0.5 * om * self._dt, om)
            step_load = load - self._load_last
            self._load_last = load
        pred, c, theta_lin = self._predict(load, step_load)
        self._age += 1
        self._run_age += 1
        h1, h2 = self._h
        theta_pred = theta_lin
        if h1 != 0.0:  # the exposure's mean angle theta + h1 omega + h2 alpha
            omega = 0.0
            for j in range(n_modes):
                x = pred[j]
                theta_lin += c[j] * (h1 * x[1] + h2 * x[2])
                omega += c[j] * x[1]
            meas = self._measure(row, theta_lin, omega)
        else:
            # 3. One scalar angle measurement for all modes, linearised at the predicted angle.
            meas = self._measure(row, theta_lin)
        if meas is not None and self.gate:
            meas = self._gated(meas, pred, c, theta_pred, theta_lin)
            if meas == "restart":
                if math.isfinite(row[0]) and math.isfinite(row[1]):
                    self._start(self._measure(row, math.atan2(row[1], row[0])))  # type: ignore[arg-type]
                    return
                meas = None  # no angle to restart from: predict on
        if meas is None:
            self._x, self._mu = pred, c
            self._since += 1
            self._combine()
            if self.harmonics:
                self._learn_load(math.nan)
            return
        y, jj, orth, dof, geom = meas
        self._noise_sum += orth
        self._noise_apriori += orth
        self._noise_dof += dof
        r = self._start_up_noise(_NOISE_HANDOVER_S) / jj
        log, logl = math.log, []
        for j, (th, om, al, p00, p01, p02, p11, p12, p22) in enumerate(pred):
            if h1 != 0.0:  # P H' with H = (1, h1, h2)
                a0 = p00 + h1 * p01 + h2 * p02
                a1 = p01 + h1 * p11 + h2 * p12
                a2 = p02 + h1 * p12 + h2 * p22
                s = a0 + h1 * a1 + h2 * a2 + r
                nu = y - th - h1 * om - h2 * al
            else:
                a0, a1, a2 = p00, p01, p02
                s = a0 + r
                nu = y - th
            k0, k1, k2 = a0 / s, a1 / s, a2 / s
            pred[j] = [th + k0 * nu, om + k1 * nu, al + k2 * nu, p00 - k0 * a0, p01 - k0 * a1,
                       p02 - k0 * a2, p11 - k1 * a1, p12 - k1 * a2, p22 - k2 * a2]  # fmt: skip
            logl.append(-0.5 * (nu * nu / s + log(s)))
        top = max(logl)
        exp = math.exp
        post = [cj * exp(v - top) for cj, v in zip(c, logl)]
        total = sum(post)
        self._x = pred
        self._mu = [v / total for v in post] if total > 0 else c
        self._since = self._rejected = 0
        self._accepted = True
        shift, slope = self._calibration_update(jj, geom) if self.calibrate else (0.0, None)
        self._combine()
        if self.harmonics:
            # y was read through the map before this frame's update: y + shift on the new one.
            self._learn_load(y + shift, slope)

    def _predict(self, load: float, step_load: float) -> tuple[list, list, float]:
        """IMM mixing, then each mode's prediction over the coming frame interval: the modes'
        predicted moments, their probabilities before the measurement and the predicted angle.

        ``load``: the cyclic load's acceleration over the interval, the constant-speed mode's
        alpha; ``step_load``: its change since the last frame, which the accelerating modes'
        alpha moves with (their random walk is around the load). Both 0 without ``harmonics``.
        """
        dt, h, dt2, dtdt = self._dt, self._dt_terms[0], self._dt_terms[1], self._dt_terms[2]
        mix = _mix3 if len(self._mu) == 3 else _mix
        pred = []
        c = []
        theta_lin = 0.0
        for cj, th, om, al, p00, p01, p02, p11, p12, p22, ca, q in mix(
            self._into, self._noise_terms, self._x, self._mu
        ):
            q00, q01, q02, q11, q12, q22 = q
            if ca:  # F = [[1, dt, h], [0, 1, dt], [0, 0, 1]]
                r00 = p00 + dt * p01 + h * p02
                r01 = p01 + dt * p11 + h * p12
                r02 = p02 + dt * p12 + h * p22
                r12 = p12 + dt * p22
                x = [
                    th + om * dt + al * h + step_load * h,
                    om + al * dt + step_load * dt,
                    al + step_load,
                    r00 + dt * r01 + h * r02 + q00,
                    r01 + dt * r02 + q01,
                    r02 + q02,
                    p11 + dt * p12 + dt * r12 + q11,
                    r12 + q12,
                    p22 + q22,
                ]
            else:  # F = [[1, dt, 0], [0, 1, 0], [0, 0, 0]]: alpha is the load
                x = [
                    th + om * dt + load * h,
                    om + load * dt,
                    0.0 + load,
                    p00 + dt2 * p01 + dtdt * p11 + q00,
                    p01 + dt * p11 + q01,
                    0.0,
                    p11 + q11,
                    0.0,
                    q22,
                ]
            pred.append(x)
            c.append(cj)
            theta_lin += cj * x[0]
        return pred, c, theta_lin

    def _gated(self, meas: tuple, pred: list, c: list, theta_pred: float, theta_lin: float):
        """The measurement if it passes the gate, None when it is treated as lost, or
        ``"restart"`` after ``_GATE_RESTART`` consecutive rejections (the prediction, not the
        data, is what is wrong then)."""
        y, jj, orth, dof, geom = meas
        ok = self._consistent(orth, dof, geom)
        if ok:
            var = self._noise_sum / self._noise_dof / jj
            for cj, x in zip(c, pred):
                d = x[0] - theta_pred
                var += cj * (x[3] + d * d)
            nu = y - theta_lin
            ok = nu * nu <= _GATE_SIGMA_SQ * var
        if ok:
            return meas
        self._rejected += 1
        if self._rejected >= _GATE_RESTART:
            return "restart"
        return None

    def _start_up_noise(self, tau_s: float) -> float:
        """The noise variance [mm^2 per degree of freedom] at this frame: the a-posteriori
        estimate, plus the a-priori excess faded out from the run's first start (time constant
        ``tau_s`` [s]; equal without ``calibrate``)."""
        post = self._noise_sum / self._noise_dof
        age_s = self._run_age * self._dt
        # exp(-30): nothing left, and no exp on the hot path after the start.
        if not self.calibrate or age_s >= 30.0 * tau_s:
            return post
        return post + math.exp(-age_s / tau_s) * (self._noise_apriori / self._noise_dof - post)

    def _calibration_update(self, jj: float, geom: tuple) -> tuple[float, tuple]:
        """One recursive Gauss-Newton step of the plane correction from this frame.

        The points in the current mechanism frame are modelled as ``(I + D) p(theta)``; the
        4 entries of ``D`` are a static parameter with information matrix ``L``. The frame's
        residual ``e`` [mm] is linear in ``D`` and in the angle; projecting out the angle (its
        part along ``g = dp/dtheta``) leaves what only the calibration explains, so the
        filter's angle and this update use disjoint parts of the frame:
        ``L += (B - c c' / jj) / s``, ``D = L^-1 (u - c b / jj) / s`` with ``B`` the
        regressors' quadratic form, ``c`` their cross term with ``g`` and ``u`` with ``e``
        (all in ``R0^-1``). The map absorbs ``D`` and the filter's angle moves by what the
        remapped points will say, ``-c.D / jj``, so the forces do not step. The cyclic load's
        window of past angles moves the same way, each by its own frame's ``-c.D / jj``: the
        learner's quadratic fits see the angles on one map, not the map's noisy early steps
        (twice per revolution) as acceleration; once a correction moves the angle by less than
        ``_REMAP_MIN`` of its noise std, the window is left as it is. Returns this frame's
        shift [rad] and ``c / jj``.
        """
        see1, see2, p1x, p1y, p2x, p2y, g1x, g1y, g2x, g2y, e1x, e1y, e2x, e2y, b = geom
        if self._var is not None:  # the tracker's confidence: the weights _measure used
            w11, w12, w22 = _marker_weights(self._var, see1, see2)
        elif see1 and see2:
            w11 = w22 = 2.0 / 3.0
            w12 = -1.0 / 3.0
        else:
            w11 = w22 = 0.5
            w12 = 0.0
        # Each joint's regressor weighted by R0^-1.
        a1x, a1y = w11 * p1x + w12 * p2x, w11 * p1y + w12 * p2y
        a2x, a2y = w12 * p1x + w22 * p2x, w12 * p1y + w22 * p2y
        q00 = a1x * p1x + a2x * p2x
        q01 = a1x * p1y + a2x * p2y
        q11 = a1y * p1y + a2y * p2y
        cc = (a1x * g1x + a2x * g2x, a1y * g1x + a2y * g2x,
              a1x * g1y + a2x * g2y, a1y * g1y + a2y * g2y)  # fmt: skip
        uu = (a1x * e1x + a2x * e2x, a1y * e1x + a2y * e2x,
              a1x * e1y + a2x * e2y, a1y * e1y + a2y * e2y)  # fmt: skip
        inv_s = 1.0 / self._start_up_noise(_CAL_DAMPING_S)
        bj = b / jj
        c0, c1, c2, c3 = cc
        # L += (B - c c' / jj) / s, entry by entry in _CAL_UPPER order (B = I2 kron Q).
        i0, i1, i2, i3, i4, i5, i6, i7, i8, i9 = self._cal_info
        self._cal_info = info = [
            i0 + (q00 - c0 * c0 / jj) * inv_s,
            i1 + (q01 - c0 * c1 / jj) * inv_s,
            i2 + (0.0 - c0 * c2 / jj) * inv_s,
            i3 + (0.0 - c0 * c3 / jj) * inv_s,
            i4 + (q11 - c1 * c1 / jj) * inv_s,
            i5 + (0.0 - c1 * c2 / jj) * inv_s,
            i6 + (0.0 - c1 * c3 / jj) * inv_s,
            i7 + (q00 - c2 * c2 / jj) * inv_s,
            i8 + (q01 - c2 * c3 / jj) * inv_s,
            i9 + (q11 - c3 * c3 / jj) * inv_s,
        ]
        eta = ((uu[0] - c0 * bj) * inv_s, (uu[1] - c1 * bj) * inv_s,
               (uu[2] - c2 * bj) * inv_s, (uu[3] - c3 * bj) * inv_s)  # fmt: skip
        low = _cholesky4(info)
        d0, d1, d2, d3 = _solve4(low, eta)
        # Recursive least squares' a-posteriori residual: the new D lowers the run's weighted
        # residual by eta.d (in units of s).
        drop = (eta[0] * d0 + eta[1] * d1 + eta[2] * d2 + eta[3] * d3) / inv_s
        self._noise_sum = max(self._noise_sum - drop, _NOISE_FLOOR_MM2 * self._noise_dof)
        self._cal_terms = (low, cc, jj)
        # measured = M (I + D) true: M and M^-1 absorb D.
        m0, m1, m2, m3 = self._cal_map
        self._cal_map = (m0 * (1.0 + d0) + m1 * d2, m0 * d1 + m1 * (1.0 + d3),
                         m2 * (1.0 + d0) + m3 * d2, m2 * d1 + m3 * (1.0 + d3))  # fmt: skip
        det = (1.0 + d0) * (1.0 + d3) - d1 * d2
        i0, i1, i2, i3 = (1.0 + d3) / det, -d1 / det, -d2 / det, (1.0 + d0) / det
        n0, n1, n2, n3 = self._cal_inv
        self._cal_inv = (i0 * n0 + i1 * n2, i0 * n1 + i1 * n3,
                         i2 * n0 + i3 * n2, i2 * n1 + i3 * n3)  # fmt: skip
        shift = -(c0 * d0 + c1 * d1 + c2 * d2 + c3 * d3) / jj
        for x in self._x:  # type: ignore[union-attr]
            x[0] += shift
        # (shift / the angle's noise std)^2, with the a-posteriori noise s: s / jj is its variance.
        if shift * shift * jj * self._noise_dof >= _REMAP_MIN_SQ * self._noise_sum:
            ys, _, slopes = self._load_history
            for i, v in enumerate(slopes):
                if v is not None:
                    ys[i] -= v[0] * d0 + v[1] * d1 + v[2] * d2 + v[3] * d3
        return shift, (c0 / jj, c1 / jj, c2 / jj, c3 / jj)

    def _load(self, theta: float, omega: float) -> float:
        """The cyclic load's acceleration [rad/s^2] at a crank angle and speed: the learned
        harmonics of the angle, faded out towards standstill."""
        fade = omega * omega / _LOAD_FADE_SQ
        if fade > 1.0:
            fade = 1.0
        c1, s1 = math.cos(theta), math.sin(theta)
        self._load_at = (c1, s1, fade, omega)  # for _learn_load
        coef = self._load_coef
        load = coef[0] * c1 + coef[1] * s1
        cos_h, sin_h = c1, s1
        for k in range(1, self.harmonics):  # cos/sin of (k + 1) theta by angle addition
            cos_h, sin_h = cos_h * c1 - sin_h * s1, sin_h * c1 + cos_h * s1
            load += coef[2 * k] * cos_h + coef[2 * k + 1] * sin_h
        return fade * load

    def _learn_load(self, y: float, slope: tuple | None = None) -> None:
        """Learn the harmonic coefficients from the frames' angle measurements ``y`` (NaN:
        none): the acceleration of a quadratic fit to the last ``2 L + 1`` of them
        (Savitzky-Golay, independent of the filter's own motion model) at the window's
        centre, regressed on the harmonics of the filter's angle there by least mean squares
        (memory ``harmonic_memory_s``). The fit damps a harmonic of ``x`` rad per frame by
        ``_sg_gain(x)``; the regression undoes it. ``slope``: how ``y`` moves with a later
        correction of the camera map (:meth:`_calibration_update`; None: it does not)."""
        ys, states, slopes = self._load_history
        ys.append(y)
        states.append(self._load_at)
        slopes.append(slope)
        n = len(ys)
        if n > _SG_SIZE:
            del ys[0], states[0], slopes[0]
        elif n < _SG_SIZE:
            return
        acc = sum(map(operator.mul, self._sg_weights, ys))
        if not math.isfinite(acc):
            return  # a frame of the window was lost
        # The harmonics at the window's centre frame: _load saw the middle of the interval
        # before it, half a frame (d rad) earlier.
        c0, s0, fade, omega = states[_SG_HALF]
        dt = self._dt
        d = 0.5 * omega * dt
        cd, sd = 1.0 - 0.5 * d * d, d - d * d * d / 6.0
        c1, s1 = c0 * cd - s0 * sd, s0 * cd + c0 * sd
        coef = self._harmonic
        x1 = abs(omega) * dt
        self._load_count += 1
        # Least-squares averaging at the start (gain 2 / n), then the memory's gain.
        gain = 2.0 / (self._load_count + _LOAD_PRIOR_SAMPLES)
        if not gain > self._harmonic_gain:
            gain = self._harmonic_gain
        rate = 1.0 if 1.0 < gain else gain  # the residual's running mean: min(gain, 1)
        if self.harmonics == 1:  # the built-in sensor's: the loops below, written out
            g = _sg_gain(x1)
            rc, rs = fade * g * c1, fade * g * s1
            err = acc - (coef[0] * rc + coef[1] * rs)
            self._load_err2 += rate * (err * err - self._load_err2)
            if g >= _SG_MIN_GAIN:
                e = gain * err / (g * g)
                coef[0] += e * rc
                coef[1] += e * rs
            # The coefficients _load uses: shrunk by the amplitude's significance against the
            # coefficients' noise (James-Stein-like): a load that is not there stays (almost)
            # out.
            a, b = coef
            amp2 = a * a + b * b
            noise = _LOAD_SIGNIFICANCE * gain * self._load_err2
            shrink = amp2 / (amp2 + noise) if amp2 > 0.0 else 0.0
            self._load_coef = [a * shrink, b * shrink]
            return
        cos_h, sin_h = c1, s1
        regressors = []
        model = 0.0
        for k in range(self.harmonics):
            if k:
                cos_h, sin_h = cos_h * c1 - sin_h * s1, sin_h * c1 + cos_h * s1
            g = _sg_gain((k + 1) * x1)
            rc, rs = fade * g * cos_h, fade * g * sin_h
            regressors.append((g, rc, rs))
            model += coef[2 * k] * rc + coef[2 * k + 1] * rs
        err = acc - model
        self._load_err2 += rate * (err * err - self._load_err2)
        for k, (g, rc, rs) in enumerate(regressors):
            if g < _SG_MIN_GAIN:
                continue  # too fast a harmonic for the window: not learned
            e = gain * err / (g * g)
            coef[2 * k] += e * rc
            coef[2 * k + 1] += e * rs
        noise = _LOAD_SIGNIFICANCE * gain * self._load_err2  # each harmonic shrunk as above
        used = self._load_coef
        for k in range(self.harmonics):
            a, b = coef[2 * k], coef[2 * k + 1]
            amp2 = a * a + b * b
            shrink = amp2 / (amp2 + noise) if amp2 > 0.0 else 0.0
            used[2 * k], used[2 * k + 1] = a * shrink, b * shrink

    def _combine(self) -> None:
        """Moment-matched state of the mode mixture (its covariance: :meth:`_mixture_cov`)."""
        X, mu = self._x, self._mu
        self._mixed = (X, mu)  # what _mixture_cov reads (_x is dropped at the coast bound)
        if len(mu) == 1:
            x = X[0]
            self._state = (x[0], x[1], x[2])
            return
        if len(mu) == 3:  # the built-in modes: the loop below, written out
            (m0, m1, m2), (x0, x1, x2) = mu, X
            self._state = (m0 * x0[0] + m1 * x1[0] + m2 * x2[0],
                           m0 * x0[1] + m1 * x1[1] + m2 * x2[1],
                           m0 * x0[2] + m1 * x1[2] + m2 * x2[2])  # fmt: skip
            return
        th = om = al = 0.0
        for m, x in zip(mu, X):
            th += m * x[0]
            om += m * x[1]
            al += m * x[2]
        self._state = (th, om, al)

    def _mixture_cov(self) -> tuple[float, ...]:
        """Moment-matched covariance (upper triangle) of the mode mixture about
        :attr:`crank_state` (the batch path needs it; streaming forces and their std do not).
        """
        X, mu = self._mixed
        if len(mu) == 1:
            return tuple(X[0][3:])
        th, om, al = self._state
        p00 = p01 = p02 = p11 = p12 = p22 = 0.0
        for m, x in zip(mu, X):
            d0, d1, d2 = x[0] - th, x[1] - om, x[2] - al
            p00 += m * (x[3] + d0 * d0)
            p01 += m * (x[4] + d0 * d1)
            p02 += m * (x[5] + d0 * d2)
            p11 += m * (x[6] + d1 * d1)
            p12 += m * (x[7] + d1 * d2)
            p22 += m * (x[8] + d2 * d2)
        return (p00, p01, p02, p11, p12, p22)

    # ------------------------------------------------------------------ smoother
    def _smooth(
        self, pts: np.ndarray, fwd: dict[str, np.ndarray], var: list | None = None
    ) -> dict[str, np.ndarray]:
        """Fixed-interval smoother: smoothed mode probabilities -> process noise per frame ->
        Rauch-Tung-Striebel on the accelerating model, then expectation-maximisation of that
        process noise from the smoothed acceleration increments."""
        # The same filter backwards in time (the model is reversible: omega changes sign).
        bwd = self._forward(pts[::-1].copy(), reverse=True, var=None if var is None else var[::-1])
        mu_f, mu_b = fwd["mode_probabilities"], bwd["mode_probabilities"][::-1]
        both = mu_f * mu_b
        total = both.sum(axis=1, keepdims=True)
        mu_s = np.where(total > 0, both / np.where(total > 0, total, 1.0), mu_f)
        q_modes = np.array(
            [m["q"] if m["kind"] == "accelerating" else _SMOOTH_CV_Q for m in self.modes]
        )
        q = mu_s @ q_modes
        q = np.where(np.isfinite(q), q, float(q_modes.max()))
        # Noise from the whole run (offline): the forward filter's last estimate.
        finite = fwd["noise_std_mm"][np.isfinite(fwd["noise_std_mm"])]
        noise_var = float(finite[-1]) ** 2 if finite.size else _NOISE_PRIOR_MM**2
        out = self._rts(pts, q, noise_var, fwd["measurement_accepted"], var)
        if out is None:
            return {**fwd, "mode_probabilities": mu_s}
        dt = self._dt
        width = max(_EM_WINDOW_S * self.frame_rate, 1.0)
        kernel = np.exp(-0.5 * (np.arange(-3 * width, 3 * width + 1) / width) ** 2)
        for _ in range(_EM_ITERATIONS):
            xs, ps, cross = out
            # E[(alpha_k - alpha_{k-1})^2 | all frames], the increment into frame k.
            du = np.diff(xs[:, 2])
            u2 = du * du + ps[1:, 2, 2] + ps[:-1, 2, 2] - 2.0 * cross[1:, 2, 2]
            u2 = np.where(np.isfinite(u2), u2, 0.0)
            ok = np.isfinite(du).astype(float)
            local = np.convolve(u2, kernel, "same") / np.maximum(
                np.convolve(ok, kernel, "same"), 1e-12
            )
            q = np.maximum(np.r_[local[:1], local] / dt, _EM_FLOOR_Q)
            out = self._rts(pts, q, noise_var, fwd["measurement_accepted"], var)
        xs, ps, _ = out  # type: ignore[misc]
        return {
            "state": xs,
            "cov": ps,
            "mode_probabilities": mu_s,
            "process_noise": q,
            "noise_std_mm": np.where(np.isfinite(xs[:, 0]), math.sqrt(noise_var), np.nan),
        }

    def _rts(
        self, pts: np.ndarray, q: np.ndarray, noise_var: float, use: np.ndarray,
        var: list | None = None,
    ):  # fmt: skip
        """Kalman filter and Rauch-Tung-Striebel smoother on the accelerating model with the
        process noise ``q[k]`` [rad^2/s^5] into frame k. Returns the smoothed means (n, 3),
        covariances (n, 3, 3) and lag-one covariances cov(x_k, x_{k-1}) (n, 3, 3), or None when
        P1 is never seen. ``use`` (n,): the frames whose measurement the forward filter
        accepted (the others are treated as lost)."""
        n = pts.shape[0]
        dt = self._dt
        h = 0.5 * dt * dt
        F = np.array([[1.0, dt, h], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        G = np.array([h, dt, 1.0])
        GG = np.outer(G, G)
        H = np.array([1.0, *self._h])  # the angle, or its mean over the exposure
        xf = np.full((n, 3), np.nan)
        pf = np.full((n, 3, 3), np.nan)
        xp = np.full((n, 3), np.nan)
        pp = np.full((n, 3, 3), np.nan)
        x = p = None
        start = None
        saved_var = self._var
        for k, row in enumerate(pts.tolist()):
            if var is not None:
                self._var = var[k]
            if x is None:
                if not (math.isfinite(row[0]) and math.isfinite(row[1])):
                    continue
                if not use[k]:
                    continue
                y, jj = self._measure(row, math.atan2(row[1], row[0]))[:2]  # type: ignore[index]
                r = noise_var / jj
                x = np.array([y, 0.0, 0.0])
                # theta = y - h1 omega - h2 alpha, with omega and alpha still unknown.
                p = np.diag([0.0, _INITIAL_STD[0] ** 2, _INITIAL_STD[1] ** 2])
                p[0, 0] = r + H[1] ** 2 * p[1, 1] + H[2] ** 2 * p[2, 2]
                p[0, 1] = p[1, 0] = -H[1] * p[1, 1]
                p[0, 2] = p[2, 0] = -H[2] * p[2, 2]
                xp[k], pp[k], xf[k], pf[k] = x, p, x, p
                start = k
                continue
            x = F @ x
            p = F @ p @ F.T + (q[k] * dt) * GG
            xp[k], pp[k] = x, p
            meas = self._measure(row, float(H @ x), float(x[1])) if use[k] else None
            if meas is not None:
                y, r = meas[0], noise_var / meas[1]
                ph = p @ H
                s = float(H @ ph) + r
                gain = ph / s
                x = x + gain * (y - float(H @ x))
                p = p - np.outer(gain, ph)
            xf[k], pf[k] = x, p
        self._var = saved_var
        if start is None:
            return None
        xs, ps = xf.copy(), pf.copy()
        cross = np.full((n, 3, 3), np.nan)
        for k in range(n - 2, start - 1, -1):
            gain = np.linalg.solve(pp[k + 1].T, (pf[k] @ F.T).T).T
            xs[k] = xf[k] + gain @ (xs[k + 1] - xp[k + 1])
            ps[k] = pf[k] + gain @ (ps[k + 1] - pp[k + 1]) @ gain.T
            cross[k + 1] = ps[k + 1] @ gain.T
        return xs, ps, cross


#: Upper-triangle entries of the calibration's 4 x 4 information matrix, in storage order.
_CAL_UPPER = ((0, 0), (0, 1), (0, 2), (0, 3), (1, 1), (1, 2), (1, 3), (2, 2), (2, 3), (3, 3))


def _mix(into: list, noise_terms: list, X: list, mu: list) -> list[tuple]:
    """IMM mixing: per mode, the probability ``c`` of being in it after the transition and the
    probability-weighted blend of all modes' moments it starts from, as ``(c, theta, omega,
    alpha, p00, p01, p02, p11, p12, p22, accelerating, noise_terms)``. A constant-speed mode
    pins its alpha, so its blend skips the acceleration's moments (zeros)."""
    n_modes = len(mu)
    out = []
    for j in range(n_modes):
        ca, terms = noise_terms[j]
        row = into[j]
        a = [row[i] * mu[i] for i in range(n_modes)]
        cj = 0.0
        for v in a:
            cj += v
        if n_modes == 1:
            out.append((cj, *X[0], ca, terms))
            continue
        ws = [v / cj for v in a]
        th = om = al = 0.0
        for wi, xi in zip(ws, X):
            th += wi * xi[0]
            om += wi * xi[1]
            if ca:
                al += wi * xi[2]
        p00 = p01 = p02 = p11 = p12 = p22 = 0.0
        for wi, xi in zip(ws, X):
            d0, d1 = xi[0] - th, xi[1] - om
            p00 += wi * (xi[3] + d0 * d0)
            p01 += wi * (xi[4] + d0 * d1)
            p11 += wi * (xi[6] + d1 * d1)
            if ca:
                d2 = xi[2] - al
                p02 += wi * (xi[5] + d0 * d2)
                p12 += wi * (xi[7] + d1 * d2)
                p22 += wi * (xi[8] + d2 * d2)
        out.append((cj, th, om, al, p00, p01, p02, p11, p12, p22, ca, terms))
    return out


def _mix3(into: list, noise_terms: list, X: list, mu: list) -> list[tuple]:
    """:func:`_mix` for three modes (the built-in sensors'), written out: the same operations in
    the same order."""
    x0, x1, x2 = X
    m0, m1, m2 = mu
    t00, t01, t02, t03, t04, t05, t06, t07, t08 = x0
    t10, t11, t12, t13, t14, t15, t16, t17, t18 = x1
    t20, t21, t22, t23, t24, t25, t26, t27, t28 = x2
    out = []
    for (i0, i1, i2), (ca, terms) in zip(into, noise_terms):
        a0, a1, a2 = i0 * m0, i1 * m1, i2 * m2
        cj = a0 + a1 + a2
        w0, w1, w2 = a0 / cj, a1 / cj, a2 / cj
        th = w0 * t00 + w1 * t10 + w2 * t20
        om = w0 * t01 + w1 * t11 + w2 * t21
        e0, e1, e2 = t00 - th, t10 - th, t20 - th
        f0, f1, f2 = t01 - om, t11 - om, t21 - om
        p00 = w0 * (t03 + e0 * e0) + w1 * (t13 + e1 * e1) + w2 * (t23 + e2 * e2)
        p01 = w0 * (t04 + e0 * f0) + w1 * (t14 + e1 * f1) + w2 * (t24 + e2 * f2)
        p11 = w0 * (t06 + f0 * f0) + w1 * (t16 + f1 * f1) + w2 * (t26 + f2 * f2)
        if ca:
            al = w0 * t02 + w1 * t12 + w2 * t22
            g0, g1, g2 = t02 - al, t12 - al, t22 - al
            p02 = w0 * (t05 + e0 * g0) + w1 * (t15 + e1 * g1) + w2 * (t25 + e2 * g2)
            p12 = w0 * (t07 + f0 * g0) + w1 * (t17 + f1 * g1) + w2 * (t27 + f2 * g2)
            p22 = w0 * (t08 + g0 * g0) + w1 * (t18 + g1 * g1) + w2 * (t28 + g2 * g2)
        else:
            al = p02 = p12 = p22 = 0.0
        out.append((cj, th, om, al, p00, p01, p02, p11, p12, p22, ca, terms))
    return out


def _is_real(value: Any) -> bool:
    """A finite int or float, not a bool (the constructor's checks of its physical numbers)."""
    return not isinstance(value, bool) and isinstance(value, int | float) and math.isfinite(value)


def _cholesky4(a: list[float]) -> tuple[float, ...]:
    """Lower Cholesky factor of a 4 x 4 symmetric positive-definite matrix given by its upper
    triangle in :data:`_CAL_UPPER` order, as its lower triangle row by row ``(l00, l10, l11,
    l20, l21, l22, l30, l31, l32, l33)``. Written out (no loops, no lists): the calibration
    update runs every frame; the operations are those of the textbook row-by-row loop, in its
    order, so the result is the same to the bit."""
    a00, a01, a02, a03, a11, a12, a13, a22, a23, a33 = a
    # Each pivot floored at 1e-300 as max(v, 1e-300) would (NaN stays NaN).
    l00 = math.sqrt(1e-300 if a00 < 1e-300 else a00)
    l10 = a01 / l00
    v = a11 - l10 * l10
    l11 = math.sqrt(1e-300 if v < 1e-300 else v)
    l20 = a02 / l00
    l21 = (a12 - l20 * l10) / l11
    v = a22 - l20 * l20 - l21 * l21
    l22 = math.sqrt(1e-300 if v < 1e-300 else v)
    l30 = a03 / l00
    l31 = (a13 - l30 * l10) / l11
    l32 = (a23 - l30 * l20 - l31 * l21) / l22
    v = a33 - l30 * l30 - l31 * l31 - l32 * l32
    l33 = math.sqrt(1e-300 if v < 1e-300 else v)
    return l00, l10, l11, l20, l21, l22, l30, l31, l32, l33


def _solve4(low: tuple[float, ...], b) -> tuple[float, float, float, float]:
    """``A x = b`` with ``A = low low'`` (:func:`_cholesky4`): forward, then back
    substitution."""
    l00, l10, l11, l20, l21, l22, l30, l31, l32, l33 = low
    y0 = b[0] / l00
    y1 = (b[1] - l10 * y0) / l11
    y2 = (b[2] - l20 * y0 - l21 * y1) / l22
    y3 = (b[3] - l30 * y0 - l31 * y1 - l32 * y2) / l33
    x3 = y3 / l33
    x2 = (y2 - l32 * x3) / l22
    x1 = (y1 - l21 * x2 - l31 * x3) / l11
    x0 = (y0 - l10 * x1 - l20 * x2 - l30 * x3) / l00
    return x0, x1, x2, x3


def _sg_weights(dt: float) -> tuple[float, ...]:
    """Weights of the acceleration [rad/s^2] at the centre of a least-squares quadratic
    through ``2 _SG_HALF + 1`` angles [rad] ``dt`` apart (oldest first)."""
    i = np.arange(-_SG_HALF, _SG_HALF + 1, dtype=float)
    d = i * i - np.mean(i * i)
    return tuple((2.0 * d / np.sum(d * d) / (dt * dt)).tolist())


def _sg_gain_table() -> np.ndarray:
    i = np.arange(-_SG_HALF, _SG_HALF + 1, dtype=float)
    d = i * i - np.mean(i * i)
    w = 2.0 * d / np.sum(d * d)
    x = np.linspace(0.0, math.pi, _SG_TABLE + 1)
    resp = np.cos(np.outer(x, i)) @ w
    x2 = np.where(x > 0, x * x, 1.0)
    return np.where(x > 0, -resp / x2, 1.0)


_SG_TABLE = 512
_SG_SCALE = _SG_TABLE / math.pi  # table entries per rad


def _sg_gain(x: float) -> float:
    """Response of the quadratic fit's acceleration to ``cos(x k)`` (``x`` rad per frame)
    relative to the true ``-x^2 cos``: 1 for slow harmonics, less for fast ones."""
    if x >= math.pi:
        return 0.0
    u = x * _SG_SCALE
    i = int(u)
    t = _SG_GAIN[i]
    return t + (u - i) * (_SG_GAIN[i + 1] - t)


def _full_cov(p) -> np.ndarray:
    """Upper triangle (6 floats, or 6 arrays of one shape) -> covariance (..., 3, 3)."""
    p00, p01, p02, p11, p12, p22 = p
    if isinstance(p00, float):
        return np.array(((p00, p01, p02), (p01, p11, p12), (p02, p12, p22)))
    rows = [np.stack(r, -1) for r in ((p00, p01, p02), (p01, p11, p12), (p02, p12, p22))]
    return np.stack(rows, -2)


def _as_points(points: Any) -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"points must have shape (n, 4) as [x1, y1, x2, y2] mm, got {arr.shape}")
    return arr


_SG_GAIN = _sg_gain_table().tolist()
