"""Closed-form kinematics and Newton-Euler inverse dynamics, checked independently."""

from __future__ import annotations

import numpy as np
import pytest
from linkages import OTHER_MECHANISM

from vsensor_env.physics.dynamics import (
    inverse_dynamics,
    kinematics,
    lever_arms_from_kinematics,
    mechanical_energy,
    newton_euler_matrix,
    solve_newton_euler,
)
from vsensor_env.physics.mechanism import FourBarMechanism

MECHANISMS = {
    "default": FourBarMechanism(),
    "other": OTHER_MECHANISM,
}


def _crank_motion(t):
    """A smooth crank trajectory with varying speed and acceleration: angle, speed, accel."""
    w0, amp, f = 12.0, 4.0, 1.3
    om = 2 * np.pi * f
    angle = 0.4 + w0 * t + amp / om * (1 - np.cos(om * t))
    return angle, w0 + amp * np.sin(om * t), amp * om * np.cos(om * t)


@pytest.fixture(params=sorted(MECHANISMS))
def mech(request):
    return MECHANISMS[request.param]


def test_joints_stay_on_their_links(mech):
    kin = kinematics(mech, np.linspace(-7, 7, 301), 3.0, 1.0)
    bx, by = mech.pivot_b
    p1, p2 = kin.p1, kin.p2
    np.testing.assert_allclose(np.hypot(*p1.T), mech.crank_length, rtol=1e-12)
    np.testing.assert_allclose(np.hypot(*(p2 - p1).T), mech.coupler_length, rtol=1e-12)
    np.testing.assert_allclose(
        np.hypot(p2[:, 0] - bx, p2[:, 1] - by), mech.rocker_length, rtol=1e-12
    )
    # Branch +1 puts P2 on the left of the directed line P1 -> B.
    side = (bx - p1[:, 0]) * (p2[:, 1] - p1[:, 1]) - (by - p1[:, 1]) * (p2[:, 0] - p1[:, 0])
    assert np.all(np.sign(side) == mech.branch)


def test_velocities_and_accelerations_match_finite_differences(mech):
    t = np.linspace(0.0, 2.0, 97)
    dt = 1e-5

    def at(tt):
        return kinematics(mech, *_crank_motion(tt))

    k0, kp, km = at(t), at(t + dt), at(t - dt)

    def d(name):
        return (getattr(kp, name) - getattr(km, name)) / (2 * dt)

    def unwrap_d(name):
        diff = np.angle(np.exp(1j * (getattr(kp, name) - getattr(km, name))))
        return diff / (2 * dt)

    tol = {"rtol": 1e-6, "atol": 1e-6}
    np.testing.assert_allclose(unwrap_d("coupler_angle"), k0.coupler_speed, **tol)
    np.testing.assert_allclose(unwrap_d("rocker_angle"), k0.rocker_speed, **tol)
    np.testing.assert_allclose(d("coupler_speed"), k0.coupler_acceleration, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(d("rocker_speed"), k0.rocker_acceleration, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(d("com_pos"), k0.com_vel, **tol)
    np.testing.assert_allclose(d("com_vel"), k0.com_acc, rtol=1e-5, atol=1e-4)
    # Joint velocities from the positions agree with the rigid-body formula on each link.
    p1_vel = d("p1")
    a = mech.crank_length
    th, w = k0.crank_angle, k0.crank_speed
    np.testing.assert_allclose(
        p1_vel, np.stack([-a * w * np.sin(th), a * w * np.cos(th)], -1), **tol
    )
    p2_vel = d("p2")
    r, phi3, w3 = mech.rocker_length, k0.rocker_angle, k0.rocker_speed
    np.testing.assert_allclose(
        p2_vel, np.stack([-r * w3 * np.sin(phi3), r * w3 * np.cos(phi3)], -1), **tol
    )


def test_driving_power_equals_rate_of_mechanical_energy(mech):
    t = np.linspace(0.0, 2.0, 131)
    dt = 1e-5
    ang, spd, acc = _crank_motion(t)
    tau = inverse_dynamics(mech, ang, spd, acc).torque
    e_plus = mechanical_energy(mech, kinematics(mech, *_crank_motion(t + dt)))
    e_minus = mechanical_energy(mech, kinematics(mech, *_crank_motion(t - dt)))
    de_dt = (e_plus - e_minus) / (2 * dt)
    power = tau * spd
    assert np.ptp(power) > 1.0  # a real test: the power swings by watts
    np.testing.assert_allclose(power, de_dt, rtol=1e-6, atol=1e-5 * np.ptp(power))


def test_static_equilibrium(mech):
    th = np.linspace(0, 2 * np.pi, 73)
    inv = inverse_dynamics(mech, th, 0.0, 0.0)
    gx, gy = mech.gravity
    weight = mech.total_mass
    fxa, fya, fxb, fyb = inv.reactions.T
    np.testing.assert_allclose(fya + fyb, -weight * gy, rtol=1e-12)
    np.testing.assert_allclose(fxa + fxb, -weight * gx, rtol=1e-12, atol=1e-12)
    # The torque holds the gravity moment: tau = dV/dtheta (virtual work) ...
    d = 1e-6
    pot = [mechanical_energy(mech, kinematics(mech, th + s * d)) for s in (1, -1)]
    np.testing.assert_allclose(inv.torque, (pot[0] - pot[1]) / (2 * d), rtol=1e-6, atol=1e-8)
    # ... and the whole mechanism's moments about A balance.
    kin = kinematics(mech, th)
    masses = np.asarray(mech.masses)
    grav_moment = np.sum(masses * (kin.com_pos[..., 0] * gy - kin.com_pos[..., 1] * gx), -1)
    bx, by = mech.pivot_b
    np.testing.assert_allclose(inv.torque + grav_moment + (bx * fyb - by * fxb), 0.0, atol=1e-12)


def test_elimination_equals_full_matrix_solve(mech):
    rng = np.random.default_rng(3)
    names = ("crank_a", "crank_p1", "coupler_p1", "coupler_p2", "rocker_p2", "rocker_b")
    kin = kinematics(mech, 1.1, 15.0, -40.0)
    ideal = lever_arms_from_kinematics(kin, mech)
    for _ in range(20):
        # Perturb the arms as a drifting simulator would, and use arbitrary accelerations.
        arms = {
            k: (float(ideal[k][0]) + rng.normal(0, 1e-3), float(ideal[k][1]) + rng.normal(0, 1e-3))
            for k in names
        }
        com_acc = tuple(tuple(rng.normal(0, 30, 2)) for _ in range(3))
        alphas = tuple(rng.normal(0, 200, 3))
        fa, f12, f23, fb, tau = solve_newton_euler(mech, arms, com_acc, alphas)
        mat, rhs = newton_euler_matrix(mech, arms, com_acc, alphas)
        z = np.linalg.solve(mat, rhs)
        np.testing.assert_allclose([*fa, *f12, *f23, *fb, tau], z, rtol=1e-9, atol=1e-9)


def test_inverse_dynamics_broadcasts_and_agrees_pointwise():
    m = MECHANISMS["default"]
    th = np.linspace(0, 6, 7)
    batch = inverse_dynamics(m, th[:, None], np.array([0.0, 10.0, 20.0]), 5.0)
    assert batch.reactions.shape == (7, 3, 4)
    assert batch.joint_p1.shape == (7, 3, 2) and batch.torque.shape == (7, 3)
    single = inverse_dynamics(m, th[4], 10.0, 5.0)
    assert single.reactions.shape == (4,)
    np.testing.assert_allclose(batch.reactions[4, 1], single.reactions, rtol=1e-13)


def test_non_finite_crank_state_is_rejected():
    with pytest.raises(ValueError, match="finite"):
        kinematics(MECHANISMS["default"], [0.0, np.nan])


def test_torch_ground_reactions_equal_numpy_and_are_differentiable(mech):
    """The torch physics head of the learned sensors is the same closed form (float64)."""
    torch = pytest.importorskip("torch")
    from vsensor_env.physics.dynamics import ground_reactions_torch

    rng = np.random.default_rng(7)
    th, w, al = rng.uniform(-20, 20, 500), rng.uniform(-25, 25, 500), rng.uniform(-150, 150, 500)
    ref = inverse_dynamics(mech, th, w, al).reactions
    args = [torch.tensor(v, dtype=torch.float64, requires_grad=True) for v in (th, w, al)]
    got = ground_reactions_torch(mech, *args)
    assert got.dtype == torch.float64 and got.shape == (500, 4)
    rel = np.abs(got.detach().numpy() - ref) / np.abs(ref).max(axis=0)
    assert rel.max() <= 1e-9, rel.max()
    # Gradients: the reactions are linear in the acceleration, so dF/dalpha is exact.
    got[:, 0].sum().backward()
    dfa = inverse_dynamics(mech, th, w, al + 1.0).reactions[:, 0] - ref[:, 0]
    np.testing.assert_allclose(args[2].grad.numpy(), dfa, rtol=1e-9, atol=1e-12)
    small = [a.detach()[:4].clone().requires_grad_() for a in args]
    assert torch.autograd.gradcheck(lambda a, b, c: ground_reactions_torch(mech, a, b, c), small)


def test_float_functions_equal_the_closed_form_to_the_bit(mech):
    """The written-out float path and reactions (the Kalman filter's per-frame path) do the same
    operations as ``_loop`` and the elimination: equal to the bit, and the same error."""
    from vsensor_env.physics.joints import float_functions, ground_reactions, joint_path

    path, reactions = float_functions(mech)
    rng = np.random.default_rng(3)
    states = zip(*(rng.uniform(-lim, lim, 2000).tolist() for lim in (40.0, 30.0, 300.0)))
    for th, w, al in [(0.0, 0.0, 0.0), (np.pi, -1.0, 0.0), *states]:
        assert path(th) == joint_path(mech, th)
        assert reactions(th, w, al) == ground_reactions(mech, th, w, al)
    for bad in ((np.nan, 1.0, 0.0), (0.0, np.inf, 0.0), (0.0, 1.0, -np.inf)):
        with pytest.raises(ValueError, match="must be finite"):
            reactions(*bad)
    with pytest.raises(ValueError, match="must be finite"):
        path(np.nan)
