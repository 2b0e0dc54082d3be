"""Specs of the uncertainty sources: how one deviation is drawn.

Every source takes a *spec*: ``Gaussian(std, mean=0.0)``, ``Fixed(value)``, or ``None`` /
``"off"``. A bare number is read as ``Gaussian(std=number)``. Units are those of the source
(mm, deg or px, as in the paper's tables). Specs turn standard-normal draws into values
(:meth:`Gaussian.from_normal`), so that a source draws the same normals whatever its spec.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Fixed", "Gaussian", "Spec", "SpecLike", "as_spec", "spec_to_dict"]


@dataclass(frozen=True)
class Gaussian:
    """A normal distribution ``N(mean, std^2)`` in the source's unit (mm, deg or px)."""

    std: float
    mean: float = 0.0

    def __post_init__(self) -> None:
        for name in ("std", "mean"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.number):
                raise ValueError(f"Gaussian {name}={value!r} must be a number")
            if not math.isfinite(value):
                raise ValueError(f"Gaussian {name}={value!r} must be finite")
            object.__setattr__(self, name, float(value))
        if self.std < 0:
            raise ValueError(f"Gaussian std={self.std!r} must be >= 0")

    def from_normal(self, z: Any) -> Any:
        """The value for standard-normal draw(s) ``z``."""
        return self.mean + self.std * z

    @property
    def is_random(self) -> bool:
        return self.std > 0

    def to_dict(self) -> dict[str, Any]:
        return {"type": "gaussian", "std": self.std, "mean": self.mean}


@dataclass(frozen=True)
class Fixed:
    """A fixed deviation in the source's unit (for instance a Table 5 value)."""

    value: float

    def __post_init__(self) -> None:
        value = self.value
        if isinstance(value, bool) or not isinstance(value, int | float | np.number):
            raise ValueError(f"Fixed value={value!r} must be a number")
        if not math.isfinite(value):
            raise ValueError(f"Fixed value={value!r} must be finite")
        object.__setattr__(self, "value", float(value))

    def from_normal(self, z: Any) -> Any:
        return np.full(np.shape(z), self.value) if np.ndim(z) else self.value

    @property
    def is_random(self) -> bool:
        return False

    def to_dict(self) -> dict[str, Any]:
        return {"type": "fixed", "value": self.value}


Spec = Gaussian | Fixed | None
SpecLike = Gaussian | Fixed | float | int | str | Mapping[str, Any] | None


def as_spec(value: SpecLike, name: str = "spec") -> Spec:
    """Normalise a spec: a number is a Gaussian std; ``None``/``"off"`` is off.

    Also accepts the dicts of ``Gaussian.to_dict()`` / ``Fixed.to_dict()`` (as stored in
    dataset metadata) and ``{"type": "off"}``.
    """
    if value is None or (isinstance(value, str) and value == "off"):
        return None
    if isinstance(value, Gaussian | Fixed):
        return value
    if isinstance(value, Mapping):
        kind = value.get("type")
        rest = {k: v for k, v in value.items() if k != "type"}
        try:
            if kind == "gaussian":
                return Gaussian(**rest)
            if kind == "fixed":
                return Fixed(**rest)
        except TypeError as exc:
            raise ValueError(f"{name}={dict(value)!r}: {exc}") from exc
        if kind == "off":
            return None
        raise ValueError(f"{name}={dict(value)!r}: type must be 'gaussian', 'fixed' or 'off'")
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ValueError(
            f"{name}={value!r} must be Gaussian(std), Fixed(value), a number (the std of a "
            "Gaussian), None or 'off'"
        )
    try:
        return Gaussian(std=float(value))
    except ValueError as exc:
        raise ValueError(f"{name}={value!r}: {exc}") from exc


def spec_to_dict(spec: Spec) -> dict[str, Any]:
    return {"type": "off"} if spec is None else spec.to_dict()


def _apply(spec: Spec, z: Any) -> Any:
    if spec is None:
        return np.zeros(np.shape(z)) if np.ndim(z) else 0.0
    return spec.from_normal(z)
