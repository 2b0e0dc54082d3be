"""One-file model checkpoints: ``save(model, path)`` and ``load(path)``.

The file is a ``torch.save`` zip holding only tensors and plain containers (dict, list, str,
int, float, bool, None), Lightning-style::

    {"format": "fourbarvision-zoo", "format_version": 1,
     "model": "mlp", "params": {...constructor args...},
     "window": 5, "n_features": 4,
     "state_dict": {...weights...},
     "x_scaler": {"min": tensor, "range": tensor}, "y_scaler": {...},
     "history": {...}, "best_val_loss": float,
     "versions": {"fourbarvision": ..., "torch": ..., "numpy": ..., "python": ...}}

Loading uses ``torch.load(weights_only=True)``: the unpickler only rebuilds those types, so a
file carrying other Python objects (e.g. a pickle whose ``__reduce__`` calls ``os.system``) is
refused with a ``ValueError`` before anything in it runs.
"""

from __future__ import annotations

import math
import os
import pickle
import platform
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from zoo.base import MinMaxScaler, ZooRegressor

FORMAT = "fourbarvision-zoo"
FORMAT_VERSION = 1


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


def _history(history: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in history.items():
        if isinstance(v, list):
            out[k] = [float(x) for x in v]
        elif isinstance(v, str):
            out[k] = v
        else:
            out[k] = int(v) if isinstance(v, int | np.integer) else float(v)
    return out


def to_payload(model: ZooRegressor) -> dict[str, Any]:
    """The checkpoint of a fitted ``model`` as a dict of tensors and plain values (what
    :func:`save` writes; a sensor file embeds it)."""
    if not isinstance(model, ZooRegressor):
        raise ValueError(f"expected a zoo model, got {type(model).__name__}")
    model._check_fitted()
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "model": model.name,
        "params": {k: _primitive(k, v) for k, v in model.get_params().items()},
        "window": int(model.window_),
        "n_features": int(model.n_features_),
        "state_dict": {k: v.detach().clone() for k, v in model.module_.state_dict().items()},
        "x_scaler": model.x_scaler_.state_dict(),
        "y_scaler": model.y_scaler_.state_dict(),
        "history": _history(getattr(model, "history_", {})),
        "best_val_loss": float(getattr(model, "best_val_loss_", math.nan)),
        "versions": _versions(),
    }


def save(model: ZooRegressor, path: str | os.PathLike) -> Path:
    """Write ``model`` (fitted) to ``path`` atomically; returns the path."""
    payload = to_payload(model)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # write-then-rename: a crash never leaves a half-written model under the final name
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _unpickler_reason(exc: BaseException) -> str:
    """The informative line of torch's long weights_only error message."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    for ln in lines:
        if "GLOBAL" in ln or "Unsupported" in ln:
            return ln.removeprefix("WeightsUnpickler error:").strip()
    return lines[-1] if lines else type(exc).__name__


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The raw checkpoint dict, loaded safely (``weights_only=True``) and format-checked."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"model file {str(path)!r} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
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
    _check_payload(payload, repr(str(path)))
    return payload


def _check_payload(payload: Any, source: str) -> None:
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{source} is a torch file but not a zoo model (no format={FORMAT!r})")
    version = payload.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise ValueError(
            f"{source} has format_version {version!r}; this zoo reads up to "
            f"{FORMAT_VERSION} (upgrade fourbarvision)"
        )
    required = ("model", "params", "window", "n_features", "state_dict", "x_scaler", "y_scaler")
    missing = [k for k in required if k not in payload]
    if missing:
        raise ValueError(f"{source} is missing checkpoint entries: {', '.join(missing)}")


def load(path: str | os.PathLike) -> ZooRegressor:
    """The fitted model saved in ``path`` (see module docstring for the safety guarantees)."""
    return from_payload(read_checkpoint(path), source=repr(str(path)))


def from_payload(payload: dict[str, Any], *, source: str = "the checkpoint") -> ZooRegressor:
    """The fitted model of a checkpoint dict (:func:`to_payload`); ``source`` names it in
    error messages."""
    from zoo.models import make

    _check_payload(payload, source)
    params = payload["params"]
    if not isinstance(params, dict):
        raise ValueError(f"{source}: 'params' must be a dict, got {type(params).__name__}")
    model = make(payload["model"], **params)
    model._check_params()
    model.window_ = int(payload["window"])
    model.n_features_ = int(payload["n_features"])
    model.x_scaler_ = MinMaxScaler.from_state_dict(payload["x_scaler"])
    model.y_scaler_ = MinMaxScaler.from_state_dict(payload["y_scaler"])
    model.module_ = model._build_module(model.window_, model.n_features_)
    try:
        model.module_.load_state_dict(payload["state_dict"], strict=True)
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise ValueError(
            f"{source}: weights do not fit a {payload['model']!r} with {params}: "
            f"{str(exc).splitlines()[0]}"
        ) from exc
    model.module_.eval()
    model.history_ = dict(payload.get("history", {}))
    model.best_val_loss_ = float(payload.get("best_val_loss", math.nan))
    model.versions_ = dict(payload.get("versions", {}))
    model._fast = None
    return model
