"""FourBarMechanism: validation, derived values and the JSON description."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vsensor_env.physics.dynamics import inverse_dynamics, joint_path, kinematics
from vsensor_env.physics.linkage import Linkage, as_linkage, linkage_from_dict, linkage_types
from vsensor_env.physics.mechanism import FourBarMechanism, uniform_bar

REQUIRED_KEYS = {
    "type",
    "ground_length",
    "crank_length",
    "coupler_length",
    "rocker_length",
    "masses",
    "inertias",
    "com_fractions",
    "pivot_a",
    "pivot_b",
    "gravity",
    "branch",
}


def test_defaults_are_uniform_steel_bars():
    m = FourBarMechanism()
    for length, mass, inertia in zip((0.08, 0.30, 0.25), m.masses, m.inertias):
        assert mass == pytest.approx(7850 * 0.030 * 0.012 * length)
        assert inertia == pytest.approx(mass * (length**2 + 0.030**2) / 12)
    assert m.total_mass == pytest.approx(sum(m.masses))
    assert m.pivot_a == (0.0, 0.0)
    assert m.pivot_b == (0.30, 0.0)
    assert uniform_bar(1.0, (0.01, 0.01), 1000.0) == pytest.approx((0.1, 0.1 * (1 + 1e-4) / 12))


def test_sequences_are_normalised_to_float_tuples():
    m = FourBarMechanism(masses=[1, 2, 3], gravity=[0, -9.81])
    assert m.masses == (1.0, 2.0, 3.0) and all(isinstance(v, float) for v in m.masses)
    assert m.gravity == (0.0, -9.81)
    hash(m)  # frozen and hashable


@pytest.mark.parametrize(
    "name", ["ground_length", "crank_length", "coupler_length", "rocker_length"]
)
@pytest.mark.parametrize("value", [0.0, -0.1, math.nan, math.inf])
def test_non_positive_or_non_finite_length_is_rejected(name, value):
    with pytest.raises(ValueError, match=name):
        FourBarMechanism(**{name: value})


@pytest.mark.parametrize("name", ["masses", "inertias"])
@pytest.mark.parametrize("index", [0, 1, 2])
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_non_positive_mass_or_inertia_is_rejected(name, index, value):
    values = list(getattr(FourBarMechanism(), name))
    values[index] = value
    link = ("crank", "coupler", "rocker")[index]
    with pytest.raises(ValueError, match=rf"{name}\[{link}\]"):
        FourBarMechanism(**{name: tuple(values)})


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"masses": (1.0, 2.0)}, "masses.*3 entries"),
        ({"masses": 3.0}, "masses.*sequence"),
        ({"gravity": (0.0, -9.81, 0.0)}, "gravity.*2 entries"),
        ({"gravity": (0.0, math.nan)}, "gravity"),
        ({"com_fractions": (0.5, math.inf, 0.5)}, r"com_fractions\[coupler\]"),
        ({"branch": 0}, "branch"),
        ({"branch": 2}, "branch"),
    ],
)
def test_bad_sequences_and_branch_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FourBarMechanism(**kwargs)


def test_unassemblable_linkage_is_rejected():
    # Coupler + rocker reach at most 0.1 m but P1 is always at least 0.22 m from B.
    with pytest.raises(ValueError, match="cannot be assembled"):
        FourBarMechanism(coupler_length=0.05, rocker_length=0.05)


def test_non_grashof_linkage_is_rejected():
    # s + l = 0.25 + 0.30 > p + q = 0.26 + 0.28: the crank meets a toggle position.
    with pytest.raises(ValueError, match="crank cannot turn fully: this non-Grashof"):
        FourBarMechanism(
            ground_length=0.30, crank_length=0.25, coupler_length=0.28, rocker_length=0.26
        )


def test_grashof_double_rocker_is_rejected():
    # Grashof, but the shortest link is the coupler, so the input link only rocks.
    with pytest.raises(ValueError, match="crank cannot turn fully: this Grashof"):
        FourBarMechanism(
            ground_length=0.30, crank_length=0.25, coupler_length=0.08, rocker_length=0.28
        )


def test_drag_link_with_fully_turning_crank_is_accepted():
    FourBarMechanism(ground_length=0.08, crank_length=0.30, coupler_length=0.30, rocker_length=0.25)


def test_to_dict_is_json_serialisable_and_round_trips():
    m = FourBarMechanism(
        crank_length=0.07,
        masses=(0.3, 0.9, 0.8),
        com_fractions=(0.4, 0.5, 0.6),
        gravity=(0.5, -9.7),
        branch=-1,
    )
    data = m.to_dict()
    assert set(data) == REQUIRED_KEYS
    text = json.dumps(data)
    back = FourBarMechanism.from_dict(json.loads(text))
    assert back == m
    assert data["pivot_a"] == [0.0, 0.0] and data["pivot_b"] == [0.30, 0.0]
    assert data["branch"] == -1


def test_from_dict_rejects_inconsistent_pivot_b():
    data = FourBarMechanism().to_dict()
    data["pivot_b"] = [0.31, 0.0]
    with pytest.raises(ValueError, match="pivot_b"):
        FourBarMechanism.from_dict(data)


@pytest.mark.parametrize("branch", [True, 1.0, 0, 2])
def test_branch_must_be_the_integer_plus_or_minus_one(branch):
    with pytest.raises(ValueError, match="branch"):
        FourBarMechanism(branch=branch)


def test_from_dict_rejects_a_moved_pivot_a():
    data = FourBarMechanism().to_dict()
    data["pivot_a"] = [0.01, 0.0]
    with pytest.raises(ValueError, match="pivot_a"):
        FourBarMechanism.from_dict(data)


def test_from_dict_refuses_misspelt_keys_naming_them_and_the_allowed_ones():
    # A misspelt key used to be dropped, leaving the default 0.08 m crank silently.
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['crank_lenght'\].*crank_length"):
        FourBarMechanism.from_dict({"crank_lenght": 0.06})
    assert FourBarMechanism.from_dict({"crank_length": 0.06}).crank_length == 0.06


def test_the_four_bar_implements_the_linkage_protocol_with_the_closed_form():
    m = FourBarMechanism(crank_length=0.07, branch=-1)
    assert isinstance(m, Linkage) and "four-bar" in linkage_types()
    assert m.marker_names == ("P0", "P1", "P2") and m.fixed_markers == ("P0",)
    assert m.reaction_names == ("F_xA", "F_yA", "F_xB", "F_yB")
    th = np.linspace(-1.0, 7.0, 13).reshape(13, 1)
    kin = kinematics(m, th)
    pos = m.joint_positions(th)
    assert pos.shape == (13, 1, 3, 2) and not pos[..., 0, :].any()
    np.testing.assert_array_equal(pos[..., 1, :], kin.p1)
    np.testing.assert_array_equal(pos[..., 2, :], kin.p2)
    jac = m.joint_jacobian(th)
    np.testing.assert_array_equal(jac[..., 2, 0], joint_path(m, th)[6])
    # The Jacobian is the derivative of the positions (central difference).
    h = 1e-6
    fd = (m.joint_positions(th + h) - m.joint_positions(th - h)) / (2 * h)
    np.testing.assert_allclose(jac, fd, atol=1e-7)
    ref = inverse_dynamics(m, th, 9.0, -3.0)
    np.testing.assert_array_equal(m.reactions(th, 9.0, -3.0), ref.reactions)
    np.testing.assert_array_equal(m.crank_torque(th, 9.0, -3.0), ref.torque)
    assert m.joint_positions(0.5).shape == (3, 2) and m.reactions(0.5, 1.0, 0.0).shape == (4,)
    xmin, ymin, xmax, ymax = m.swept_bounds()
    p = m.joint_positions(np.linspace(0, 2 * np.pi, 720))
    assert xmin <= p[..., 0].min() and p[..., 0].max() <= xmax
    assert ymin <= p[..., 1].min() and p[..., 1].max() <= ymax
    assert (xmin, xmax) == (-0.07, 0.30)


def test_linkage_dicts_are_type_tagged_and_untagged_ones_are_four_bars():
    m = FourBarMechanism(crank_length=0.07)
    data = m.to_dict()
    assert data["type"] == "four-bar"
    assert linkage_from_dict(data) == m == as_linkage(data)
    old = {k: v for k, v in data.items() if k != "type"}  # format version 1
    assert linkage_from_dict(old) == m == FourBarMechanism.from_dict(old)
    assert as_linkage(None) == FourBarMechanism() and as_linkage(m) is m
    with pytest.raises(ValueError, match="unknown linkage type 'cam'.*four-bar"):
        linkage_from_dict({**data, "type": "cam"})
    with pytest.raises(ValueError, match="not a 'four-bar'"):
        FourBarMechanism.from_dict({**data, "type": "slider-crank"})
    with pytest.raises(ValueError, match="mechanism=3 must be a linkage"):
        as_linkage(3)
