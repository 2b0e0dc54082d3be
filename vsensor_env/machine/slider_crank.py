"""The ``[mechanism]`` table of a slider-crank machine file (``type = "slider-crank"``): its
keys, how they are read and checked, how they are written, and what ``vsensor check`` says.

A press, a compressor or a pump: crank A-P1, connecting rod P1-P2, the slider (piston pin P2)
on a straight guide. Keys (SI; the guide's angle in degrees, as the camera's)::

    [mechanism]
    type = "slider-crank"
    crank_length = 0.08        # [m] A to P1
    rod_length = 0.3           # [m] P1 to P2
    offset = 0.02              # [m] guide line from A, along its normal (0: in line)
    guide_angle_deg = 0.0      # [deg] guide direction from +x (0: horizontal, slider right)
    gravity = [0.0, -9.81]
    slider_size = [0.04, 0.03] # [m] block length along the guide x height (drawing)
    slider_mass = 0.2826       # [kg] the slider (piston) with its pin
    [mechanism.bars]           # crank and rod as uniform bars, OR masses/inertias/com_fractions
    section = [0.03, 0.012]
    density = 7850.0

:data:`SLIDER_CRANK_KEYS` lists them with what each allows (``SCHEMA`` holds it as the table
``"mechanism (slider-crank)"``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vsensor_env.machine.schema import SLIDER_CRANK_KEYS, Reader
from vsensor_env.machine.sections import MechanismSection, register_mechanism_section
from vsensor_env.physics.mechanism import DEFAULT_SECTION, STEEL_DENSITY, uniform_bar
from vsensor_env.physics.slider_crank import SliderCrankMechanism

__all__ = [
    "SLIDER_CRANK_SECTION",
    "build_slider_crank",
    "read_slider_crank",
    "slider_crank_report",
    "slider_crank_toml",
]

_DEFAULT = SliderCrankMechanism()


def _what(key: str) -> str:
    return SLIDER_CRANK_KEYS[key.split(".")[-1].split("[")[0]]


def read_slider_crank(r: Reader, m: dict[str, Any]) -> dict[str, Any]:
    """The checked, normalised ``[mechanism]`` of a slider-crank (every default filled in)."""
    unknown = sorted(set(m) - set(SLIDER_CRANK_KEYS))
    if unknown:
        raise r.fail(
            f"mechanism.{unknown[0]}",
            'unknown key in [mechanism] (type = "slider-crank"); allowed keys: '
            + ", ".join(SLIDER_CRANK_KEYS),
        )
    out: dict[str, Any] = {"type": "slider-crank"}
    for key in ("crank_length", "rod_length"):
        if key not in m:
            raise r.fail(f"mechanism.{key}", f"missing; allowed: {_what(key)}")
        out[key] = r.number(f"mechanism.{key}", m[key], 0.0, 50.0, what=_what(key))
    out["offset"] = r.number(
        "mechanism.offset", m.get("offset", 0.0), -50.0, 50.0, closed=True, what=_what("offset")
    )
    out["guide_angle_deg"] = r.number(
        "mechanism.guide_angle_deg", m.get("guide_angle_deg", 0.0), -360.0, 360.0, closed=True,
        what=_what("guide_angle_deg"),
    )  # fmt: skip
    gravity = r.numbers(
        "mechanism.gravity", m.get("gravity", list(_DEFAULT.gravity)), 2, -100.0, 100.0,
        closed=True, what=_what("gravity"),
    )  # fmt: skip
    if math.hypot(*gravity) > 100.0:
        raise r.fail("mechanism.gravity", f"{gravity!r}; allowed: {_what('gravity')}")
    out["gravity"] = gravity
    out["slider_size"] = r.numbers(
        "mechanism.slider_size", m.get("slider_size", list(_DEFAULT.slider_size)), 2, 0.0, 10.0,
        what=_what("slider_size"),
    )  # fmt: skip
    explicit = [k for k in ("masses", "inertias", "com_fractions") if k in m]
    if explicit and ("bars" in m or "slider_mass" in m):
        other = "bars" if "bars" in m else "slider_mass"
        raise r.fail(
            f"mechanism.{other}",
            f"given together with mechanism.{explicit[0]}; allowed: EITHER [mechanism.bars] "
            "and slider_mass OR masses and inertias (and com_fractions)",
        )
    if explicit:
        for key, n in (("masses", 3), ("inertias", 2)):
            if key not in m:
                raise r.fail(f"mechanism.{key}", f"missing (masses and inertias go together); "
                             f"allowed: {_what(key)}")  # fmt: skip
            out[key] = r.numbers(f"mechanism.{key}", m[key], n, 0.0, 1e5, what=_what(key))
        out["com_fractions"] = r.numbers(
            "mechanism.com_fractions", m.get("com_fractions", [0.5, 0.5]), 2, -1.0, 2.0,
            closed=True, what=_what("com_fractions"),
        )  # fmt: skip
        return out
    bars = r.table(m.get("bars", {}), "mechanism.bars")
    out["bars"] = {
        "section": r.numbers(
            "mechanism.bars.section", bars.get("section", list(DEFAULT_SECTION)), 2, 0.0, 1.0
        ),
        "density": r.number(
            "mechanism.bars.density", bars.get("density", STEEL_DENSITY), 0.0, 30000.0
        ),
    }
    out["slider_mass"] = r.number(
        "mechanism.slider_mass", m.get("slider_mass", _DEFAULT.masses[2]), 0.0, 1e5,
        what=_what("slider_mass"),
    )  # fmt: skip
    return out


def build_slider_crank(r: Reader, m: dict[str, Any]) -> SliderCrankMechanism:
    """The :class:`SliderCrankMechanism` of a :func:`read_slider_crank` table; a crank that
    cannot turn fully is refused naming the lengths."""
    if "bars" in m:
        section, density = tuple(m["bars"]["section"]), m["bars"]["density"]
        crank, rod = (uniform_bar(m[k], section, density) for k in ("crank_length", "rod_length"))
        masses, inertias = (crank[0], rod[0], m["slider_mass"]), (crank[1], rod[1])
        com: tuple[float, ...] = (0.5, 0.5)
    else:
        masses, inertias, com = (tuple(m[k]) for k in ("masses", "inertias", "com_fractions"))
    try:
        return SliderCrankMechanism(
            crank_length=m["crank_length"], rod_length=m["rod_length"], offset=m["offset"],
            guide_angle=math.radians(m["guide_angle_deg"]), masses=masses, inertias=inertias,
            com_fractions=com, gravity=tuple(m["gravity"]), slider_size=tuple(m["slider_size"]),
        )  # fmt: skip
    except ValueError as exc:
        raise r.fail("mechanism", f"{exc}; allowed: rod_length > crank_length + |offset|") from None


def slider_crank_toml(m: dict[str, Any], mech: SliderCrankMechanism, line: Any) -> list[str]:
    """The ``[mechanism]`` lines of a machine file (``line(key, value, note, off=)`` formats
    one key)."""
    explicit = "masses" in m
    out = [
        "[mechanism]",
        "# A slider-crank: the mechanism plane has x right and y up; A (P0, the crank's",
        "# pivot) is the origin; the slider (piston pin P2) runs on a straight guide.",
        line("type", "slider-crank", '"four-bar" or "slider-crank"'),
        line("crank_length", m["crank_length"], "[m] A to P1"),
        line("rod_length", m["rod_length"], "[m] P1 to P2, > crank + |offset|"),
        line("offset", m["offset"], "[m] guide line from A along its normal (0: in line)"),
        line("guide_angle_deg", m["guide_angle_deg"], "[deg] guide direction (0: slider right)"),
        line("gravity", m["gravity"], "[m/s^2] in the plane"),
        line("slider_size", m["slider_size"], "[m] block along x across the guide (drawing)"),
        line("slider_mass", m.get("slider_mass", float(f"{mech.masses[2]:.6g}")),
             "[kg] slider with its pin", off=explicit),
        "# Masses and inertias: EITHER uniform bars ([mechanism.bars] below, with slider_mass)",
        "# OR these three keys (then delete [mechanism.bars] and slider_mass):",
    ]  # fmt: skip
    return out


#: The notes of the mass keys that follow :func:`slider_crank_toml`'s lines in a machine file.
SLIDER_CRANK_MASS_NOTES = {
    "masses": "[kg] crank, rod, slider",
    "inertias": "[kg m^2] crank, rod about each centre of mass",
    "com_fractions": "along the crank from A, the rod from P1",
}


def slider_crank_report(mech: SliderCrankMechanism) -> dict[str, Any]:
    """``vsensor check``'s linkage figures: stroke, rod ratio, pressure angle range."""
    th = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    p = mech.joint_positions(th)
    rod = p[:, 2] - p[:, 1]
    ux, uy = mech.guide_direction
    # Transmission angle: between the rod and the guide's normal (90 deg: rod along the guide).
    cos_beta = np.abs(rod[:, 0] * ux + rod[:, 1] * uy) / mech.rod_length
    mu = 90.0 - np.degrees(np.arccos(np.clip(cos_beta, -1.0, 1.0)))
    return {
        "linkage": f"slider-crank, stroke {mech.stroke:.4g} m, rod/crank "
        f"{mech.rod_length / mech.crank_length:.3g}, offset {mech.offset:g} m, guide at "
        f"{math.degrees(mech.guide_angle):g} deg",
        "lengths_m": {"crank": mech.crank_length, "rod": mech.rod_length, "offset": mech.offset},
        "masses_kg": dict(zip(("crank", "rod", "slider"), mech.masses)),
        "inertias_kg_m2": dict(zip(("crank", "rod"), mech.inertias)),
        "transmission_angle_deg": [float(mu.min()), float(mu.max())],
    }


SLIDER_CRANK_SECTION = register_mechanism_section(MechanismSection(
    SliderCrankMechanism.type, read_slider_crank, build_slider_crank, slider_crank_toml,
    slider_crank_report, mass_notes=SLIDER_CRANK_MASS_NOTES,
    default={"type": SliderCrankMechanism.type, "crank_length": 0.08, "rod_length": 0.3,
             "offset": 0.02}))  # fmt: skip
