"""pymunk simulation: reactions against the closed form, loop closure, modes, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsensor_env.physics.dynamics import inverse_dynamics
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import REV_PER_S, ConstantSpeed, MultiSine, Steps
from vsensor_env.physics.simulation import (
    FourBarSimulation,
    FrameState,
    SimulationUsageError,
    simulate_law,
    states_to_arrays,
)

MECH = FourBarMechanism()
#: The fidelity targets of issue 2, as % of each component's half peak-to-peak.
RMS_TARGET, MAX_TARGET = 0.1, 1.0
LOOP_TARGET = 1e-5  # m


def _errors(arrays, mechanism=MECH, skip=0):
    """RMS and max |pymunk - closed form| at the simulated crank state, % of half range."""
    crank = arrays["crank"][skip:]
    ref = inverse_dynamics(mechanism, crank[:, 0], crank[:, 1], crank[:, 2]).reactions
    err = arrays["reactions"][skip:] - ref
    half = np.ptp(ref, axis=0) / 2
    return np.sqrt(np.mean(err**2, axis=0)) / half * 100, np.max(np.abs(err), axis=0) / half * 100


def _pd_torque_run(seconds=4.0, w_ref=2 * REV_PER_S, **settings):
    """Torque mode under a PD speed controller with gravity compensation (~2 rev/s)."""
    sim = FourBarSimulation(control="torque", **settings)
    state = sim.reset(0.3, w_ref, 0.0)
    states = [state]
    for k in range(int(seconds * sim.frame_rate)):
        gravity = float(inverse_dynamics(MECH, state.crank_angle, 0.0, 0.0).torque)
        angle_error = 0.3 + w_ref * k / sim.frame_rate - state.crank_angle
        torque = 1.0 * angle_error + 0.1 * (w_ref - state.crank_speed) + gravity
        state = sim.step_torque(torque)
        states.append(state)
    return sim, states_to_arrays(states)


def test_step_law_matches_closed_form_multisine():
    law = MultiSine.random(0)
    out = simulate_law(law, 5.0)
    rms, mx = _errors(out)
    assert np.all(rms < RMS_TARGET) and np.all(mx < MAX_TARGET), (rms, mx)
    assert out["loop_closure_error"].max() < LOOP_TARGET
    # The crank follows the law: reported speed and acceleration are the law's.
    np.testing.assert_allclose(out["crank"][:, 1], law.speed(out["time"]), rtol=1e-12)
    np.testing.assert_allclose(out["crank"][:, 2], law.acceleration(out["time"]), atol=1e-9)
    # ... and the angle is its integral (midpoint rule over substeps).
    t = np.linspace(0.0, 5.0, 200001)
    w = law.speed(t)
    angle = np.concatenate(([0.0], np.cumsum((w[1:] + w[:-1]) / 2 * np.diff(t))))
    np.testing.assert_allclose(out["crank"][::60, 0], angle[::40000], atol=1e-6)


def test_step_law_matches_closed_form_steps_and_other_mechanism():
    mech = FourBarMechanism(
        crank_length=0.07,
        masses=(0.3, 0.9, 0.6),
        com_fractions=(0.3, 0.6, 0.45),
        gravity=(1.0, -9.7),
        branch=-1,
    )
    out = simulate_law(Steps(), 6.0, mechanism=mech, initial_angle=1.0)
    rms, mx = _errors(out, mech)
    assert np.all(rms < RMS_TARGET) and np.all(mx < MAX_TARGET), (rms, mx)
    assert out["loop_closure_error"].max() < LOOP_TARGET


def test_loop_closure_at_the_fastest_law_speed():
    out = simulate_law(ConstantSpeed(3 * REV_PER_S), 2.0)
    assert out["loop_closure_error"].max() < LOOP_TARGET
    # Joints are where the closed form puts them.
    from vsensor_env.physics.dynamics import kinematics

    kin = kinematics(MECH, out["crank"][:, 0])
    assert np.abs(out["p1"] - kin.p1).max() < LOOP_TARGET
    assert np.abs(out["p2"] - kin.p2).max() < LOOP_TARGET


def test_step_speed_matches_closed_form():
    law = MultiSine.random(1)
    sim = FourBarSimulation()
    states = [sim.reset(0.0, law.speed(0.0), law.acceleration(0.0))]
    for k in range(240):
        states.append(sim.step_speed(law.speed((k + 1) / 60)))
    out = states_to_arrays(states)
    rms, mx = _errors(out)
    assert np.all(rms < RMS_TARGET) and np.all(mx < MAX_TARGET), (rms, mx)
    assert out["loop_closure_error"].max() < LOOP_TARGET
    # Reported speed is the command; acceleration the ramp's slope over the frame.
    np.testing.assert_allclose(out["crank"][1:, 1], law.speed(out["time"][1:]), rtol=1e-12)
    np.testing.assert_allclose(out["crank"][1:, 2], np.diff(out["crank"][:, 1]) * 60, rtol=1e-9)


def test_step_speed_handles_abrupt_commands():
    sim = FourBarSimulation()
    sim.reset(0.0, 5.0, 0.0)
    states = [sim.step_speed(s) for s in [5.0, 15.0, 15.0, 2.0, 18.0, 18.0, 18.0] * 10]
    out = states_to_arrays(states)
    rms, mx = _errors(out)
    assert np.all(rms < RMS_TARGET) and np.all(mx < MAX_TARGET), (rms, mx)
    assert out["loop_closure_error"].max() < LOOP_TARGET


def test_torque_mode_matches_closed_form_under_pd_control():
    sim, out = _pd_torque_run()
    speed = out["crank"][:, 1]
    assert 1.2 * REV_PER_S < speed.mean() < 2.8 * REV_PER_S  # the controller holds ~2 rev/s
    rms, mx = _errors(out, skip=1)
    assert np.all(rms < RMS_TARGET) and np.all(mx < MAX_TARGET), (rms, mx)
    assert out["loop_closure_error"].max() < 2 * LOOP_TARGET
    # The reported acceleration is what the applied torque gives by forward dynamics:
    # tau = J(theta) alpha + b(theta, w), with J and b from the closed form.
    th, w, al = out["crank"][1:].T
    bias = inverse_dynamics(MECH, th, w, 0.0).torque
    inertia = (
        inverse_dynamics(MECH, th, 0.0, 1.0).torque - inverse_dynamics(MECH, th, 0.0, 0.0).torque
    )
    forward = (out["motor_torque"][1:] - bias) / inertia
    assert np.ptp(al) > 100.0
    assert np.max(np.abs(forward - al)) < 0.005 * np.ptp(al)


def test_torque_mode_conserves_energy_without_torque_or_gravity():
    from vsensor_env.physics.dynamics import kinematics, mechanical_energy

    mech = FourBarMechanism(gravity=(0.0, 0.0))
    sim = FourBarSimulation(mech, control="torque")
    states = [sim.reset(0.0, 10.0, 0.0)] + [sim.step_torque(0.0) for _ in range(600)]
    out = states_to_arrays(states)
    c = out["crank"]
    energy = mechanical_energy(mech, kinematics(mech, c[:, 0], c[:, 1], c[:, 2]))
    assert np.ptp(c[:, 1]) > 1.0  # the speed does vary with the configuration
    # Symplectic Euler: a bounded O(h^2) oscillation (about 1e-3 at 20 substeps), no drift.
    assert np.ptp(energy) < 2e-3 * energy.mean()
    assert abs(energy[-120:].mean() - energy[:120].mean()) < 5e-4 * energy.mean()


def test_reset_state_is_the_closed_form():
    sim = FourBarSimulation()
    state = sim.reset(0.7, 9.0, 30.0)
    assert isinstance(state, FrameState) and sim.state is state
    assert (state.time, sim.time, sim.frame) == (0.0, 0.0, 0)
    assert (state.crank_angle, state.crank_speed, state.crank_acceleration) == (0.7, 9.0, 30.0)
    ref = inverse_dynamics(MECH, 0.7, 9.0, 30.0)
    np.testing.assert_allclose(state.reactions, ref.reactions, rtol=1e-9)
    assert state.motor_torque == pytest.approx(float(ref.torque), rel=1e-9)
    assert state.loop_closure_error < 1e-12
    sim.step_speed(9.5)
    assert sim.frame == 1 and sim.time == pytest.approx(1 / 60) and sim.state.time == sim.time


def test_identical_runs_are_bit_identical_and_reset_rebuilds_physics():
    law = MultiSine.random(7)

    def run(sim):
        states = [sim.reset(0.2, law.speed(0.0), law.acceleration(0.0))]
        states += [sim.step_law(law) for _ in range(90)]
        states += [sim.step_speed(12.0) for _ in range(30)]
        return states_to_arrays(states)

    sim = FourBarSimulation()
    first = run(sim)
    space = sim.space
    again = run(sim)  # same object, reset again
    assert sim.space is not space
    fresh = run(FourBarSimulation())
    for key in first:
        assert np.array_equal(first[key], again[key]), key
        assert np.array_equal(first[key], fresh[key]), key
    sim_t = FourBarSimulation(control="torque")
    a = [sim_t.reset(0.0, 5.0)] + [sim_t.step_torque(0.3) for _ in range(60)]
    b = [sim_t.reset(0.0, 5.0)] + [sim_t.step_torque(0.3) for _ in range(60)]
    assert a == b


def test_law_block_cache_follows_law_changes_and_speed_commands():
    law_a, law_b = MultiSine.random(1), MultiSine.random(2)
    sim = FourBarSimulation()
    sim.reset(0.0, law_a.speed(0.0), law_a.acceleration(0.0))
    for _ in range(10):
        sim.step_law(law_a)
    state = sim.step_law(law_b)
    assert state.crank_speed == pytest.approx(law_b.speed(11 / 60))
    before = sim.state.crank_angle
    sim.step_speed(20.0)
    state = sim.step_law(law_b)  # must continue from the commanded angle, not the cached one
    assert state.crank_angle > before + 20.0 / 60 * 0.9
    assert state.loop_closure_error < LOOP_TARGET


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"substeps": 0}, "substeps"),
        ({"substeps": 2.5}, "substeps"),
        ({"substeps": True}, "substeps"),
        ({"iterations": 0}, "iterations"),
        ({"error_bias": -0.1}, "error_bias"),
        ({"error_bias": 1.5}, "error_bias"),
        ({"error_bias": math.nan}, "error_bias"),
        ({"frame_rate": 0.0}, "frame_rate"),
        ({"frame_rate": math.inf}, "frame_rate"),
        ({"control": "position"}, "control"),
        ({"mechanism": "default"}, "mechanism"),
    ],
)
def test_bad_settings_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FourBarSimulation(**kwargs)


def test_bad_commands_raise_value_error():
    sim = FourBarSimulation()
    with pytest.raises(ValueError, match="reset"):
        sim.step_speed(1.0)
    with pytest.raises(ValueError, match="reset"):
        sim.state  # noqa: B018
    with pytest.raises(RuntimeError, match="reset"):  # also a RuntimeError, for callers
        sim.step_law(ConstantSpeed(1.0))
    for bad in (math.nan, math.inf, "fast", None):
        with pytest.raises(ValueError, match="crank_angle"):
            sim.reset(bad)
    sim.reset()
    with pytest.raises(ValueError, match="target_speed"):
        sim.step_speed(math.nan)
    with pytest.raises(ValueError, match="non-finite"):
        sim.step_law(_nan_law())
    with pytest.raises(SimulationUsageError, match="step_speed"):
        sim.step_torque(1.0)
    torque_sim = FourBarSimulation(control="torque")
    torque_sim.reset()
    with pytest.raises(ValueError, match="torque"):
        torque_sim.step_torque(math.nan)
    with pytest.raises(ValueError, match="step_torque"):
        torque_sim.step_speed(1.0)
    with pytest.raises(ValueError, match="duration"):
        simulate_law(ConstantSpeed(1.0), 0.0)
    # A failed command leaves the simulation usable.
    assert sim.step_speed(2.0).time == pytest.approx(1 / 60)


def _nan_law():
    from vsensor_env.physics.motion import CallableLaw

    return CallableLaw(lambda t: np.where(np.asarray(t) > 0.5, np.nan, 1.0), lambda t: 0.0 * t)


def test_speed_limit_is_the_substep_rotation_limit():
    from vsensor_env.physics.simulation import MAX_SUBSTEP_ROTATION

    sim = FourBarSimulation(frame_rate=60.0, substeps=20)
    # The default linkage's coupler and rocker turn slower than its crank: the crank limits.
    assert sim.speed_limit == pytest.approx(MAX_SUBSTEP_ROTATION * 60 * 20)
    slow = FourBarSimulation(frame_rate=1e-3)
    with pytest.raises(ValueError, match=r"crank_speed=25.13 rad/s.*frame_rate >= 12.57 Hz"):
        slow.reset(0.0, 8 * math.pi)
    # What the message suggests works.
    FourBarSimulation(frame_rate=1e-3, substeps=251328).reset(0.0, 8 * math.pi)


def test_a_torque_that_blows_up_within_a_frame_is_refused():
    sim = FourBarSimulation(control="torque")
    sim.check_torque(3.0)
    with pytest.raises(ValueError, match=r"max_torque=1e\+09 N m .* max_torque <= 15.4 N m"):
        sim.check_torque(1e9)
    # At the suggested bound a full-torque frame from rest stays within the speed limit.
    sim.reset(0.3, 0.0)
    states = [sim.step_torque(15.4) for _ in range(1)]
    assert abs(states[-1].crank_speed) < sim.speed_limit


def test_physics_health_flags_a_linkage_that_comes_apart():
    from vsensor_env.physics.simulation import PhysicsHealth, PhysicsWarning

    # Full torque for 0.3 s spins the crank past the substep limit: the loop opens.
    sim = FourBarSimulation(control="torque")
    sim.reset(0.3, 0.0)
    errors = np.array([sim.step_torque(6.0).loop_closure_error for _ in range(18)])
    health = PhysicsHealth(MECH)
    assert health.limit_m == pytest.approx(0.01 * MECH.crank_length)
    assert health.check(float(errors[0])) is True  # healthy at first
    with pytest.warns(PhysicsWarning, match="came apart at t = 0.2") as record:
        ok = health.check(errors, np.arange(1, 19) / 60.0)
        health.check(errors)  # warned once only
    assert len(record) == 1
    assert not ok.all() and ok[0] and errors[~ok].min() > health.limit_m
    assert health.check(math.nan) is False


@pytest.mark.parametrize("control", ["speed", "torque"])
def test_a_copied_simulation_continues_exactly_like_the_original(control):
    import copy
    import pickle

    sim = FourBarSimulation(control=control)
    sim.reset(0.3, 12.0, 0.0)
    rng = np.random.default_rng(1)
    noise = rng.standard_normal(120)
    commands = 12.0 + 3.0 * noise if control == "speed" else noise
    step = sim.step_speed if control == "speed" else sim.step_torque
    for c in commands[:40]:
        step(c)
    for start, duplicate in ((40, lambda s: pickle.loads(pickle.dumps(s))), (80, copy.deepcopy)):
        clone = duplicate(sim)
        twin_step = clone.step_speed if control == "speed" else clone.step_torque
        a = [step(c) for c in commands[start : start + 40]]
        b = [twin_step(c) for c in commands[start : start + 40]]
        assert a == b  # every field, bit for bit
