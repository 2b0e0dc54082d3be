"""The linkage protocol: what the rest of the package may ask of a one-degree-of-freedom mechanism.

A mechanism is a frozen dataclass that implements :class:`Linkage` and registers its type tag
with :func:`register_linkage`. Everything outside the mechanism modules (env, camera, measurement
chain, sensors, datasets, benchmark, CLI) talks to a linkage only through this protocol: it never
names crank/coupler/rocker lengths and never assumes the number of forces.

Conventions shared by every implementation:

* The mechanism plane has x to the right and y up; gravity acts along -y by default.
* The crank's ground pivot A is the first marker (``"P0"``) and sits at the origin.
* The crank state is ``(crank_angle [rad], crank_speed [rad/s], crank_acceleration [rad/s^2])``.
* Positions are metres in the mechanism plane, forces newtons (the force the ground exerts on
  the mechanism), torques newton metres.

Adding a mechanism is one new module plus its registration (``docs/architecture.md``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import ModuleType
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "DEFAULT_LINKAGE_TYPE",
    "ClosedFormMethods",
    "Linkage",
    "LinkageDrawing",
    "linkage_drawing",
    "as_linkage",
    "linkage_from_dict",
    "linkage_types",
    "register_linkage",
]

#: Type tag of files written before linkages were tagged (format version 1): a four-bar.
DEFAULT_LINKAGE_TYPE = "four-bar"


@runtime_checkable
class Linkage(Protocol):
    """A planar one-degree-of-freedom mechanism driven at its crank.

    Class attributes:
        type: the type tag written into ``to_dict()["type"]`` (e.g. ``"four-bar"``).
        marker_names: names of the tracked points, in observation order; the first is the
            crank's ground pivot A (``"P0"``).
        fixed_markers: the markers fixed to the ground (they never move on the machine).
        reaction_names: names of the ground reactions, in the order of :meth:`reactions`.
    """

    type: ClassVar[str]
    marker_names: ClassVar[tuple[str, ...]]
    fixed_markers: ClassVar[tuple[str, ...]]
    reaction_names: ClassVar[tuple[str, ...]]

    @property
    def crank_length(self) -> float:
        """A-P1 [m]: the scale of the px -> mm calibration from a revolution."""
        ...

    def joint_positions(self, crank_angle: Any) -> np.ndarray:
        """Marker positions [m] for crank angles of shape S: an array of shape
        ``S + (len(marker_names), 2)``."""
        ...

    def joint_jacobian(self, crank_angle: Any) -> np.ndarray:
        """Derivatives of :meth:`joint_positions` in the crank angle [m/rad], same shape: what a
        state estimator linearises the measurement with."""
        ...

    def reactions(self, crank_angle: Any, crank_speed: Any, crank_acceleration: Any) -> np.ndarray:
        """Ground reactions [N] of shape ``S + (len(reaction_names),)`` by closed-form inverse
        dynamics."""
        ...

    def crank_torque(
        self, crank_angle: Any, crank_speed: Any, crank_acceleration: Any
    ) -> np.ndarray:
        """Drive torque on the crank [N m] of shape S."""
        ...

    def swept_bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` [m] of every point of the mechanism over a
        revolution: what a camera must see."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable SI description with the key ``"type"`` set to :attr:`type`."""
        ...


@dataclass(frozen=True)
class LinkageDrawing:
    """What a renderer draws of a linkage besides its markers, in the mechanism plane [m].

    Points are indices into ``(P0, P1, P2, B)``: the three markers and the second ground
    pivot B (:func:`vsensor_env.vision.camera.second_pivot`; A where there is none).

    Attributes:
        bars: ``(name, i, j)``: a link drawn from point i to point j, in the link colour (a
            renderer's ``front_bar`` names one; it hides the markers it does not carry).
        pivots: points drawn as ground-pivot discs.
        mounts: for each marker, the point its printed fiducial is turned from (the marker
            then lies along the line from that point), or None (not turned).
        guides: fixed segments ``((x0, y0), (x1, y1))`` [m] in the pivot colour (a slider's
            guide), drawn first.
        blocks: ``(i, centre, half_along, half_across)``: a rectangle that moves with point
            i, its half axes measured [m] from ``centre``, a point of the plane where the
            block stands at some instant (the camera's scale there sizes it).
    """

    bars: tuple[tuple[str, int, int], ...]
    pivots: tuple[int, ...] = (0,)
    mounts: tuple[int | None, ...] = (None, 0, 1)
    guides: tuple[tuple[tuple[float, float], tuple[float, float]], ...] = ()
    blocks: tuple[tuple[int, Any, Any, Any], ...] = ()


def linkage_drawing(linkage: Any) -> LinkageDrawing:
    """The linkage's own ``drawing()``, or links between consecutive markers and a pivot
    disc at A for one without."""
    own = getattr(linkage, "drawing", None)
    if own is not None:
        return own()
    names = linkage.marker_names
    bars = tuple((f"{names[i]}-{names[i + 1]}", i, i + 1) for i in range(len(names) - 1))
    return LinkageDrawing(bars)


class ClosedFormMethods:
    """Optional methods of the protocol, taken from a closed-form module: where a mechanism
    provides them (:func:`vsensor_env.physics.joints` and the simulations ask with
    ``getattr``), they replace what the protocol's own methods would derive, with float fast
    paths for per-frame estimators. A mechanism without them still works everywhere.

    ``closed_form`` is the module whose functions take the mechanism first:
    ``inverse_dynamics``, ``ground_reactions``, ``joint_path``, ``crank_equation``,
    ``forward_dynamics`` and ``speed_scales`` (see :mod:`vsensor_env.physics.joints` for
    what each returns).
    """

    closed_form: ClassVar[ModuleType]

    def inverse_dynamics(self, crank_angle, crank_speed=0.0, crank_acceleration=0.0):
        return self.closed_form.inverse_dynamics(self, crank_angle, crank_speed, crank_acceleration)

    def ground_reactions(self, crank_angle, crank_speed=0.0, crank_acceleration=0.0):
        return self.closed_form.ground_reactions(self, crank_angle, crank_speed, crank_acceleration)

    def joint_path(self, crank_angle):
        return self.closed_form.joint_path(self, crank_angle)

    def crank_equation(self, crank_angle, crank_speed=0.0):
        return self.closed_form.crank_equation(self, crank_angle, crank_speed)

    def forward_dynamics(self, crank_angle, crank_speed, torque):
        return self.closed_form.forward_dynamics(self, crank_angle, crank_speed, torque)

    def speed_scales(self) -> tuple[float, float, float]:
        """``(link ratio, least reduced inertia [kg m^2], largest static torque [N m])`` over a
        revolution: what a simulation's substep checks
        (:meth:`vsensor_env.physics.simulation.FrameSimulation.check_speed`)."""
        return self.closed_form.speed_scales(self)


# Filled by each mechanism module's @register_linkage; vsensor_env.physics imports the built-in
# ones, so any import of the package registers them (no function-level import, no cycle).
_REGISTRY: dict[str, type] = {}


def register_linkage(cls: type) -> type:
    """Class decorator: make ``cls`` loadable by :func:`linkage_from_dict` under ``cls.type``."""
    tag = getattr(cls, "type", None)
    if not isinstance(tag, str) or not tag:
        raise ValueError(f"{cls.__name__} needs a non-empty str class attribute 'type'")
    if tag in _REGISTRY and _REGISTRY[tag] is not cls:
        raise ValueError(f"linkage type {tag!r} is already registered by {_REGISTRY[tag]!r}")
    _REGISTRY[tag] = cls
    return cls


def linkage_types() -> tuple[str, ...]:
    """The registered type tags."""
    return tuple(sorted(_REGISTRY))


def linkage_from_dict(data: Mapping[str, Any]) -> Linkage:
    """Rebuild a linkage from its ``to_dict()``; a dict without ``"type"`` (format version 1)
    is a four-bar.

    Raises:
        ValueError: ``data`` is not a mapping, or its type is not registered.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"linkage {data!r} must be a dict (a linkage's to_dict())")
    tag = data.get("type", DEFAULT_LINKAGE_TYPE)
    cls = _REGISTRY.get(tag)
    if cls is None:
        raise ValueError(
            f"unknown linkage type {tag!r}; registered: {', '.join(sorted(_REGISTRY))}"
        )
    body = {k: v for k, v in data.items() if k != "type"}
    return cls.from_dict(body)


def as_linkage(value: Any, *, name: str = "mechanism") -> Linkage:
    """A linkage from itself, its ``to_dict()`` or None (the default four-bar).

    Raises:
        ValueError: naming ``name`` and what is allowed, for anything else.
    """
    if value is None:
        return _REGISTRY[DEFAULT_LINKAGE_TYPE]()
    if isinstance(value, Mapping):
        return linkage_from_dict(value)
    if isinstance(value, Linkage):
        return value
    raise ValueError(
        f"{name}={value!r} must be a linkage ({', '.join(sorted(_REGISTRY))}), its to_dict() "
        "or None (the default four-bar)"
    )
