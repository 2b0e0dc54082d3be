"""The field checks every mechanism dataclass shares: numbers and float tuples normalised in
``__post_init__`` (so the frozen value stays hashable and comparable), lengths positive, body
masses and inertias positive, fractions and gravity finite. The errors name the field (and the
body) and what is allowed."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["check_bodies", "check_finite", "check_lengths", "normalise_fields"]


def normalise_fields(obj: Any, sequences: dict[str, int], numbers: tuple[str, ...]) -> None:
    """Set each of ``sequences`` (name -> size) to a tuple of that many floats and each of
    ``numbers`` to a float, on the frozen dataclass ``obj``."""
    for name, size in sequences.items():
        value = getattr(obj, name)
        try:
            items = tuple(float(v) for v in value)
        except TypeError as exc:
            raise ValueError(f"{name}={value!r} must be a sequence of {size} numbers") from exc
        if len(items) != size:
            raise ValueError(f"{name}={value!r} must have {size} entries, got {len(items)}")
        object.__setattr__(obj, name, items)
    for name in numbers:
        try:
            object.__setattr__(obj, name, float(getattr(obj, name)))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name}={getattr(obj, name)!r} must be a number") from exc


def check_lengths(obj: Any, names: tuple[str, ...]) -> None:
    """Each of ``names`` a positive, finite length [m]."""
    for name in names:
        value = getattr(obj, name)
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name}={value!r} m must be a positive finite length")


def check_bodies(obj: Any, bodies: tuple[str, ...], fields: dict[str, str]) -> None:
    """Each entry of each of ``fields`` (name -> unit), one per body, positive and finite."""
    for name, unit in fields.items():
        for body, value in zip(bodies, getattr(obj, name)):
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name}[{body}]={value!r} must be positive and finite ({unit})")


def check_finite(obj: Any, bodies: tuple[str, ...], fractions: str = "com_fractions") -> None:
    """The centre-of-mass fractions (one per body) and gravity finite."""
    for body, value in zip(bodies, getattr(obj, fractions)):
        if not math.isfinite(value):
            raise ValueError(f"{fractions}[{body}]={value!r} must be finite")
    if not all(math.isfinite(g) for g in obj.gravity):
        raise ValueError(f"gravity={obj.gravity!r} must be finite")
