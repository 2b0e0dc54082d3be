"""The zoo's one-file checkpoint format: writing, safe reading, checks and upgrades.

This module knows the file format only; it imports nothing else from the zoo, so the module
graph stays acyclic (``checkpoint`` <- ``base`` <- ``models``). Models write themselves with
:meth:`zoo.ZooRegressor.save`; :func:`zoo.load` (in :mod:`zoo.models`, next to the registry that
maps the stored name to a class) reads them back.

The file is a ``torch.save`` zip holding only tensors and plain containers (dict, list, str,
int, float, bool, None), Lightning-style::

    {"format": "fourbarvision-zoo", "format_version": 2,
     "model": "gru", "params": {...constructor args...},
     "fit_mode": "windows" | "sequences",
     "window": 30, "n_features": 4,
     "state_dict": {...weights...},
     "x_scaler": {"min": tensor, "range": tensor}, "y_scaler": {...},
     "history": {...}, "best_val_loss": float,
     "versions": {"fourbarvision": ..., "torch": ..., "numpy": ..., "python": ...}}

Version history: 1 had no ``fit_mode`` (every model was trained on windows); 2 adds it for
models trained on whole runs (:meth:`zoo.models.GRURegressor.fit_sequences`). Version 1 files
are upgraded on reading.

Loading uses ``torch.load(weights_only=True)``: the unpickler only rebuilds those types, so a
file carrying other Python objects (e.g. a pickle whose ``__reduce__`` calls ``os.system``) is
refused with a ``ValueError`` before anything in it runs. Weights or scalers holding NaN/inf (a
diverged training) are refused too, at saving and at loading: such a model predicts all-NaN.
"""

from __future__ import annotations

import os
import pickle
import platform
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from zoo._files import replace_on_success

__all__ = [
    "FIT_MODES",
    "FORMAT",
    "FORMAT_VERSION",
    "build_checkpoint",
    "check_finite_tensors",
    "read_checkpoint",
    "validate_checkpoint",
    "write_checkpoint",
]

FORMAT = "fourbarvision-zoo"
FORMAT_VERSION = 2
#: How a model was trained: on windows ``(batch, window, features)`` or on whole runs.
FIT_MODES = ("windows", "sequences")

_REQUIRED = ("model", "params", "window", "n_features", "state_dict", "x_scaler", "y_scaler")
#: Entries holding tensors that must all be finite for the model to predict anything.
_TENSOR_ENTRIES = ("state_dict", "x_scaler", "y_scaler")


def _versions() -> dict[str, str]:
    try:
        from importlib.metadata import version

        fbv = version("fourbarvision")
    except Exception:  # not installed (running from a source tree)
        fbv = "unknown"
    return {
        # str(): torch.__version__ is a TorchVersion, which weights_only loading rejects
        "fourbarvision": str(fbv),
        "torch": str(torch.__version__),
        "numpy": str(np.__version__),
        "python": platform.python_version(),
    }


def _primitive(name: str, value: Any) -> Any:
    """Hyperparameters as plain Python values (numpy scalars from Optuna become int/float)."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value)
    if isinstance(value, list | tuple):
        return [_primitive(name, v) for v in value]
    raise ValueError(f"hyperparameter {name}={value!r} cannot be stored (not a plain value)")


def _history(history: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in history.items():
        if isinstance(v, list):
            out[k] = [float(x) for x in v]
        elif isinstance(v, str):
            out[k] = v
        else:
            out[k] = int(v) if isinstance(v, int | np.integer) else float(v)
    return out


def check_finite_tensors(payload: Mapping[str, Any], source: str) -> None:
    """Raise a one-line ``ValueError`` naming ``source`` and the first tensor with NaN/inf."""
    for entry in _TENSOR_ENTRIES:
        tensors = payload.get(entry)
        if not isinstance(tensors, Mapping):
            continue
        for key, value in tensors.items():
            if not isinstance(value, torch.Tensor) or not value.is_floating_point():
                continue
            bad = int((~torch.isfinite(value)).sum())
            if bad:
                raise ValueError(
                    f"{source}: tensor {entry}.{key} has {bad} NaN/inf value(s) of "
                    f"{value.numel()}; this model would predict NaN (diverged training?)"
                )


def build_checkpoint(payload: Mapping[str, Any], *, source: str = "the checkpoint") -> dict:
    """The complete checkpoint dict of ``payload`` (what :func:`write_checkpoint` writes; a
    sensor file embeds it): the entries of the module docstring with ``format``,
    ``format_version`` and ``versions`` added. Hyperparameters must be plain values; weights
    and scalers must be finite (``source`` names the checkpoint in the error)."""
    missing = [k for k in _REQUIRED if k not in payload]
    if missing:
        raise ValueError(f"checkpoint payload is missing entries: {', '.join(missing)}")
    fit_mode = payload.get("fit_mode", "windows")
    if fit_mode not in FIT_MODES:
        raise ValueError(f"fit_mode={fit_mode!r}; allowed: {', '.join(FIT_MODES)}")
    full = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        **payload,
        "fit_mode": fit_mode,
        "params": {k: _primitive(k, v) for k, v in payload["params"].items()},
        "history": _history(payload.get("history", {})),
        "versions": _versions(),
    }
    check_finite_tensors(full, f"refused to save {source}")
    return full


def write_checkpoint(path: str | os.PathLike, payload: Mapping[str, Any]) -> Path:
    """Write one checkpoint (:func:`build_checkpoint` of ``payload``) atomically; returns the
    path."""
    path = Path(path)
    full = build_checkpoint(payload, source=repr(str(path)))
    path.parent.mkdir(parents=True, exist_ok=True)
    # write-then-rename: a crash never leaves a half-written model under the final name
    with replace_on_success(path) as (tmp,):
        try:
            torch.save(full, tmp)
        except RuntimeError as exc:  # torch's writer names no errno: a full disk, a limit
            raise OSError(
                f"cannot write {str(path)!r}: {str(exc).splitlines()[0]} (is the disk full, or "
                "a file-size limit set?); nothing was written"
            ) from None
    return path


def _unpickler_reason(exc: BaseException) -> str:
    """The informative line of torch's long weights_only error message."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    for ln in lines:
        if "GLOBAL" in ln or "Unsupported" in ln:
            return ln.removeprefix("WeightsUnpickler error:").strip()
    return lines[-1] if lines else type(exc).__name__


def _torch_load(path: Path) -> Any:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        reason = _unpickler_reason(exc)
        if "GLOBAL" in reason:
            # The file asks the unpickler to import and call something: never in a zoo file.
            raise ValueError(
                f"refused to load {str(path)!r}: it references Python objects other than "
                "tensors and plain containers, which a zoo model file never does; it may be "
                f"malicious. Safe loader (weights_only=True): {reason}"
            ) from exc
        raise ValueError(
            f"{str(path)!r} is not a readable zoo model file (corrupt, truncated or not a torch "
            f"checkpoint); safe loader (weights_only=True): {reason}"
        ) from exc
    except (RuntimeError, EOFError, OSError, ValueError, KeyError, IndexError) as exc:
        raise ValueError(
            f"{str(path)!r} is not a readable zoo model file (corrupt, truncated or not a torch "
            f"checkpoint): {type(exc).__name__}: {_unpickler_reason(exc)}"
        ) from exc


def _upgrade(payload: dict[str, Any]) -> dict[str, Any]:
    """Bring an older format version to the current one."""
    if payload["format_version"] == 1:
        payload = {**payload, "format_version": 2, "fit_mode": "windows"}
    return payload


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The checkpoint dict, loaded safely (``weights_only=True``), checked and upgraded.

    Raises ``FileNotFoundError`` for a missing path, ``IsADirectoryError`` for a directory and
    a one-line ``ValueError`` for anything that is not a usable zoo checkpoint: unsafe pickle,
    corrupt or foreign file, newer format, missing entries, NaN/inf weights or scalers.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"model file {str(path)!r} is a directory, not a checkpoint file")
    if not path.is_file():
        raise FileNotFoundError(f"model file {str(path)!r} does not exist")
    return validate_checkpoint(_torch_load(path), source=repr(str(path)))


def validate_checkpoint(payload: Any, *, source: str = "the checkpoint") -> dict[str, Any]:
    """A checkpoint dict (from a file or embedded in a sensor file) checked and upgraded to the
    current format; ``source`` names it in the one-line ``ValueError``."""
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{source} is a torch file but not a zoo model (no format={FORMAT!r})")
    version = payload.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version:
        raise ValueError(f"{source} has an invalid format_version {version!r}")
    if version > FORMAT_VERSION:
        raise ValueError(
            f"{source} has format_version {version!r}; this zoo reads up to "
            f"{FORMAT_VERSION} (upgrade fourbarvision)"
        )
    missing = [k for k in _REQUIRED if k not in payload]
    if missing:
        raise ValueError(f"{source} is missing checkpoint entries: {', '.join(missing)}")
    payload = _upgrade(payload)
    if payload.get("fit_mode") not in FIT_MODES:
        raise ValueError(
            f"{source} has fit_mode {payload.get('fit_mode')!r}; allowed: {', '.join(FIT_MODES)}"
        )
    check_finite_tensors(payload, f"refused to load {source}")
    return payload
