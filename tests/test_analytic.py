"""Analytic batch backend: against pymunk, against the closed form, batch = single runs, errors."""

from __future__ import annotations

import numpy as np
import pytest
from linkages import OTHER_MECHANISM as OTHER

from vsensor_env.benchmarks.analytic import reaction_errors, run_pd, run_speed_commands
from vsensor_env.physics.analytic import (
    TABLE_SIZE,
    AnalyticBatch,
    AnalyticSimulation,
    BatchState,
    _crank_table,
    table_acceleration,
)
from vsensor_env.physics.dynamics import (
    _ideal_arms,
    _loop,
    crank_equation,
    forward_dynamics,
    inverse_dynamics,
    kinematics,
    lever_arms_from_kinematics,
    mechanical_energy,
)
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import MultiSine, Steps
from vsensor_env.physics.simulation import (
    FourBarSimulation,
    FrameState,
    SimulationUsageError,
    states_to_arrays,
)

MECH = FourBarMechanism()


def _pct(value, ref):
    """RMS and max |value - ref| per component, % of ref's half peak-to-peak."""
    fig = reaction_errors(value, ref)
    return np.array(fig["rms_pct"]), np.array(fig["max_pct"])


# ---------------------------------------------------------------------- against pymunk
@pytest.mark.parametrize(
    "law, seconds",
    [(MultiSine.random(1), 10.0), (Steps(), Steps().duration)],
    ids=["multisine", "steps"],
)
def test_speed_control_matches_pymunk(law, seconds):
    frames = int(round(seconds * 60))
    ref = run_speed_commands(FourBarSimulation(), law, frames)
    out = run_speed_commands(AnalyticSimulation(), law, frames)
    # Same crank: pymunk's kinematic crank follows the ramp exactly too.
    np.testing.assert_allclose(out["crank"], ref["crank"], rtol=1e-12, atol=1e-12)
    rms, mx = _pct(ref["reactions"], out["reactions"])
    assert np.all(rms < 0.01) and np.all(mx < 0.1), (rms, mx)
    assert np.abs(out["p1"] - ref["p1"]).max() < 1e-5  # m
    assert np.abs(out["p2"] - ref["p2"]).max() < 1e-5
    assert np.all(out["loop_closure_error"] == 0.0)


def test_torque_control_is_pymunks_limit_under_pd_control():
    """pymunk's torque mode converges to the analytic trajectory at first order in its substep.

    Both run the same closed loop (the controller sees each backend's own state, so neither
    diverges). pymunk's symplectic Euler with 20 substeps is about 1 % RMS off the converged
    reactions along the trajectory (0.08 % is only its self-consistency at its own state); at
    320 substeps it is within 0.1 %, halving the step halves the error, and the Richardson
    extrapolation of the two finest runs lands on the analytic reactions.
    """
    out = run_pd(AnalyticSimulation(control="torque"), 4.0)["reactions"][1:]
    fine = {}
    for n in (160, 320):
        fine[n] = run_pd(FourBarSimulation(control="torque", substeps=n), 4.0)["reactions"][1:]
    rms320, _ = _pct(fine[320], out)
    rms160, _ = _pct(fine[160], out)
    assert np.all(rms320 < 0.1), rms320
    np.testing.assert_allclose(rms160 / rms320, 2.0, rtol=0.1)  # first order
    rms_ext, max_ext = _pct(2 * fine[320] - fine[160], out)
    assert np.all(rms_ext < 0.01) and np.all(max_ext < 0.05), (rms_ext, max_ext)


def test_step_law_matches_pymunk():
    law = MultiSine.random(0)
    ref = FourBarSimulation()
    sim = AnalyticSimulation()
    a = [ref.reset(0.2, law.speed(0.0), law.acceleration(0.0))]
    b = [sim.reset(0.2, law.speed(0.0), law.acceleration(0.0))]
    for _ in range(300):
        a.append(ref.step_law(law))
        b.append(sim.step_law(law))
    a, b = states_to_arrays(a), states_to_arrays(b)
    np.testing.assert_allclose(b["crank"], a["crank"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b["time"], a["time"], rtol=0, atol=0)
    rms, _ = _pct(a["reactions"], b["reactions"])
    assert np.all(rms < 0.01), rms


# ---------------------------------------------------------------------- the model itself
def test_speed_ramp_is_integrated_exactly():
    batch = AnalyticBatch(OTHER, num_envs=3)
    theta0, w0 = np.array([0.0, 1.0, -2.0]), np.array([3.0, 10.0, -5.0])
    batch.reset(theta0, w0)
    alpha = np.array([6.0, -12.0, 30.0])  # constant acceleration = a ramp of per-frame targets
    for k in range(1, 31):
        state = batch.step_speed(w0 + alpha * k / 60)
    t = 0.5
    np.testing.assert_allclose(state.time, t, rtol=1e-15)
    np.testing.assert_allclose(state.crank_angle, theta0 + w0 * t + 0.5 * alpha * t * t, rtol=1e-13)
    np.testing.assert_allclose(state.crank_acceleration, alpha, rtol=1e-12)
    ref = inverse_dynamics(OTHER, state.crank_angle, state.crank_speed, alpha)
    np.testing.assert_allclose(state.reactions, ref.reactions, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(state.p2, kinematics(OTHER, state.crank_angle).p2, atol=1e-15)


def test_crank_equation_is_the_lagrangian_one():
    """M, C, G from the inverse dynamics obey Lagrange's 1-DOF identities C = M'/2, G = V'."""
    th = np.linspace(-3.0, 9.0, 57)
    for mech in (MECH, OTHER):
        inertia, gravity = crank_equation(mech, th, 0.0)
        coriolis = crank_equation(mech, th, 1.0)[1] - gravity
        ref = inverse_dynamics(mech, th, 0.0, 1.0).torque - inverse_dynamics(mech, th).torque
        np.testing.assert_allclose(inertia, ref, rtol=1e-12)
        d = 1e-6
        dm = (crank_equation(mech, th + d)[0] - crank_equation(mech, th - d)[0]) / (2 * d)
        np.testing.assert_allclose(coriolis, dm / 2, rtol=1e-6, atol=1e-9)
        # Potential energy is the mechanical energy at rest.
        pot = [mechanical_energy(mech, kinematics(mech, th + s * d)) for s in (1, -1)]
        np.testing.assert_allclose(gravity, (pot[0] - pot[1]) / (2 * d), rtol=1e-6, atol=1e-9)
        # Kinetic energy is M w^2 / 2.
        w = 7.0
        kin = mechanical_energy(mech, kinematics(mech, th, w)) - mechanical_energy(
            mech, kinematics(mech, th)
        )
        np.testing.assert_allclose(kin, 0.5 * inertia * w * w, rtol=1e-12)


def test_forward_dynamics_inverts_inverse_dynamics():
    rng = np.random.default_rng(2)
    th, w, tau = rng.uniform(-9, 9, 200), rng.uniform(-30, 30, 200), rng.uniform(-3, 3, 200)
    alpha, forces = forward_dynamics(OTHER, th, w, tau)
    ref = inverse_dynamics(OTHER, th, w, alpha)
    np.testing.assert_allclose(ref.torque, tau, rtol=1e-10, atol=1e-10)
    scale = np.abs(ref.reactions).max()
    np.testing.assert_allclose(forces.reactions, ref.reactions, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(forces.joint_p1, ref.joint_p1, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(forces.joint_p2, ref.joint_p2, rtol=0, atol=1e-11 * scale)
    np.testing.assert_array_equal(forces.p2, ref.p2)
    # The lean pass's lever arms (from the link directions) are joint minus centre of mass.
    kin = kinematics(OTHER, th)
    lean = _ideal_arms(OTHER, _loop(OTHER, th, w, alpha))
    for name, (x, y) in lever_arms_from_kinematics(kin, OTHER).items():
        np.testing.assert_allclose(lean[name][0], x, rtol=0, atol=1e-15, err_msg=name)
        np.testing.assert_allclose(lean[name][1], y, rtol=0, atol=1e-15, err_msg=name)


def test_table_matches_the_closed_form():
    rng = np.random.default_rng(4)
    th, w, tau = rng.uniform(-60, 60, 2000), rng.uniform(-40, 40, 2000), rng.uniform(-3, 3, 2000)
    batch = AnalyticBatch(OTHER, num_envs=th.size, control="torque")
    inertia, bias = crank_equation(OTHER, th, w)
    exact = (tau - bias) / inertia
    approx = table_acceleration(batch._table, th, w, tau)
    assert np.max(np.abs(approx - exact)) < 2e-6 * np.max(np.abs(exact))
    assert _crank_table(OTHER, TABLE_SIZE) is _crank_table(OTHER, TABLE_SIZE)  # one per mechanism


def test_torque_state_satisfies_the_closed_form():
    batch = AnalyticBatch(OTHER, num_envs=4, control="torque")
    batch.reset(np.array([0.0, 1.0, 2.0, 3.0]), np.array([5.0, -8.0, 12.0, 0.0]))
    tau = np.array([0.2, -0.5, 1.0, 0.0])
    for _ in range(20):
        state = batch.step_torque(tau)
    np.testing.assert_array_equal(state.motor_torque, tau)
    ref = inverse_dynamics(OTHER, state.crank_angle, state.crank_speed, state.crank_acceleration)
    np.testing.assert_allclose(ref.torque, tau, rtol=0, atol=1e-10)
    np.testing.assert_allclose(state.reactions, ref.reactions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(state.time, 20 / 60, rtol=1e-15)


def test_rk4_converges_at_fourth_order():
    def run(substeps):
        return run_pd(AnalyticSimulation(control="torque", substeps=substeps), 2.0)

    ref = run(32)["reactions"]
    err = [np.max(_pct(run(n)["reactions"], ref)[0]) for n in (2, 4)]
    assert err[1] < 0.01  # % RMS at the default 4 steps, 2 rev/s
    assert 10 < err[0] / err[1] < 25, err  # 2^4 = 16


def test_energy_is_conserved_to_the_schemes_order():
    """Zero torque, no gravity: the kinetic energy M w^2 / 2 is constant; RK4 drifts as h^4."""
    mech = FourBarMechanism(gravity=(0.0, 0.0))

    def drift(substeps):
        batch = AnalyticBatch(mech, num_envs=3, control="torque", substeps=substeps)
        state = batch.reset(np.array([0.0, 1.0, 2.0]), np.array([8.0, 12.0, -15.0]))
        e0 = mechanical_energy(mech, kinematics(mech, state.crank_angle, state.crank_speed))
        worst = 0.0
        for _ in range(60):
            state = batch.step_torque(0.0)
            e = mechanical_energy(mech, kinematics(mech, state.crank_angle, state.crank_speed))
            worst = max(worst, float(np.max(np.abs(e / e0 - 1))))
        return worst

    coarse, fine = drift(2), drift(4)
    assert fine < 1e-3, fine
    assert coarse / fine > 12, (coarse, fine)  # at least ~h^4 (the error is ~h^4 to h^5 here)


# ---------------------------------------------------------------------- batch == single runs
@pytest.mark.parametrize("control", ["speed", "torque"])
def test_batch_equals_single_runs_exactly(control):
    n, frames = 19, 30  # two full 8-wide SIMD vectors and a tail: no lane-dependent rounding
    rng = np.random.default_rng(7)
    angles, speeds = rng.uniform(-3, 3, n), rng.uniform(2, 20, n)
    if control == "speed":
        commands = rng.uniform(0, 25, (frames, n))
    else:
        commands = rng.uniform(-1, 1, (frames, n))
    batch = AnalyticBatch(OTHER, num_envs=n, control=control)
    batch.reset(angles, speeds, 0.0)
    step = batch.step_speed if control == "speed" else batch.step_torque
    states = [step(c) for c in commands]
    for i in range(n):
        sim = AnalyticSimulation(OTHER, control=control, substeps=batch.substeps)
        sim.reset(angles[i], speeds[i], 0.0)
        single = sim.step_speed if control == "speed" else sim.step_torque
        for k in range(frames):
            assert single(commands[k, i]) == states[k].frame_state(i)
        assert sim.frame == frames and sim.time == states[-1].time[i]


def test_masked_reset_leaves_the_others_alone():
    batch = AnalyticBatch(MECH, num_envs=4, control="torque")
    batch.reset(np.zeros(4), np.full(4, 10.0))
    for _ in range(5):
        before = batch.step_torque(np.array([0.1, 0.2, 0.3, 0.4]))
    mask = np.array([False, True, False, True])
    after = batch.reset(np.full(4, 2.0), np.full(4, -3.0), 0.0, mask=mask)
    np.testing.assert_array_equal(batch.frame, [5, 0, 5, 0])
    fresh = AnalyticBatch(MECH, num_envs=4, control="torque").reset(2.0, -3.0, 0.0)
    for name in BatchState.__dataclass_fields__:
        new, old, ref = getattr(after, name), getattr(before, name), getattr(fresh, name)
        np.testing.assert_array_equal(new[~mask], old[~mask], err_msg=name)
        np.testing.assert_array_equal(new[mask], ref[mask], err_msg=name)


# ---------------------------------------------------------------------- interface and errors
def test_adapter_has_the_simulation_interface():
    for control in ("speed", "torque"):
        sim = AnalyticSimulation(OTHER, frame_rate=50.0, control=control)
        state = sim.reset(0.5, 6.0, 1.0)
        assert isinstance(state, FrameState) and sim.state is state
        assert sim.frame == 0 and sim.time == 0.0 and sim.frame_dt == 1 / 50
        # The same initial state as pymunk's: both take it from the closed form.
        ref = FourBarSimulation(OTHER, frame_rate=50.0, control=control).reset(0.5, 6.0, 1.0)
        for name in ("crank_angle", "crank_speed", "crank_acceleration", "motor_torque"):
            assert getattr(state, name) == pytest.approx(getattr(ref, name), rel=1e-12)
        for name in ("reactions", "joint_p1", "joint_p2", "p1", "p2"):
            np.testing.assert_allclose(getattr(state, name), getattr(ref, name), atol=1e-9)
        state = sim.step_speed(8.0) if control == "speed" else sim.step_torque(0.3)
        assert sim.frame == 1 and state.time == sim.time == 1 / 50
        assert state.loop_closure_error == 0.0 and len(state.reactions) == 4


def test_usage_errors():
    sim = AnalyticSimulation()
    with pytest.raises(SimulationUsageError, match="reset"):
        sim.step_speed(1.0)
    with pytest.raises(SimulationUsageError, match="reset"):
        _ = sim.state
    sim.reset()
    with pytest.raises(SimulationUsageError, match="control='speed'"):
        sim.step_torque(1.0)
    with pytest.raises(ValueError, match="target_speed"):
        sim.step_speed(float("nan"))
    with pytest.raises(ValueError, match="crank_angle"):
        sim.reset(float("inf"))
    with pytest.raises(ValueError, match="control"):
        AnalyticSimulation(control="position")
    with pytest.raises(ValueError, match="frame_rate"):
        AnalyticSimulation(frame_rate=0.0)
    with pytest.raises(ValueError, match="substeps"):
        AnalyticSimulation(substeps=0)
    torque = AnalyticSimulation(control="torque")
    torque.reset()
    with pytest.raises(SimulationUsageError, match="step_torque"):
        torque.step_speed(1.0)
    with pytest.raises(ValueError, match="torque"):
        torque.step_torque(float("nan"))


def test_batch_input_errors():
    with pytest.raises(ValueError, match="num_envs"):
        AnalyticBatch(num_envs=0)
    with pytest.raises(ValueError, match="mechanism"):
        AnalyticBatch("four-bar", num_envs=2)
    batch = AnalyticBatch(num_envs=3, control="torque")
    with pytest.raises(SimulationUsageError, match="reset"):
        batch.step_torque(np.zeros(3))
    with pytest.raises(SimulationUsageError, match="without a mask"):
        batch.reset(0.0, mask=np.ones(3, bool))
    batch.reset(np.zeros(3), 1.0)
    with pytest.raises(ValueError, match=r"torque has shape \(2,\); expected \(3,\)"):
        batch.step_torque(np.zeros(2))
    with pytest.raises(ValueError, match=r"torque must be finite; got \[nan\] at indices \[1\]"):
        batch.step_torque(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="crank_speed"):
        batch.reset(0.0, np.array([1.0, np.inf, 0.0]))
    with pytest.raises(ValueError, match="mask"):
        batch.reset(0.0, mask=np.ones(3))
    with pytest.raises(ValueError, match="mask"):
        batch.reset(0.0, mask=np.ones(4, bool))
    with pytest.raises(SimulationUsageError, match="control='torque'"):
        batch.step_speed(np.zeros(3))
    # The commands are copied: changing the caller's array later changes nothing.
    tau = np.array([0.1, 0.2, 0.3])
    state = batch.step_torque(tau)
    tau[:] = 9.0
    np.testing.assert_array_equal(state.motor_torque, [0.1, 0.2, 0.3])


def test_analytic_torque_mode_takes_the_substeps_its_torque_needs_or_refuses_it():
    """RK4 shares pymunk's 0.1 rad-per-substep bound: a torque that needs more steps gets them
    (up to 64), a larger one is refused when the env is built, not at its first step."""
    from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
    from vsensor_env.physics.simulation import torque_substeps

    env = FourBarVisionEnv(control="torque", physics="analytic", max_torque=10.0)
    need = torque_substeps(env.mechanism, 60.0, 10.0)
    assert env.simulation.substeps == need > 4
    env.simulation.check_torque(10.0)  # accepted at the chosen substeps
    with pytest.raises(ValueError, match=f"substeps >= {need}"):
        FourBarVisionEnv(control="torque", physics="analytic", max_torque=10.0, substeps=need - 1)
    with pytest.raises(ValueError, match=r"max_torque=1e\+09 N m .* use max_torque <= "):
        FourBarVisionEnv(control="torque", physics="analytic", max_torque=1e9)
    speed = FourBarVisionEnv(physics="analytic", max_crank_speed=400.0)  # exact: no bound
    assert speed.simulation.control == "speed"
