"""The slider-crank: closed-form kinematics and statics, an energy check of the inverse dynamics,
and its pymunk model against the closed form."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from vsensor_env.physics.linkage import Linkage, linkage_from_dict, linkage_types
from vsensor_env.physics.motion import REV_PER_S, MultiSine, Steps
from vsensor_env.physics.simulation import pymunk_simulation, simulate_law, states_to_arrays
from vsensor_env.physics.slider_crank import (
    SliderCrankMechanism,
    inverse_dynamics,
    kinematics,
    mechanical_energy,
)
from vsensor_env.physics.slider_crank_simulation import SliderCrankSimulation

MECH = SliderCrankMechanism()
#: Tilted guide, negative offset, off-centre bodies, slanted gravity: nothing lines up.
ODD = SliderCrankMechanism(
    crank_length=0.06,
    rod_length=0.25,
    offset=-0.03,
    guide_angle=1.2,
    masses=(0.3, 0.9, 0.5),
    com_fractions=(0.3, 0.6),
    gravity=(1.0, -9.7),
)
TH = np.linspace(0.0, 2.0 * np.pi, 37)


def _errors(out, mechanism, skip=0):
    """RMS and max |pymunk - closed form| at the simulated crank state, % of half range."""
    c = out["crank"][skip:]
    ref = inverse_dynamics(mechanism, c[:, 0], c[:, 1], c[:, 2]).reactions
    err = out["reactions"][skip:] - ref
    half = np.ptp(ref, axis=0) / 2
    return np.sqrt(np.mean(err**2, axis=0)) / half * 100, np.max(np.abs(err), axis=0) / half * 100


def test_it_is_a_registered_linkage_with_its_own_reactions():
    assert isinstance(MECH, Linkage)
    assert "slider-crank" in linkage_types()
    assert MECH.reaction_names == ("F_xA", "F_yA", "F_N")
    assert MECH.marker_names == ("P0", "P1", "P2")
    assert MECH.reactions(TH, 3.0, 1.0).shape == (37, 3)
    assert MECH.joint_positions(TH.reshape(37, 1)).shape == (37, 1, 3, 2)
    assert linkage_from_dict(ODD.to_dict()) == ODD
    assert ODD.to_dict()["type"] == "slider-crank"


def test_piston_position_is_the_textbook_formula():
    r, l, e = MECH.crank_length, MECH.rod_length, MECH.offset
    p = MECH.joint_positions(TH)
    np.testing.assert_allclose(
        p[:, 2, 0], r * np.cos(TH) + np.sqrt(l**2 - (r * np.sin(TH) - e) ** 2)
    )
    np.testing.assert_allclose(p[:, 2, 1], e)
    np.testing.assert_allclose(np.hypot(*(p[:, 2] - p[:, 1]).T), l)
    # A rotated guide rotates the whole mechanism with it.
    turned = SliderCrankMechanism(guide_angle=0.5)
    q = turned.joint_positions(TH + 0.5)
    c, s = math.cos(0.5), math.sin(0.5)
    np.testing.assert_allclose(q[:, 2], p[:, 2] @ np.array([[c, s], [-s, c]]), atol=1e-15)
    # Stroke of an in-line slider-crank: 2 r.
    assert SliderCrankMechanism(offset=0.0).stroke == pytest.approx(2 * r)


def test_piston_acceleration_at_the_dead_centres():
    # In line, constant speed: a = -r w^2 (cos th + (r / l) cos 2 th) exactly at th = 0 and pi.
    m = SliderCrankMechanism(offset=0.0)
    r, l, w = m.crank_length, m.rod_length, 10.0
    kin = kinematics(m, np.array([0.0, np.pi]), w, 0.0)
    np.testing.assert_allclose(
        kin.slider_acceleration, [-r * w**2 * (1 + r / l), r * w**2 * (1 - r / l)]
    )
    np.testing.assert_allclose(kin.slider_speed, 0.0, atol=1e-12)


def test_jacobian_and_rates_are_the_derivatives_of_the_positions():
    h = 1e-6
    for m in (MECH, ODD):
        fd = (m.joint_positions(TH + h) - m.joint_positions(TH - h)) / (2 * h)
        np.testing.assert_allclose(m.joint_jacobian(TH), fd, atol=1e-9)
        # Along a smooth motion, velocities and accelerations are the time derivatives.
        t = np.linspace(0.0, 1.0, 40001)
        kin = kinematics(
            m, 9 * t + 0.4 * np.sin(3 * t), 9 + 1.2 * np.cos(3 * t), -3.6 * np.sin(3 * t)
        )
        dt = t[1] - t[0]
        np.testing.assert_allclose(
            np.gradient(kin.com_pos, dt, axis=0)[2:-2], kin.com_vel[2:-2], atol=1e-6
        )
        np.testing.assert_allclose(
            np.gradient(kin.com_vel, dt, axis=0)[2:-2], kin.com_acc[2:-2], atol=1e-4
        )


@pytest.mark.parametrize("offset", [0.0, 0.02])
def test_static_equilibrium_in_closed_form(offset):
    # Horizontal frictionless guide at rest: the rod carries only vertical end forces, f2 of its
    # weight at the piston pin; the crank pin carries the rest; the torque holds the crank.
    m = SliderCrankMechanism(offset=offset)
    (m1, m2, m3), (f1, f2), g = m.masses, m.com_fractions, 9.81
    fwd = inverse_dynamics(m, TH, 0.0, 0.0)
    np.testing.assert_allclose(fwd.reactions[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(fwd.reactions[:, 1], g * (m1 + (1 - f2) * m2))
    np.testing.assert_allclose(fwd.reactions[:, 2], g * (m3 + f2 * m2))
    r = m.crank_length
    np.testing.assert_allclose(
        fwd.torque, g * r * np.cos(TH) * (f1 * m1 + (1 - f2) * m2), atol=1e-12
    )


def test_torque_power_is_the_rate_of_mechanical_energy():
    # Third reference, independent of the Newton-Euler elimination: the guide does no work,
    # so tau w = dE/dt along any motion (central differences of the energy).
    t = np.linspace(0.0, 2.0, 80001)
    th, w, al = 12 * t + 0.8 * np.sin(2 * t), 12 + 1.6 * np.cos(2 * t), -3.2 * np.sin(2 * t)
    for m in (MECH, ODD):
        energy = mechanical_energy(m, kinematics(m, th, w, al))
        power = inverse_dynamics(m, th, w, al).torque * w
        d_energy = np.gradient(energy, t[1] - t[0])
        assert np.max(np.abs(d_energy - power)[2:-2]) < 1e-6 * np.ptp(power)


def test_pymunk_matches_the_closed_form_to_0_01_percent():
    # Laws the settings were not tuned on (the four-bar's defaults), two mechanisms.
    for m, law, angle in ((MECH, Steps(), 0.4), (ODD, MultiSine.random(7), 2.0)):
        out = simulate_law(law, 6.0, mechanism=m, initial_angle=angle)
        rms, mx = _errors(out, m)
        assert np.all(rms < 0.01) and np.all(mx < 0.05), (rms, mx)
        assert out["loop_closure_error"].max() < 5e-6
        np.testing.assert_allclose(
            out["p2"], m.joint_positions(out["crank"][:, 0])[:, 2], atol=5e-6
        )


def test_step_speed_and_torque_mode_match_the_closed_form():
    sim = pymunk_simulation(ODD)
    assert isinstance(sim, SliderCrankSimulation)
    sim.reset(0.0, 5.0, 0.0)
    out = states_to_arrays([sim.step_speed(s) for s in [5.0, 15.0, 15.0, 2.0, 18.0, 18.0] * 10])
    rms, mx = _errors(out, ODD)
    assert np.all(rms < 0.01) and np.all(mx < 0.05), (rms, mx)
    # Torque mode under PD control about 2 rev/s: pymunk's own crank dynamics.
    sim = SliderCrankSimulation(MECH, control="torque")
    state = sim.reset(0.3, 2 * REV_PER_S, 0.0)
    states = [state]
    for k in range(240):
        gravity = float(inverse_dynamics(MECH, state.crank_angle, 0.0, 0.0).torque)
        error = 0.3 + 2 * REV_PER_S * k / 60 - state.crank_angle
        state = sim.step_torque(1.0 * error + 0.1 * (2 * REV_PER_S - state.crank_speed) + gravity)
        states.append(state)
    out = states_to_arrays(states)
    assert 1.5 * REV_PER_S < out["crank"][:, 1].mean() < 2.5 * REV_PER_S
    rms, mx = _errors(out, MECH, skip=1)
    assert np.all(rms < 0.05) and np.all(mx < 0.2), (rms, mx)


def test_a_copied_simulation_continues_like_the_original():
    sim = SliderCrankSimulation(ODD)
    sim.reset(1.0, 6.0, 0.0)
    for _ in range(10):
        sim.step_speed(8.0)
    twin = copy.deepcopy(sim)
    a = [sim.step_speed(9.0).reactions for _ in range(20)]
    b = [twin.step_speed(9.0).reactions for _ in range(20)]
    assert a == b


def test_swept_bounds_hold_the_crank_and_the_slider_block():
    for m in (MECH, ODD):
        x0, y0, x1, y1 = m.swept_bounds()
        p = m.joint_positions(TH).reshape(-1, 2)
        assert np.all((p >= (x0, y0)) & (p <= (x1, y1)))
        assert x1 - x0 >= m.stroke * abs(math.cos(m.guide_angle)) - 1e-12
    x0, y0, x1, y1 = MECH.swept_bounds()
    assert (x0, y0) == pytest.approx((-0.08, -0.08))
    assert x1 == pytest.approx(math.sqrt(0.38**2 - 0.02**2) + 0.02)  # dead centre + half block


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rod_length": 0.1}, "crank cannot turn fully.*rod_length=0.1"),
        ({"offset": 0.25}, "crank cannot turn fully"),
        ({"crank_length": -0.1}, "crank_length=-0.1 m must be a positive"),
        ({"masses": (1.0, 0.0, 1.0)}, r"masses\[rod\]=0.0"),
        ({"inertias": (1.0, 2.0, 3.0)}, "inertias=.* must have 2 entries"),
        ({"guide_angle": float("nan")}, "guide_angle=nan must be finite"),
    ],
)
def test_bad_mechanisms_are_refused_with_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SliderCrankMechanism(**kwargs)


def test_from_dict_refuses_unknown_keys_and_other_types():
    with pytest.raises(ValueError, match="unknown key.*ground_length"):
        SliderCrankMechanism.from_dict({"ground_length": 0.3})
    with pytest.raises(ValueError, match="not 'slider-crank'"):
        SliderCrankMechanism.from_dict({"type": "four-bar"})
    with pytest.raises(ValueError, match="must be a SliderCrankMechanism"):
        SliderCrankSimulation(object())
