"""Old module paths and argument names of the first release, kept working with a
``DeprecationWarning`` (:func:`renamed_argument` for arguments).

The package was reorganised so that its folders follow the data path (see
docs/architecture.md). ``import vsensor_env.wrappers`` and ``from vsensor_env.motion import
Steps`` still work: a meta-path finder serves each old name, warns once with the new place,
and resolves attributes from the new modules. Moved-as-a-whole modules are the new module
object itself, so classes and pickles stay identical.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from typing import Any

#: old module -> the new module(s) holding its public names, searched in order.
MOVED: dict[str, tuple[str, ...]] = {
    "vsensor_env.mechanism": ("vsensor_env.physics.mechanism",),
    "vsensor_env.motion": ("vsensor_env.physics.motion",),
    "vsensor_env.dynamics": ("vsensor_env.physics.dynamics",),
    "vsensor_env.simulation": ("vsensor_env.physics.simulation",),
    "vsensor_env.camera": ("vsensor_env.vision.camera",),
    "vsensor_env.render": ("vsensor_env.vision.render",),
    "vsensor_env.tracking": ("vsensor_env.vision.tracking",),
    "vsensor_env.env": ("vsensor_env.envs.fourbar_v0",),
    "vsensor_env.sensor": ("vsensor_env.sensors.online",),
    "vsensor_env.plots": ("vsensor_env.evaluation.plots",),
    "vsensor_env.reproduce": ("vsensor_env.apps.reproduce",),
    "vsensor_env.wrappers": (
        "vsensor_env.envs.wrappers",
        "vsensor_env.envs.paper_v0",
        "vsensor_env.uncertainty.specs",
        "vsensor_env.uncertainty.tables",
        "vsensor_env.uncertainty.sources",
        "vsensor_env.physics.motion",
    ),
    "vsensor_env.rl": ("vsensor_env.envs.speed_tracking_v0", "vsensor_env.apps.rl"),
    "vsensor_env.baselines": (
        "vsensor_env.sensors.multibody",
        "vsensor_env.measurement.self_calibration",
    ),
    "vsensor_env.video": ("vsensor_env.apps.video", "vsensor_env.vision.markers"),
}


def renamed_argument(value: Any, old_value: Any, *, name: str, old_name: str, where: str) -> Any:
    """The value of an argument renamed from ``old_name`` to ``name`` (None: not given): the
    old spelling still works with a ``DeprecationWarning``; giving both is an error."""
    if old_value is None:
        return value
    if value is not None:
        raise ValueError(f"{where}: give {name}= only ({old_name}= is its deprecated old name)")
    warnings.warn(
        f"{where}: {old_name}= is deprecated; use {name}=", DeprecationWarning, stacklevel=3
    )
    return old_value


class _Moved(types.ModuleType):
    """A stand-in for a split module: attributes come from the new modules, in order."""

    def __init__(self, name: str, targets: tuple[str, ...]) -> None:
        super().__init__(name, f"Deprecated: moved to {', '.join(targets)}.")
        self._targets = targets

    def __getattr__(self, attr: str) -> Any:
        for target in self._targets:
            module = importlib.import_module(target)
            if hasattr(module, attr):
                return getattr(module, attr)
        raise AttributeError(
            f"module {self.__name__!r} has no attribute {attr!r} (it moved to "
            f"{', '.join(self._targets)})"
        )

    def __dir__(self) -> list[str]:
        names: set[str] = set()
        for target in self._targets:
            names.update(getattr(importlib.import_module(target), "__all__", ()))
        return sorted(names)

    @property
    def __all__(self) -> list[str]:  # type: ignore[override]
        return self.__dir__()


class _Loader(importlib.abc.Loader):
    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        targets = MOVED[spec.name]
        warnings.warn(
            f"{spec.name} moved to {' and '.join(targets)}; import from there "
            "(the old path will be removed in a later release)",
            DeprecationWarning,
            stacklevel=6,
        )
        if len(targets) == 1:
            return importlib.import_module(targets[0])
        return _Moved(spec.name, targets)

    def exec_module(self, module: types.ModuleType) -> None:
        """Nothing to run: the module is the new one, or a proxy to the new ones."""


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: Any = None, target: Any = None):
        if fullname in MOVED:
            return importlib.machinery.ModuleSpec(fullname, _Loader())
        return None


def install() -> None:
    """Serve the old module paths (idempotent)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())
