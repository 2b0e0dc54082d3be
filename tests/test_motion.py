"""Crank-speed laws and the amplitude spectrum."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsensor_env.physics.motion import (
    REV_PER_S,
    CallableLaw,
    Chirp,
    ConstantSpeed,
    MultiSine,
    PiecewiseLinear,
    Segments,
    Steps,
    as_law,
    law_from_dict,
    law_speed_bounds,
    random_mix,
    spectrum,
)

LAWS = {
    "constant": ConstantSpeed(7.0),
    "multisine": MultiSine.random(5),
    "steps": Steps(),
    "callable": CallableLaw(lambda t: 10 + np.sin(3 * t), lambda t: 3 * np.cos(3 * t)),
    "callable_fd": CallableLaw(lambda t: 10 + np.sin(3 * t)),
    "chirp": Chirp(12.0, 4.0, 0.1, 1.0, duration=10.0, start=1.0, phase=0.3),
    "chirp_exp": Chirp(12.0, 4.0, 0.1, 1.0, duration=10.0, sweep="exponential"),
}


@pytest.mark.parametrize("seed", range(8))
def test_random_multisine_stays_within_bounds(seed):
    law = MultiSine.random(seed, min_speed=1.0, max_speed=15.0)
    t = np.arange(0, 600, 0.01)
    w = law.speed(t)
    assert w.min() >= 1.0 - 1e-9 and w.max() <= 15.0 + 1e-9
    assert np.ptp(w) > 2.0  # it does move
    assert all(0.005 <= f <= 0.5 for f in law.frequencies)
    assert law == MultiSine.random(seed, min_speed=1.0, max_speed=15.0)
    assert law != MultiSine.random(seed + 100, min_speed=1.0, max_speed=15.0)


@pytest.mark.parametrize("name", sorted(LAWS))
def test_acceleration_matches_finite_difference(name):
    law = LAWS[name]
    t = np.linspace(0.0, 14.0, 1401)
    d = 1e-6
    fd = (law.speed(t + d) - law.speed(t - d)) / (2 * d)
    np.testing.assert_allclose(law.acceleration(t), fd, rtol=1e-5, atol=1e-4)
    # Scalars give floats, arrays keep their shape.
    assert isinstance(law.speed(0.3), float) and isinstance(law.acceleration(0.3), float)
    assert law.speed(t.reshape(1401, 1)).shape == (1401, 1)


def test_steps_is_the_recurdyn_cubic():
    law = Steps(levels=(2.0, 8.0, 5.0), hold=1.0, transition=0.5)
    assert law.duration == pytest.approx(2 * 1.5 + 1.0)
    # Holds are flat.
    np.testing.assert_allclose(law.speed(np.linspace(0, 1.0, 11)), 2.0)
    np.testing.assert_allclose(law.speed(np.linspace(1.5, 2.5, 11)), 8.0)
    np.testing.assert_allclose(law.speed(np.linspace(3.0, 9.0, 11)), 5.0)
    # First transition, t in [1.0, 1.5]: h0 + (h1 - h0) d^2 (3 - 2 d).
    d = np.linspace(0, 1, 21)
    np.testing.assert_allclose(law.speed(1.0 + 0.5 * d), 2.0 + 6.0 * d**2 * (3 - 2 * d), rtol=1e-12)
    np.testing.assert_allclose(
        law.acceleration(1.0 + 0.5 * d), 6.0 * 6 * d * (1 - d) / 0.5, rtol=1e-12, atol=1e-12
    )
    assert law.speed(1.25) == pytest.approx(5.0)  # midpoint is the average level
    assert law.acceleration(0.5) == 0.0 and law.acceleration(2.0) == 0.0


def test_spectrum_finds_a_known_sine():
    dt = 1 / 60
    t = np.arange(600) * dt  # 10 s: 2 Hz falls exactly on a bin
    freqs, amps = spectrum(3.0 + 0.7 * np.sin(2 * np.pi * 2.0 * t + 0.4), dt)
    k = int(np.argmax(amps))
    assert freqs[k] == pytest.approx(2.0)
    assert amps[k] == pytest.approx(0.7, rel=1e-9)
    assert amps[0] == pytest.approx(0.0, abs=1e-12)  # detrended
    _, raw = spectrum(3.0 + 0.7 * np.sin(2 * np.pi * 2.0 * t), dt, detrend=False)
    assert raw[0] == pytest.approx(3.0)


def test_chirp_frequency_sweeps_and_integrates_to_the_phase():
    law = Chirp(10.0, 3.0, 0.2, 1.2, duration=5.0, start=2.0)
    assert law.frequency(0.0) == 0.2 and law.frequency(7.0) == 1.2 and law.frequency(9.0) == 1.2
    assert law.frequency(4.5) == pytest.approx(0.7)
    # Upward crossings of the mean count the cycles. The phase is the frequency's integral from
    # the start: -0.2 * 2 = -0.4 cycles at t = 0, then (0.2 + 1.2) / 2 * 5 + 1.2 * 3 = 7.1
    # cycles at t = 10 s; upward crossings at 0, 1, ..., 7 cycles.
    t = np.linspace(0.0, 10.0, 200001)
    x = law.speed(t) - 10.0
    rising = np.count_nonzero((x[:-1] < 0) & (x[1:] >= 0))
    assert rising == 8
    exp = Chirp(10.0, 3.0, 0.1, 1.0, duration=10.0, sweep="exponential")
    assert exp.frequency(5.0) == pytest.approx(math.sqrt(0.1 * 1.0))
    lo, hi = law_speed_bounds(law, 0.0, 10.0)
    assert (lo, hi) == (7.0, 13.0) and law.speed(t).min() >= lo and law.speed(t).max() <= hi
    # The acceleration peaks at 2 pi A f1 once the sweep is done.
    assert np.abs(law.acceleration(t)).max() == pytest.approx(2 * np.pi * 3.0 * 1.2, rel=1e-3)


def test_piecewise_linear_interpolates_and_holds():
    law = PiecewiseLinear((1.0, 2.0, 4.0), (5.0, 7.0, 3.0))
    assert law.speed(0.0) == 5.0 and law.speed(1.5) == pytest.approx(6.0)
    assert law.speed(3.0) == pytest.approx(5.0) and law.speed(9.0) == 3.0
    np.testing.assert_allclose(law.acceleration(np.array([0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0])),
                               [0.0, 2.0, 2.0, -2.0, -2.0, 0.0, 0.0])  # fmt: skip
    assert law_speed_bounds(law) == (3.0, 7.0)
    assert PiecewiseLinear((0.0,), (4.0,)).acceleration(1.0) == 0.0


@pytest.mark.parametrize("seed", range(6))
def test_random_piecewise_linear_respects_its_bounds(seed):
    kwargs = dict(duration=30.0, min_speed=2.0, max_speed=15.0, max_acceleration=12.0)
    law = PiecewiseLinear.random(seed, **kwargs)
    assert law == PiecewiseLinear.random(seed, **kwargs)
    assert law != PiecewiseLinear.random(seed + 1, **kwargs)
    assert law.times[0] == 0.0 and law.times[-1] >= 30.0
    seg = np.diff(law.times)
    assert seg.min() >= 0.5 and seg.max() <= 2.5
    assert min(law.speeds) >= 2.0 and max(law.speeds) <= 15.0
    slopes = np.abs(np.diff(law.speeds) / seg)
    assert slopes.max() <= 12.0 + 1e-9 and np.ptp(law.speeds) > 3.0
    assert np.any(slopes == 0.0) or seed % 2  # holds happen (probability 0.3 per segment)


@pytest.mark.parametrize("name", ["constant", "multisine", "steps", "chirp", "chirp_exp"])
def test_to_dict_round_trips(name):
    law = LAWS[name]
    assert law_from_dict(law.to_dict()) == law


def test_as_law_accepts_laws_callables_and_numbers():
    assert as_law(LAWS["steps"]) is LAWS["steps"]
    assert as_law(3).speed(1.0) == 3.0
    assert as_law(lambda t: 2 * t).speed(2.0) == pytest.approx(4.0)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: ConstantSpeed(math.nan), "value"),
        (lambda: MultiSine(math.inf, (1.0,), (0.1,), (0.0,)), "mean"),
        (lambda: MultiSine(1.0, (1.0, 2.0), (0.1,), (0.0,)), "same length"),
        (lambda: MultiSine(1.0, (1.0,), (-0.1,), (0.0,)), "frequencies"),
        (lambda: MultiSine(1.0, (math.nan,), (0.1,), (0.0,)), "amplitudes"),
        (lambda: MultiSine.random(0, min_speed=5.0, max_speed=2.0), "min_speed"),
        (lambda: MultiSine.random(0, min_speed=0.0), "min_speed"),
        (lambda: MultiSine.random(0, min_frequency=0.0), "min_frequency"),
        (lambda: MultiSine.random(0, n_components=0), "n_components"),
        (lambda: Steps(levels=()), "levels"),
        (lambda: Steps(levels=(1.0, math.nan)), "levels"),
        (lambda: Steps(hold=0.0), "hold"),
        (lambda: Steps(transition=-1.0), "transition"),
        (lambda: CallableLaw(3.0), "callable"),
        (lambda: CallableLaw(np.sin, derivative=2.0), "derivative"),
        (lambda: CallableLaw(lambda t: np.nan * t).speed(1.0), "non-finite"),
        (lambda: law_from_dict({"type": "sawtooth"}), "sawtooth"),
        (lambda: Chirp(1.0, 1.0, 0.1, 1.0, duration=0.0), "duration"),
        (lambda: Chirp(1.0, 1.0, -0.1, 1.0, duration=1.0), "non-negative"),
        (lambda: Chirp(1.0, 1.0, 0.0, 1.0, duration=1.0, sweep="exponential"), "positive"),
        (lambda: Chirp(1.0, 1.0, 0.1, 1.0, duration=1.0, sweep="log"), "sweep"),
        (lambda: PiecewiseLinear((0.0, 0.0), (1.0, 2.0)), "increasing"),
        (lambda: PiecewiseLinear((0.0, 1.0), (1.0,)), "same length"),
        (lambda: PiecewiseLinear.random(0, min_segment=0.0), "min_segment"),
        (lambda: PiecewiseLinear.random(0, start_speed=100.0), "start_speed"),
        (lambda: as_law("fast"), "motion law"),
        (lambda: spectrum([1.0], 0.1), "at least 2"),
        (lambda: spectrum(np.zeros((3, 3)), 0.1), "1-D"),
        (lambda: spectrum([1.0, 2.0], 0.0), "dt"),
    ],
)
def test_bad_parameters_raise_value_error(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_default_steps_levels_are_in_revolutions_per_second():
    assert Steps().levels[1] == pytest.approx(2.5 * REV_PER_S)


def test_segments_run_each_law_at_its_own_time_and_round_trip():
    a, b = ConstantSpeed(5.0), PiecewiseLinear((0.0, 2.0), (5.0, 9.0))
    law = Segments((a, b), (0.0, 3.0))
    assert law.speed(1.0) == 5.0 and law.speed(4.0) == pytest.approx(7.0)
    assert law.acceleration(4.0) == pytest.approx(2.0) and law.acceleration(2.9) == 0.0
    t = np.array([-1.0, 1.0, 3.0, 4.0, 10.0])
    np.testing.assert_allclose(law.speed(t), [5.0, 5.0, 5.0, 7.0, 9.0])
    assert law_from_dict(law.to_dict()) == law
    assert law_speed_bounds(law, 0.0, 10.0) == (5.0, 9.0)
    with pytest.raises(ValueError, match="begin at 0"):
        Segments((a, b), (1.0, 3.0))
    with pytest.raises(ValueError, match="same length"):
        Segments((a,), (0.0, 3.0))


@pytest.mark.parametrize("seed", range(4))
def test_random_mix_joins_up_and_covers_the_benchmark_accelerations(seed):
    law = random_mix(seed, duration=600.0, max_acceleration=90.0)
    assert law == random_mix(seed, duration=600.0, max_acceleration=90.0)
    assert law_from_dict(law.to_dict()) == law
    assert {type(x).__name__ for x in law.laws} == {"MultiSine", "Steps", "Chirp",
                                                   "PiecewiseLinear", "ConstantSpeed"}  # fmt: skip
    assert law.starts[-1] < 600.0 <= law.starts[-1] + 16.0
    t = np.arange(0.0, 600.0, 1.0 / 240.0)
    w, acc = law.speed(t), law.acceleration(t)
    lo, hi = law_speed_bounds(law, 0.0, 600.0)
    assert 0.4 * REV_PER_S - 1e-9 <= lo <= w.min() and w.max() <= hi <= 3.2 * REV_PER_S + 1e-9
    # Joined in speed: no jump larger than the steepest ramp allows between samples.
    assert np.abs(np.diff(w)).max() <= 90.0 / 240.0 + 1e-9
    peak = np.abs(acc).max()
    assert 60.0 < peak <= 90.0 * (1 + 1e-9)  # the fast steps reach 62.6 rad/s^2
    assert 0.25 < np.mean(np.abs(acc) < 0.5) < 0.75  # holds and motion both


def test_random_mix_checks_its_arguments():
    with pytest.raises(ValueError, match="subset"):
        random_mix(0, duration=10.0, families=("sawtooth",))
    with pytest.raises(ValueError, match="weights"):
        random_mix(0, duration=10.0, weights=(1.0, 2.0))
    with pytest.raises(ValueError, match="weights"):
        random_mix(0, duration=10.0, families=("steps", "hold"), weights=(1.0, -1.0))
    law = random_mix(0, duration=60.0, families=("steps",))
    assert all(isinstance(x, Steps) for x in law.laws)
