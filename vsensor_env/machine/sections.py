"""The ``[mechanism]`` table of a machine file, one :class:`MechanismSection` per linkage type.

A machine file says which linkage it describes with ``[mechanism] type``; everything else in
that table is the type's own (a four-bar's four lengths, a slider-crank's rod and guide).
:class:`~vsensor_env.machine.description.Machine`, the writer (:mod:`~vsensor_env.machine.
files`) and ``vsensor check`` (:mod:`~vsensor_env.machine.report`) ask
:func:`mechanism_section` for it and hold no type of their own. The four-bar's is in
:mod:`~vsensor_env.machine.four_bar`, the slider-crank's in
:mod:`~vsensor_env.machine.slider_crank`; a linkage type registered without one
(:func:`~vsensor_env.physics.linkage.register_linkage` only) gets :func:`generic_section`: its
``to_dict()`` keys, SI, as they are.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from vsensor_env.machine.schema import Reader
from vsensor_env.physics.linkage import linkage_from_dict, linkage_types

__all__ = [
    "MechanismSection",
    "generic_section",
    "mechanism_section",
    "register_mechanism_section",
]


@dataclass(frozen=True)
class MechanismSection:
    """How machine files hold one linkage type.

    Attributes:
        type: the linkage's type tag (``[mechanism] type``).
        read: ``(reader, table) -> dict``: the checked, normalised table (JSON values, every
            default filled in, ``"type"`` kept where the type is not the default four-bar),
            failing through ``reader.fail(key, what is allowed)``.
        build: ``(reader, normalised table) -> linkage``.
        toml: ``(normalised table, linkage, line) -> lines`` of ``[mechanism]``, where
            ``line(key, value, note, off=)`` formats one key.
        report: ``linkage -> dict``: ``vsensor check``'s figures of the linkage (``linkage``,
            a one-line description; ``lengths_m``, ``masses_kg``; optionally
            ``inertias_kg_m2`` and ``transmission_angle_deg``).
        default: the ``[mechanism]`` table ``vsensor init --type`` writes.
        mass_notes: what the mass keys hold (``masses``, ``inertias``, ``com_fractions``) when
            the table takes them or ``[mechanism.bars]`` (the writer adds those lines), or
            None.
    """

    type: str
    read: Callable[[Reader, dict[str, Any]], dict[str, Any]]
    build: Callable[[Reader, dict[str, Any]], Any]
    toml: Callable[[dict[str, Any], Any, Any], list[str]]
    report: Callable[[Any], dict[str, Any]]
    default: Mapping[str, Any] = field(default_factory=dict)
    mass_notes: Mapping[str, str] | None = None


_SECTIONS: dict[str, MechanismSection] = {}


def register_mechanism_section(section: MechanismSection) -> MechanismSection:
    """Make machine files read and write ``section.type`` with ``section``."""
    if section.type in _SECTIONS and _SECTIONS[section.type] is not section:
        raise ValueError(f"a machine-file section for {section.type!r} is already registered")
    _SECTIONS[section.type] = section
    return section


def mechanism_section(kind: str, *, reader: Reader | None = None) -> MechanismSection:
    """The section of linkage type ``kind``: its own, or :func:`generic_section` for a
    registered linkage without one.

    Raises:
        MachineFileError: (through ``reader``) or ValueError, for a type that is not a
            registered linkage.
    """
    section = _SECTIONS.get(kind)
    if section is not None:
        return section
    if kind in linkage_types():
        return generic_section(kind)
    allowed = " or ".join(f'"{t}"' for t in linkage_types())
    if reader is not None:
        raise reader.fail("mechanism.type", f"{kind!r}; allowed: {allowed}")
    raise ValueError(f"linkage type {kind!r} is not registered; allowed: {allowed}")


def generic_section(kind: str) -> MechanismSection:
    """``[mechanism]`` as the linkage's own ``to_dict()``: the keys its ``from_dict`` takes,
    SI units, defaults from its constructor."""

    def read(r: Reader, table: dict[str, Any]) -> dict[str, Any]:
        return _to_json(build(r, table).to_dict())

    def build(r: Reader, table: dict[str, Any]) -> Any:
        try:
            return linkage_from_dict({**table, "type": kind})
        except (TypeError, ValueError) as exc:
            raise r.fail("mechanism", f"{exc}; allowed: the keys of its to_dict()") from None

    def toml(m: dict[str, Any], mech: Any, line: Any) -> list[str]:
        return ["[mechanism]", *(line(k, v) for k, v in m.items())]

    def report(mech: Any) -> dict[str, Any]:
        d = mech.to_dict()
        lengths = {k: v for k, v in d.items() if k.endswith("length") and _is_number(v)}
        masses = {str(i): m for i, m in enumerate(d.get("masses", []))}
        masses.update({k: v for k, v in d.items() if k.endswith("mass") and _is_number(v)})
        return {"linkage": kind, "lengths_m": lengths, "masses_kg": masses}

    return MechanismSection(kind, read, build, toml, report)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _to_json(value: Any) -> Any:
    """Tuples as lists, recursively (TOML and JSON values)."""
    if isinstance(value, Mapping):
        return {k: _to_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_to_json(v) for v in value]
    return value
