"""The ``[mechanism]`` table of a four-bar machine file (the default, ``type = "four-bar"``
or no type): its keys, how they are read and checked, how they are written, and what
``vsensor check`` says (Grashof class, transmission angle).

Keys (SI)::

    [mechanism]
    ground_length = 0.3        # [m] A to B
    crank_length = 0.08        # [m] A to P1
    coupler_length = 0.3       # [m] P1 to P2
    rocker_length = 0.25       # [m] B to P2
    branch = 1
    gravity = [0.0, -9.81]
    [mechanism.bars]           # uniform bars, OR masses/inertias/com_fractions
    section = [0.03, 0.012]
    density = 7850.0
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vsensor_env.machine.schema import LENGTH_KEYS, SCHEMA, Reader
from vsensor_env.machine.sections import MechanismSection, register_mechanism_section
from vsensor_env.physics.dynamics import kinematics
from vsensor_env.physics.mechanism import (
    DEFAULT_SECTION,
    LINK_NAMES,
    STEEL_DENSITY,
    FourBarMechanism,
    uniform_bar,
)

__all__ = ["FOUR_BAR_SECTION", "grashof_class"]


def grashof_class(
    ground_length: float, crank_length: float, coupler_length: float, rocker_length: float
) -> tuple[str, bool]:
    """``(description, grashof)``: the linkage's class by Grashof's rule (shortest ``s`` plus
    longest ``l`` against the other two, ``p + q``) and which link is the shortest."""
    links = {
        "ground": ground_length,
        "crank": crank_length,
        "coupler": coupler_length,
        "rocker": rocker_length,
    }
    ordered = sorted(links.values())
    s_l, p_q = ordered[0] + ordered[3], ordered[1] + ordered[2]
    if s_l > p_q:
        return f"non-Grashof (s + l = {s_l:.4g} > p + q = {p_q:.4g} m): no link turns fully", False
    kind = {
        "crank": "crank-rocker",
        "ground": "double-crank (drag link)",
        "coupler": "double-rocker",
        "rocker": "rocker-crank",
    }[min(links, key=links.get)]
    return f"Grashof {kind} (s + l = {s_l:.4g} <= p + q = {p_q:.4g} m)", True


def read_four_bar(r: Reader, raw: Any) -> dict[str, Any]:
    """The checked, normalised ``[mechanism]`` of a four-bar (no ``type`` key: the default)."""
    default = FourBarMechanism()
    m = r.table(raw, "mechanism")
    m.pop("type", None)
    if "pivot_a" in m and r.numbers("mechanism.pivot_a", m["pivot_a"], 2) != [0.0, 0.0]:
        raise r.fail(
            "mechanism.pivot_a",
            f"{m['pivot_a']!r}; allowed: [0, 0] (A, the crank's pivot, is the origin)",
        )
    if "pivot_b" in m:
        bx, by = r.numbers("mechanism.pivot_b", m["pivot_b"], 2)
        if by != 0.0 or ("ground_length" in m and not math.isclose(bx, m["ground_length"])):
            raise r.fail(
                "mechanism.pivot_b",
                f"{m['pivot_b']!r}; allowed: [ground_length, 0] (x runs along A -> B; "
                "give a tilted ground line by turning mechanism.gravity)",
            )
        m.setdefault("ground_length", bx)
    out: dict[str, Any] = {}
    for key in LENGTH_KEYS:
        if key not in m:
            raise r.fail(f"mechanism.{key}", f"missing; allowed: {SCHEMA['mechanism'][key]}")
        out[key] = r.number(f"mechanism.{key}", m[key], 0.0, 50.0)
    branch = m.get("branch", 1)
    if isinstance(branch, bool) or branch not in (1, -1):
        raise r.fail("mechanism.branch", f"{branch!r}; allowed: +1 or -1")
    out["branch"] = int(branch)
    gravity = r.numbers(
        "mechanism.gravity", m.get("gravity", list(default.gravity)), 2, -100.0, 100.0,
        closed=True,
    )  # fmt: skip
    if math.hypot(*gravity) > 100.0:
        raise r.fail("mechanism.gravity", f"{gravity!r}; allowed: {SCHEMA['mechanism']['gravity']}")
    out["gravity"] = gravity
    explicit = [k for k in ("masses", "inertias", "com_fractions") if k in m]
    if explicit and "bars" in m:
        raise r.fail(
            "mechanism.bars",
            f"given together with mechanism.{explicit[0]}; allowed: EITHER "
            "[mechanism.bars] (uniform bars) OR masses and inertias (and com_fractions)",
        )
    if explicit:
        for key in ("masses", "inertias"):
            if key not in m:
                raise r.fail(
                    f"mechanism.{key}",
                    f"missing (masses and inertias go together); allowed: "
                    f"{SCHEMA['mechanism'][key]}",
                )
            out[key] = r.numbers(f"mechanism.{key}", m[key], 3, 0.0, 1e5)
        out["com_fractions"] = r.numbers(
            "mechanism.com_fractions", m.get("com_fractions", [0.5] * 3), 3, -1.0, 2.0,
            closed=True,
        )  # fmt: skip
    else:
        bars = r.table(m.get("bars", {}), "mechanism.bars")
        section = bars.get("section", list(DEFAULT_SECTION))
        out["bars"] = {
            "section": r.numbers("mechanism.bars.section", section, 2, 0.0, 1.0),
            "density": r.number(
                "mechanism.bars.density", bars.get("density", STEEL_DENSITY), 0.0, 30000.0
            ),
        }
    return out


def build_four_bar(r: Reader, m: dict[str, Any]) -> FourBarMechanism:
    """The :class:`FourBarMechanism` of a :func:`read_four_bar` table; a linkage whose crank
    cannot turn is refused naming its Grashof class and lengths."""
    lengths = {k: m[k] for k in LENGTH_KEYS}
    if "bars" in m:
        section, density = tuple(m["bars"]["section"]), m["bars"]["density"]
        links = ("crank_length", "coupler_length", "rocker_length")
        props = [uniform_bar(lengths[k], section, density) for k in links]
        masses, inertias = tuple(p[0] for p in props), tuple(p[1] for p in props)
        com = (0.5, 0.5, 0.5)
    else:
        masses, inertias, com = (tuple(m[k]) for k in ("masses", "inertias", "com_fractions"))
    text, grashof = grashof_class(*lengths.values())
    listing = ", ".join(f"{k} = {v:g}" for k, v in lengths.items())
    if not grashof:
        raise r.fail(
            "mechanism",
            f"{text} ({listing}): the crank cannot turn full revolutions; allowed: a "
            "Grashof linkage (shortest + longest link <= the sum of the other two) whose "
            "crank or ground link is the shortest",
        )
    try:
        return FourBarMechanism(
            **lengths, masses=masses, inertias=inertias, com_fractions=com,
            gravity=tuple(m["gravity"]), branch=m["branch"],
        )  # fmt: skip
    except ValueError as exc:
        raise r.fail(
            "mechanism",
            f"{text}: {exc}; allowed: lengths with which the crank turns full revolutions "
            "(Grashof, the crank or the ground link the shortest, off the change point)",
        ) from None


#: The ``[mechanism]`` keys a four-bar file lists, in order, with their comments.
_KEY_NOTES = {
    "ground_length": "[m] A to B",
    "crank_length": "[m] A to P1",
    "coupler_length": "[m] P1 to P2",
    "rocker_length": "[m] B to P2",
    "branch": "+1: P2 left of the line P1 -> B (open), -1 crossed",
    "gravity": "[m/s^2] in the plane (tilted ground: turn it)",
}


def four_bar_toml(m: dict[str, Any], mech: Any, line: Any) -> list[str]:
    """The ``[mechanism]`` lines of a four-bar machine file before its mass keys."""
    return [
        "[mechanism]",
        "# The mechanism plane has x right along A -> B and y up; A (P0, the crank's pivot)",
        "# is the origin, B (the rocker's) is at (ground_length, 0): both follow from the",
        "# lengths (older files may still list pivot_a and pivot_b; they are checked).",
        *(line(key, m[key], note) for key, note in _KEY_NOTES.items()),
        "# Masses and inertias: EITHER uniform bars ([mechanism.bars] below: masses and",
        "# inertias from physics.mechanism.uniform_bar, centres of mass mid-link) OR these",
        "# three keys (then delete [mechanism.bars]):",
    ]


_FOUR_BAR_MASS_NOTES = {
    "masses": "[kg] crank, coupler, rocker",
    "inertias": "[kg m^2] about each centre of mass",
    "com_fractions": "along each link from A, P1, B",
}


def four_bar_report(mech: FourBarMechanism) -> dict[str, Any]:
    """``vsensor check``'s linkage figures: Grashof class, lengths, masses, transmission
    angle (between the coupler and the rocker at P2; 90 deg is best)."""
    theta = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    kin = kinematics(mech, theta)
    mu = np.degrees(np.arccos(np.cos(kin.coupler_angle - kin.rocker_angle)))
    return {
        "linkage": grashof_class(*(getattr(mech, k) for k in LENGTH_KEYS))[0],
        "lengths_m": {k: getattr(mech, k) for k in LENGTH_KEYS},
        "masses_kg": dict(zip(LINK_NAMES, mech.masses)),
        "inertias_kg_m2": dict(zip(LINK_NAMES, mech.inertias)),
        "transmission_angle_deg": [float(mu.min()), float(mu.max())],
    }


FOUR_BAR_SECTION = register_mechanism_section(MechanismSection(
    FourBarMechanism.type, read_four_bar, build_four_bar, four_bar_toml, four_bar_report,
    default={k: getattr(FourBarMechanism(), k) for k in LENGTH_KEYS},
    mass_notes=_FOUR_BAR_MASS_NOTES))  # fmt: skip
