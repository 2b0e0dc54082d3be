"""Optional dependency groups (pyproject's extras) and the one-line error that names the
extra to install when a feature needs what the core install leaves out.

The core (``pip install fourbarvision``) simulates, renders, tracks and runs the physics
sensors (``kalman``, ``multibody``, ...); learned sensors and the zoo need ``[learned]``
(torch), ``vsensor tune`` needs ``[tune]`` (optuna), the stable-baselines3 adapter ``[rl]``.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["EXTRAS", "missing_extra_message", "require_extra"]

#: top-level module -> the extra that installs it
EXTRAS: dict[str, str] = {
    "torch": "learned",
    "optuna": "tune",
    "stable_baselines3": "rl",
    "paho": "live",
    "onnx": "export",
    "onnxruntime": "export",
    "optuna_dashboard": "dashboard",
    "pygame": "render",
    "moviepy": "render",
}


def missing_extra_message(exc: ModuleNotFoundError, what: str = "this") -> str | None:
    """The one-line message for a missing optional module, or None if ``exc`` is not one."""
    if "pip install 'fourbarvision[" in str(exc):
        return str(exc)
    top = (exc.name or "").split(".")[0]
    extra = EXTRAS.get(top)
    if extra is None:
        return None
    return f"{what} needs {top}, which is not installed: pip install 'fourbarvision[{extra}]'"


def require_extra(module: str, *, what: str) -> ModuleType:
    """``import module``, or a ModuleNotFoundError whose message names the extra."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        message = missing_extra_message(exc, what)
        if message is None or (exc.name or "").split(".")[0] != module.split(".")[0]:
            raise
        raise ModuleNotFoundError(message, name=exc.name) from None
