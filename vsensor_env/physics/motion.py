"""Crank-speed laws: the paper's training (multi-sine) and test (steps) motions, chirps,
piecewise-linear ramps, laws one after another (:class:`Segments`), the randomised training
mix (:func:`random_mix`), and helpers.

Every law maps time t [s] to the crank speed [rad/s] and its time derivative [rad/s^2]. Laws are
vectorised over t and describe themselves with ``to_dict()`` so that datasets can record them.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "CHIRP_SWEEPS",
    "REV_PER_S",
    "CallableLaw",
    "Chirp",
    "ConstantSpeed",
    "MotionLaw",
    "MultiSine",
    "MIX_FAMILIES",
    "PiecewiseLinear",
    "Segments",
    "Steps",
    "as_law",
    "law_from_dict",
    "law_speed_bounds",
    "random_mix",
    "spectrum",
]

#: One revolution per second in rad/s.
REV_PER_S = 2.0 * math.pi


class MotionLaw:
    """Base class: ``speed(t)`` [rad/s] and ``acceleration(t)`` [rad/s^2], vectorised."""

    def speed(self, t):
        raise NotImplementedError

    def acceleration(self, t):
        raise NotImplementedError

    def __call__(self, t):
        return self.speed(t)

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError


def _check_finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name}={value!r} must be finite")
    return value


@dataclass(frozen=True)
class ConstantSpeed(MotionLaw):
    """A constant crank speed [rad/s]."""

    value: float = 2.0 * REV_PER_S

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _check_finite("value", self.value))

    def speed(self, t):
        if isinstance(t, (float, int)):  # fast path: the env asks once per step
            return self.value
        return np.full(np.shape(t), self.value) if np.ndim(t) else self.value

    def acceleration(self, t):
        if isinstance(t, (float, int)):
            return 0.0
        return np.zeros(np.shape(t)) if np.ndim(t) else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"type": "constant", "value": self.value}


@dataclass(frozen=True)
class MultiSine(MotionLaw):
    """``mean + sum_k amplitude_k sin(2 pi frequency_k t + phase_k)`` [rad/s].

    The paper's training law (its Figure 6). Use :meth:`random` for a seeded draw that stays
    inside speed bounds.
    """

    mean: float
    amplitudes: tuple[float, ...]
    frequencies: tuple[float, ...]
    phases: tuple[float, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", _check_finite("mean", self.mean))
        arrays = {}
        for name in ("amplitudes", "frequencies", "phases"):
            values = tuple(float(v) for v in getattr(self, name))
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"{name}={values!r} must be finite")
            object.__setattr__(self, name, values)
            arrays[name] = values
        n = {len(v) for v in arrays.values()}
        if len(n) != 1:
            raise ValueError(
                "amplitudes, frequencies and phases must have the same length, got "
                f"{[len(v) for v in arrays.values()]}"
            )
        if any(f < 0 for f in self.frequencies):
            raise ValueError(f"frequencies={self.frequencies!r} Hz must be non-negative")

    @classmethod
    def random(
        cls,
        seed: int | None = None,
        *,
        n_components: int = 8,
        min_speed: float = 0.5 * REV_PER_S,
        max_speed: float = 3.0 * REV_PER_S,
        min_frequency: float = 0.005,
        max_frequency: float = 0.5,
    ) -> MultiSine:
        """A seeded random multi-sine that never leaves ``[min_speed, max_speed]`` [rad/s].

        Frequencies [Hz] are log-uniform in ``[min_frequency, max_frequency]``, phases uniform,
        and the random amplitudes are scaled so that their sum is half the speed range, which
        bounds the law by construction.
        """
        if not (0 < min_speed < max_speed):
            raise ValueError(
                f"need 0 < min_speed < max_speed, got min_speed={min_speed}, max_speed={max_speed}"
            )
        if not (0 < min_frequency <= max_frequency):
            raise ValueError(
                f"need 0 < min_frequency <= max_frequency, got {min_frequency}, {max_frequency}"
            )
        if n_components < 1:
            raise ValueError(f"n_components={n_components} must be at least 1")
        rng = np.random.default_rng(seed)
        freqs = np.exp(rng.uniform(np.log(min_frequency), np.log(max_frequency), n_components))
        weights = rng.uniform(0.2, 1.0, n_components)
        amps = weights / weights.sum() * (max_speed - min_speed) / 2.0
        phases = rng.uniform(0.0, 2.0 * np.pi, n_components)
        return cls(
            mean=(max_speed + min_speed) / 2.0,
            amplitudes=tuple(amps),
            frequencies=tuple(freqs),
            phases=tuple(phases),
        )

    def _arg(self, t):
        t = np.asarray(t, dtype=float)
        f = np.asarray(self.frequencies)
        return 2.0 * np.pi * f * t[..., None] + np.asarray(self.phases)

    def speed(self, t):
        out = self.mean + np.sin(self._arg(t)) @ np.asarray(self.amplitudes)
        return float(out) if np.ndim(t) == 0 else out

    def acceleration(self, t):
        gain = 2.0 * np.pi * np.asarray(self.frequencies) * np.asarray(self.amplitudes)
        out = np.cos(self._arg(t)) @ gain
        return float(out) if np.ndim(t) == 0 else out

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": "multisine",
            "mean": self.mean,
            "amplitudes": list(self.amplitudes),
            "frequencies": list(self.frequencies),
            "phases": list(self.phases),
        }


def _step(x, x0, h0, x1, h1):
    """RecurDyn/ADAMS STEP: cubic from h0 at x0 to h1 at x1, flat outside. Value, derivative."""
    d = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
    inside = (x > x0) & (x < x1)
    value = h0 + (h1 - h0) * d * d * (3.0 - 2.0 * d)
    deriv = np.where(inside, (h1 - h0) * 6.0 * d * (1.0 - d) / (x1 - x0), 0.0)
    return value, deriv


@dataclass(frozen=True)
class Steps(MotionLaw):
    """Piecewise-constant speed levels [rad/s] joined by smooth cubic STEP transitions.

    The paper's test law (its Figure 7) uses RecurDyn's STEP function. Level ``k`` holds for
    ``hold`` seconds, then the speed moves to level ``k+1`` in ``transition`` seconds along
    ``h0 + (h1 - h0) d^2 (3 - 2 d)``. After the last level the speed stays constant.
    """

    levels: tuple[float, ...] = tuple(REV_PER_S * v for v in (1.0, 2.5, 1.5, 2.8, 0.8, 2.0, 1.2))
    hold: float = 1.2
    transition: float = 0.9

    def __post_init__(self) -> None:
        levels = tuple(float(v) for v in self.levels)
        if len(levels) < 1 or not all(math.isfinite(v) for v in levels):
            raise ValueError(
                f"levels={self.levels!r} must be a non-empty sequence of finite speeds"
            )
        object.__setattr__(self, "levels", levels)
        for name in ("hold", "transition"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name}={value!r} s must be positive")
            object.__setattr__(self, name, value)

    @property
    def duration(self) -> float:
        """Time [s] at which the last level is reached and held."""
        return (len(self.levels) - 1) * (self.hold + self.transition) + self.hold

    def _eval(self, t):
        t = np.asarray(t, dtype=float)
        value = np.full(t.shape, self.levels[0])
        deriv = np.zeros(t.shape)
        period = self.hold + self.transition
        for k in range(len(self.levels) - 1):
            x0 = k * period + self.hold
            v, d = _step(t, x0, 0.0, x0 + self.transition, self.levels[k + 1] - self.levels[k])
            value = value + v
            deriv = deriv + d
        return value, deriv

    def speed(self, t):
        out = self._eval(t)[0]
        return float(out) if np.ndim(t) == 0 else out

    def acceleration(self, t):
        out = self._eval(t)[1]
        return float(out) if np.ndim(t) == 0 else out

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": "steps",
            "levels": list(self.levels),
            "hold": self.hold,
            "transition": self.transition,
        }


CHIRP_SWEEPS = ("linear", "exponential")


@dataclass(frozen=True)
class Chirp(MotionLaw):
    """``mean + amplitude sin(phi(t) + phase)`` [rad/s] whose frequency sweeps ``f0 -> f1``.

    The instantaneous frequency [Hz] (:meth:`frequency`) is ``f0`` until ``start``, sweeps to
    ``f1`` over ``duration`` seconds (``sweep="linear"``: ``f0 + (f1 - f0) tau / duration``;
    ``"exponential"``: ``f0 (f1 / f0)^(tau / duration)``, both frequencies positive), then
    stays at ``f1``; ``phi`` is its integral, so speed and acceleration are smooth everywhere.
    The speed never leaves ``mean +- |amplitude|`` and the acceleration peaks at about
    ``2 pi |amplitude| max(f0, f1)`` [rad/s^2].
    """

    mean: float
    amplitude: float
    f0: float
    f1: float
    duration: float
    sweep: str = "linear"
    phase: float = 0.0
    start: float = 0.0

    def __post_init__(self) -> None:
        for name in ("mean", "amplitude", "f0", "f1", "duration", "phase", "start"):
            object.__setattr__(self, name, _check_finite(name, getattr(self, name)))
        if self.duration <= 0:
            raise ValueError(f"duration={self.duration!r} s must be positive")
        if self.sweep not in CHIRP_SWEEPS:
            raise ValueError(f"sweep={self.sweep!r} must be one of {CHIRP_SWEEPS}")
        low = 0.0 if self.sweep == "linear" else 1e-12
        if self.f0 < low or self.f1 < low:
            need = "non-negative" if self.sweep == "linear" else "positive (exponential sweep)"
            raise ValueError(f"f0={self.f0!r}, f1={self.f1!r} Hz must be {need}")

    def _tau(self, t):
        return np.clip(np.asarray(t, dtype=float) - self.start, 0.0, self.duration)

    def frequency(self, t):
        """Instantaneous frequency [Hz] at ``t`` [s]."""
        x = self._tau(t) / self.duration
        if self.sweep == "linear":
            out = self.f0 + (self.f1 - self.f0) * x
        else:
            out = self.f0 * (self.f1 / self.f0) ** x
        return float(out) if np.ndim(t) == 0 else out

    def _phi(self, t):
        t = np.asarray(t, dtype=float)
        tau, d = self._tau(t), self.duration
        if self.sweep == "linear":
            swept = self.f0 * tau + (self.f1 - self.f0) * tau * tau / (2.0 * d)
        elif self.f0 == self.f1:
            swept = self.f0 * tau
        else:
            rate = math.log(self.f1 / self.f0) / d
            swept = self.f0 * np.expm1(rate * tau) / rate
        before = np.minimum(t - self.start, 0.0) * self.f0
        after = np.maximum(t - self.start - d, 0.0) * self.f1
        return 2.0 * np.pi * (before + swept + after) + self.phase

    def speed(self, t):
        out = self.mean + self.amplitude * np.sin(self._phi(t))
        return float(out) if np.ndim(t) == 0 else out

    def acceleration(self, t):
        f = np.asarray(self.frequency(t), dtype=float)
        out = self.amplitude * np.cos(self._phi(t)) * 2.0 * np.pi * f
        return float(out) if np.ndim(t) == 0 else out

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": "chirp",
            "mean": self.mean,
            "amplitude": self.amplitude,
            "f0": self.f0,
            "f1": self.f1,
            "duration": self.duration,
            "sweep": self.sweep,
            "phase": self.phase,
            "start": self.start,
        }


@dataclass(frozen=True)
class PiecewiseLinear(MotionLaw):
    """Speed [rad/s] linear between knots ``(times[k], speeds[k])``: ramps and holds.

    Constant at ``speeds[0]`` before the first knot and at ``speeds[-1]`` after the last. The
    acceleration is the slope of the segment that holds ``t`` (right-continuous: at a knot it
    is the next segment's), zero outside; it jumps at the knots. :meth:`random` draws a seeded
    profile within speed and acceleration bounds.
    """

    times: tuple[float, ...]
    speeds: tuple[float, ...]

    def __post_init__(self) -> None:
        times = tuple(float(v) for v in self.times)
        speeds = tuple(float(v) for v in self.speeds)
        if len(times) < 1 or len(times) != len(speeds):
            raise ValueError(
                f"times ({len(times)}) and speeds ({len(speeds)}) must be non-empty and of "
                "the same length"
            )
        if not all(math.isfinite(v) for v in times + speeds):
            raise ValueError(f"times={times!r} and speeds={speeds!r} must be finite")
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"times={times!r} s must be strictly increasing")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "speeds", speeds)

    @classmethod
    def random(
        cls,
        seed: int | None = None,
        *,
        duration: float = 30.0,
        min_speed: float = 0.5 * REV_PER_S,
        max_speed: float = 3.0 * REV_PER_S,
        min_segment: float = 0.5,
        max_segment: float = 2.5,
        max_acceleration: float = 40.0,
        hold_probability: float = 0.3,
        start_speed: float | None = None,
    ) -> PiecewiseLinear:
        """A seeded random profile over ``[0, duration]`` s.

        Segment lengths [s] are uniform in ``[min_segment, max_segment]``; each segment holds
        the speed with probability ``hold_probability``, else ramps to a speed uniform in
        ``[min_speed, max_speed]`` [rad/s], pulled towards the previous one so that
        ``|slope| <= max_acceleration`` [rad/s^2]. ``start_speed`` defaults to a uniform draw.
        """
        if not (0 < min_speed < max_speed):
            raise ValueError(
                f"need 0 < min_speed < max_speed, got min_speed={min_speed}, max_speed={max_speed}"
            )
        if not (0 < min_segment <= max_segment):
            raise ValueError(
                f"need 0 < min_segment <= max_segment, got {min_segment}, {max_segment} s"
            )
        if not (duration > 0 and max_acceleration > 0 and 0 <= hold_probability <= 1):
            raise ValueError(
                f"need duration > 0, max_acceleration > 0 and 0 <= hold_probability <= 1, got "
                f"{duration}, {max_acceleration}, {hold_probability}"
            )
        rng = np.random.default_rng(seed)
        v = rng.uniform(min_speed, max_speed) if start_speed is None else float(start_speed)
        if not min_speed <= v <= max_speed:
            raise ValueError(f"start_speed={v!r} must lie in [{min_speed}, {max_speed}] rad/s")
        times, speeds = [0.0], [v]
        while times[-1] < duration:
            dt = rng.uniform(min_segment, max_segment)
            hold = rng.uniform() < hold_probability
            target = rng.uniform(min_speed, max_speed)
            if not hold:
                reach = max_acceleration * dt
                v = float(np.clip(target, v - reach, v + reach))
            times.append(times[-1] + dt)
            speeds.append(v)
        return cls(tuple(times), tuple(speeds))

    def speed(self, t):
        out = np.interp(np.asarray(t, dtype=float), self.times, self.speeds)
        return float(out) if np.ndim(t) == 0 else out

    def acceleration(self, t):
        t = np.asarray(t, dtype=float)
        knots = np.asarray(self.times)
        if knots.size < 2:
            out = np.zeros(t.shape)
        else:
            slopes = np.diff(self.speeds) / np.diff(knots)
            k = np.searchsorted(knots, t, side="right") - 1
            inside = (k >= 0) & (k < slopes.size)
            out = np.where(inside, slopes[np.clip(k, 0, slopes.size - 1)], 0.0)
        return float(out) if np.ndim(t) == 0 else out

    def to_dict(self) -> dict[str, Any]:
        return {"type": "piecewise_linear", "times": list(self.times), "speeds": list(self.speeds)}


@dataclass(frozen=True)
class CallableLaw(MotionLaw):
    """Any user function ``t -> speed`` [rad/s], with an optional derivative.

    Without ``derivative``, the acceleration is a central difference with step ``dt`` [s].
    """

    function: Callable[[Any], Any]
    derivative: Callable[[Any], Any] | None = None
    dt: float = 1e-5
    name: str = field(default="callable")

    def __post_init__(self) -> None:
        if not callable(self.function):
            raise ValueError(f"function={self.function!r} must be callable t -> speed [rad/s]")
        if self.derivative is not None and not callable(self.derivative):
            raise ValueError(f"derivative={self.derivative!r} must be callable or None")

    def speed(self, t):
        out = self.function(t)
        arr = np.asarray(out, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"the motion law {self.name!r} returned a non-finite speed at t={t}")
        return float(arr) if np.ndim(t) == 0 else np.broadcast_to(arr, np.shape(t)).copy()

    def acceleration(self, t):
        if self.derivative is not None:
            out = np.asarray(self.derivative(t), dtype=float)
        else:
            t_arr = np.asarray(t, dtype=float)
            out = (
                np.asarray(self.function(t_arr + self.dt), dtype=float)
                - np.asarray(self.function(t_arr - self.dt), dtype=float)
            ) / (2 * self.dt)
        return float(out) if np.ndim(t) == 0 else np.broadcast_to(out, np.shape(t)).copy()

    def to_dict(self) -> dict[str, Any]:
        return {"type": "callable", "name": self.name}


@dataclass(frozen=True)
class Segments(MotionLaw):
    """Laws one after another: ``laws[k]`` drives the speed from ``starts[k]`` [s] to the next
    start (the last one for ever), at its own time ``t - starts[k]``.

    ``starts[0]`` must be 0. The speed is whatever each law gives, so it jumps at a start unless
    the laws join up (:func:`random_mix` makes them join in speed; the acceleration may jump).
    Before 0 the first law runs at negative time.
    """

    laws: tuple[MotionLaw, ...]
    starts: tuple[float, ...]

    def __post_init__(self) -> None:
        laws, starts = tuple(self.laws), tuple(float(v) for v in self.starts)
        if not laws or len(laws) != len(starts):
            raise ValueError(
                f"laws ({len(laws)}) and starts ({len(starts)}) must be non-empty and of the "
                "same length"
            )
        if not all(isinstance(law, MotionLaw) for law in laws):
            raise ValueError("every entry of laws must be a MotionLaw")
        if starts[0] != 0.0 or any(b <= a for a, b in zip(starts, starts[1:])):
            raise ValueError(f"starts={starts!r} s must begin at 0 and strictly increase")
        if not all(math.isfinite(v) for v in starts):
            raise ValueError(f"starts={starts!r} s must be finite")
        object.__setattr__(self, "laws", laws)
        object.__setattr__(self, "starts", starts)

    def _eval(self, t, what: str):
        if isinstance(t, (float, int)):  # one instant: the env asks once per step
            k = max(bisect.bisect_right(self.starts, float(t)) - 1, 0)
            return float(getattr(self.laws[k], what)(float(t) - self.starts[k]))
        t = np.asarray(t, dtype=float)
        k = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, None)
        out = np.empty(t.shape)
        for i in np.unique(k):
            sel = k == i
            out[sel] = getattr(self.laws[i], what)(t[sel] - self.starts[i])
        return float(out) if np.ndim(t) == 0 else out

    def speed(self, t):
        return self._eval(t, "speed")

    def acceleration(self, t):
        return self._eval(t, "acceleration")

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": "segments",
            "starts": list(self.starts),
            "laws": [law.to_dict() for law in self.laws],
        }


#: Families of :func:`random_mix`.
MIX_FAMILIES = ("multisine", "steps", "chirp", "ramps", "hold")


def _uniform_log(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _mix_segment(
    family: str, rng: np.random.Generator, v0: float, duration: float, p: Mapping[str, Any]
) -> MotionLaw:
    """One law of ``family`` over ``duration`` s that starts at speed ``v0`` [rad/s] and stays
    within the speed bounds and (about) the acceleration bound of ``p``."""
    lo, hi, amax = p["min_speed"], p["max_speed"], p["max_acceleration"]
    f_lo, f_hi = p["frequencies_hz"]
    if family == "steps":
        hold = rng.uniform(*p["hold_s"])
        levels = [v0]
        while True:
            levels.append(float(rng.uniform(lo, hi)))
            law = Steps(tuple(levels), hold=hold, transition=1.0)
            if law.duration >= duration:
                break
        # The STEP's peak acceleration is 1.5 dv / transition: keep it within amax.
        jump = max(abs(b - a) for a, b in zip(levels, levels[1:]))
        t_min = max(p["transition_s"][0], 1.5 * jump / amax)
        transition = rng.uniform(t_min, max(t_min, p["transition_s"][1]))
        return Steps(tuple(levels), hold=hold, transition=transition)
    if family == "hold":  # a machine running at its speed: constant at v0
        return ConstantSpeed(v0)
    if family == "ramps":
        return PiecewiseLinear.random(
            int(rng.integers(2**31)), duration=duration, min_speed=lo, max_speed=hi,
            min_segment=p["ramp_segment_s"][0], max_segment=p["ramp_segment_s"][1],
            max_acceleration=rng.uniform(0.1, 1.0) * amax,
            hold_probability=p["ramp_hold_probability"],
            start_speed=v0,
        )  # fmt: skip
    if family == "chirp":
        amp = rng.uniform(0.05, 0.5) * (hi - lo)
        # mean within [v0 - amp, v0 + amp] (so that v0 is on the sine) and [lo + amp, hi - amp]
        m = rng.uniform(max(v0 - amp, lo + amp), min(v0 + amp, hi - amp))
        phase = math.asin(max(-1.0, min(1.0, (v0 - m) / amp)))
        if rng.uniform() < 0.5:
            phase = math.pi - phase  # the other crossing: the acceleration starts the other way
        top = min(f_hi, amax / (2.0 * math.pi * amp))
        f0, f1 = (_uniform_log(rng, f_lo, max(f_lo, top)) for _ in range(2))
        sweep = CHIRP_SWEEPS[int(rng.integers(2))]
        return Chirp(m, amp, f0, f1, duration=duration, sweep=sweep, phase=phase)
    if family == "multisine":
        n = int(rng.integers(3, 9))
        law = MultiSine.random(
            int(rng.integers(2**31)), n_components=n, min_speed=lo, max_speed=hi,
            min_frequency=f_lo, max_frequency=f_hi,
        )  # fmt: skip
        amps, phases = np.asarray(law.amplitudes), np.asarray(law.phases)
        reach, s0 = float(amps.sum()), float(amps @ np.sin(phases))
        peak = float(2.0 * np.pi * np.asarray(law.frequencies) @ amps)
        # Scale the amplitudes by c and move the mean so that speed(0) = v0 within bounds.
        c = min(1.0, amax / peak)
        if reach + s0 > 0:
            c = min(c, (v0 - lo) / (reach + s0))
        if reach - s0 > 0:
            c = min(c, (hi - v0) / (reach - s0))
        return MultiSine(v0 - c * s0, tuple(c * amps), law.frequencies, tuple(phases))
    raise ValueError(f"family={family!r} must be one of {MIX_FAMILIES}")


def random_mix(
    seed: int | None = None,
    *,
    duration: float,
    families: Sequence[str] = MIX_FAMILIES,
    weights: Sequence[float] | None = None,
    segment_s: tuple[float, float] = (4.0, 12.0),
    min_speed: float = 0.4 * REV_PER_S,
    max_speed: float = 3.2 * REV_PER_S,
    max_acceleration: float = 90.0,
    frequencies_hz: tuple[float, float] = (0.02, 2.0),
    hold_s: tuple[float, float] = (0.2, 2.5),
    transition_s: tuple[float, float] = (0.15, 1.5),
    ramp_segment_s: tuple[float, float] = (0.2, 2.5),
    ramp_hold_probability: float = 0.3,
) -> Segments:
    """A seeded randomised training law: segments of random families, joined in speed.

    Each segment lasts ``segment_s`` seconds (uniform) and draws its family from ``families``
    with probabilities ``weights`` (default uniform): a random multi-sine (3-8 components,
    log-uniform frequencies in ``frequencies_hz``), random ``Steps`` (random levels, one random
    hold in ``hold_s`` and transition time in ``transition_s`` per segment), a random ``Chirp``
    (linear or exponential between two log-uniform frequencies), random ramps
    (``PiecewiseLinear.random`` with knots ``ramp_segment_s`` apart, each a hold with
    probability ``ramp_hold_probability``) or a hold (constant speed). Every segment starts at
    the speed where the previous one ended, stays within ``[min_speed, max_speed]`` [rad/s] and
    keeps its peak crank acceleration at most ``max_acceleration`` [rad/s^2] (ramps jump in
    acceleration at their knots).
    """
    bad = [f for f in families if f not in MIX_FAMILIES]
    if bad or not families:
        raise ValueError(
            f"families={list(families)!r} must be a non-empty subset of {MIX_FAMILIES}"
        )
    if not (0 < min_speed < max_speed):
        raise ValueError(f"need 0 < min_speed < max_speed, got {min_speed}, {max_speed}")
    probs = (
        np.full(len(families), 1.0 / len(families))
        if weights is None
        else np.asarray(weights, dtype=float)
    )
    if probs.shape != (len(families),) or not (np.all(probs >= 0) and probs.sum() > 0):
        raise ValueError(f"weights={weights!r} must be one non-negative number per family")
    probs = probs / probs.sum()
    if not 0 <= ramp_hold_probability <= 1:
        raise ValueError(f"ramp_hold_probability={ramp_hold_probability!r} must lie in [0, 1]")
    if not (duration > 0 and max_acceleration > 0):
        raise ValueError(f"duration={duration!r} s and max_acceleration={max_acceleration!r} "
                         "rad/s^2 must be positive")  # fmt: skip
    for name, (a, b) in (("segment_s", segment_s), ("frequencies_hz", frequencies_hz),
                         ("hold_s", hold_s), ("transition_s", transition_s),
                         ("ramp_segment_s", ramp_segment_s)):  # fmt: skip
        if not (0 < a <= b and math.isfinite(b)):
            raise ValueError(f"{name}=({a}, {b}) must satisfy 0 < low <= high")
    params = {
        "min_speed": float(min_speed), "max_speed": float(max_speed),
        "max_acceleration": float(max_acceleration), "frequencies_hz": frequencies_hz,
        "hold_s": hold_s, "transition_s": transition_s, "ramp_segment_s": ramp_segment_s,
        "ramp_hold_probability": float(ramp_hold_probability),
    }  # fmt: skip
    rng = np.random.default_rng(np.random.SeedSequence([0 if seed is None else seed, 0x5E6]))
    laws: list[MotionLaw] = []
    starts: list[float] = []
    t, v = 0.0, float(rng.uniform(min_speed, max_speed))
    while t < duration:
        length = float(rng.uniform(*segment_s))
        family = families[int(rng.choice(len(families), p=probs))]
        law = _mix_segment(family, rng, v, length, params)
        laws.append(law)
        starts.append(t)
        t += length
        v = float(np.clip(law.speed(length), min_speed, max_speed))
    return Segments(tuple(laws), tuple(starts))


def law_from_dict(data: dict[str, Any]) -> MotionLaw:
    """Rebuild a law from :meth:`MotionLaw.to_dict` (callables cannot be rebuilt)."""
    kind = data.get("type")
    if kind == "constant":
        return ConstantSpeed(data["value"])
    if kind == "multisine":
        return MultiSine(
            data["mean"],
            tuple(data["amplitudes"]),
            tuple(data["frequencies"]),
            tuple(data["phases"]),
        )
    if kind == "steps":
        return Steps(tuple(data["levels"]), data["hold"], data["transition"])
    if kind == "chirp":
        return Chirp(**{k: v for k, v in data.items() if k != "type"})
    if kind == "piecewise_linear":
        return PiecewiseLinear(tuple(data["times"]), tuple(data["speeds"]))
    if kind == "segments":
        laws = tuple(law_from_dict(d) for d in data["laws"])
        return Segments(laws, tuple(data["starts"]))
    raise ValueError(
        f"cannot rebuild a motion law of type {kind!r}; known: 'constant', 'multisine', "
        "'steps', 'chirp', 'piecewise_linear', 'segments'"
    )


def as_law(law: MotionLaw | Callable[[Any], Any] | float) -> MotionLaw:
    """Accept a law, a callable ``t -> speed`` or a constant speed [rad/s]."""
    if isinstance(law, MotionLaw):
        return law
    if callable(law):
        return CallableLaw(law)
    if isinstance(law, (int, float)):
        return ConstantSpeed(float(law))
    raise ValueError(
        f"motion law {law!r} must be a MotionLaw, a callable t -> speed [rad/s] or a number"
    )


def spectrum(signal: Sequence[float] | np.ndarray, dt: float, *, detrend: bool = True):
    """Single-sided amplitude spectrum of a uniformly sampled signal.

    Returns ``(frequencies [Hz], amplitudes [signal units])``; with ``detrend`` the mean is
    removed first so that the DC bin does not dwarf the plot, as in the paper's Figures 6-7.
    """
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1 or x.size < 2:
        raise ValueError(f"signal must be 1-D with at least 2 samples, got shape {x.shape}")
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f"dt={dt!r} s must be positive")
    if detrend:
        x = x - x.mean()
    amp = np.abs(np.fft.rfft(x)) / x.size
    amp[1:] *= 2.0
    if x.size % 2 == 0:
        amp[-1] /= 2.0
    return np.fft.rfftfreq(x.size, dt), amp


def law_speed_bounds(
    law: MotionLaw, start: float = 0.0, horizon_s: float = 3600.0, frame_rate: float = 60.0
) -> tuple[float, float]:
    """``(min, max)`` crank speed [rad/s] of a law: exact for constant and step laws, a bound
    for multi-sines (tightened by sampling when the bound is loose), sampled otherwise."""
    if isinstance(law, ConstantSpeed):
        return law.value, law.value
    if isinstance(law, Steps):  # the cubic STEP never overshoots its levels
        return min(law.levels), max(law.levels)
    if isinstance(law, MultiSine):
        reach = float(np.sum(np.abs(law.amplitudes)))
        return law.mean - reach, law.mean + reach
    if isinstance(law, Chirp):
        return law.mean - abs(law.amplitude), law.mean + abs(law.amplitude)
    if isinstance(law, PiecewiseLinear):  # linear pieces: the extremes are knots
        return min(law.speeds), max(law.speeds)
    if isinstance(law, Segments):  # each law over its own stretch (the last: the horizon)
        lengths = [*np.diff(law.starts), max(start + horizon_s - law.starts[-1], 1.0)]
        bounds = [law_speed_bounds(sub, 0.0, float(d), frame_rate)
                  for sub, d in zip(law.laws, lengths)]  # fmt: skip
        return min(b[0] for b in bounds), max(b[1] for b in bounds)
    t = start + np.arange(int(math.ceil(horizon_s * frame_rate)) + 1) / frame_rate
    v = np.asarray(law.speed(t), dtype=float)
    return float(v.min()), float(v.max())
