"""Export a learned sensor for deployment: one ONNX or TorchScript file, outputs in newtons.

A zoo regressor's torch network maps *scaled* windows to *scaled* forces; the min-max scalers
live beside it (``x_scaler_``, ``y_scaler_``). Tracing the network alone therefore gives the
wrong units (about -0.35 instead of -4.19 N). :func:`export_sensor` folds both scalers into the
exported graph::

    forces [N] (batch, 4) = net((points_mm - x_min) / x_range) * y_range + y_min

with ``points_mm`` the windows ``(batch, window, 4)`` float32 of ``[x1, y1, x2, y2]`` mm (P1,
P2 relative to P0, x right, y up), oldest frame first, and the forces float64 (as
:meth:`~vsensor_env.sensors.pipeline.SensorPipeline.predict` gives them; the scaling back to
newtons is done in float64 as there). The estimate at frame k is the window of frames
``k - window + 1 .. k``; a window holding a lost marker has no estimate (the pipeline gives
NaN; the exported graph takes finite input only).

What cannot be one network is refused with the reason: physics sensors are numpy code that
needs no export (``--format json`` writes their configuration), a sensor that self-calibrates
each run refits a map at run time, a recurrent sensor that carries its state needs a loop.
``--format json`` writes :meth:`~SensorPipeline.to_dict` for any sensor.

The ONNX file's metadata (``metadata_props``) and the TorchScript file's extra file
``sensor.json`` hold the sensor's name, window, frame rate, mechanism and the input/output
conventions.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env._files import replace_on_success
from vsensor_env.sensors.pipeline import SensorPipeline

__all__ = ["EXPORT_FORMATS", "export_sensor", "exportable_problem", "window_stack"]

#: Formats of :func:`export_sensor`.
EXPORT_FORMATS = ("onnx", "torchscript", "json")
_INPUT = "points_mm"
_OUTPUT = "forces_N"


def exportable_problem(sensor: SensorPipeline) -> str | None:
    """Why ``sensor`` cannot be exported as one network (None: it can)."""
    est = sensor.estimator
    if sensor.kind != "learned" or est.type_name != "zoo":
        what = "a physics" if sensor.kind == "physics" else f"a {sensor.kind}"
        if sensor.kind == "learned":  # e.g. structured: a Kalman filter plus a network
            what = f"a hybrid ({type(est).__name__}: numpy filtering around a network)"
        return (
            f"sensor {sensor.name!r} is {what} sensor: plain numpy code that runs as it is "
            "and needs no network export; --format json writes its configuration"
        )
    if sensor.steps:
        return (
            f"sensor {sensor.name!r} self-calibrates each run ({sensor.steps[0]!r}): a map "
            "refitted at run time that no fixed network holds; export a sensor trained on "
            "points as measured (vsensor train --preprocess none), or --format json"
        )
    if est.mode != "window":
        return (
            f"sensor {sensor.name!r} carries a recurrent state from frame to frame "
            f"(mode={est.mode!r}); only window sensors export as one network (--format json "
            "writes its configuration)"
        )
    return None


def _metadata(sensor: SensorPipeline) -> dict[str, Any]:
    return {
        "sensor": sensor.name,
        "description": sensor.description,
        "frame_rate_hz": sensor.frame_rate,
        "window": sensor.window,
        "mechanism": sensor.mechanism.to_dict(),
        "input": f"{_INPUT}: (batch, {sensor.window}, 4) float32 [x1, y1, x2, y2] mm of P1, P2 "
        "relative to P0 (x right, y up), oldest frame first, finite",
        "output": f"{_OUTPUT}: (batch, 4) float64 [F_xA, F_yA, F_xB, F_yB] N, the ground "
        "reactions at each window's last frame",
    }


def _folded_module(sensor: SensorPipeline):
    """The regressor's network with its scalers folded in (module docstring)."""
    import copy

    import torch

    reg = sensor.estimator.regressor
    net = copy.deepcopy(reg.module_).eval().float().requires_grad_(False)

    class ForcesInNewtons(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net
            # The same float32 input scaling and float64 output scaling as predict_one.
            self.register_buffer("x_min", torch.tensor(reg.x_scaler_.min_, dtype=torch.float32))
            inv = (1.0 / reg.x_scaler_.range_).astype(np.float32)
            self.register_buffer("x_inv", torch.tensor(inv))
            self.register_buffer("y_min", torch.tensor(reg.y_scaler_.min_, dtype=torch.float64))
            self.register_buffer("y_range", torch.tensor(reg.y_scaler_.range_, dtype=torch.float64))

        def forward(self, points_mm: torch.Tensor) -> torch.Tensor:
            scaled = (points_mm - self.x_min) * self.x_inv
            return self.net(scaled).double() * self.y_range + self.y_min

    return ForcesInNewtons().eval()


def export_sensor(sensor: SensorPipeline, out: str | Path, *, format: str = "onnx") -> Path:
    """Write ``sensor`` to ``out`` as ``format`` (:data:`EXPORT_FORMATS`; module docstring),
    atomically; returns the path. Raises ``ValueError`` naming why a sensor cannot be
    exported as a network."""
    if format not in EXPORT_FORMATS:
        raise ValueError(f"format={format!r} must be one of {EXPORT_FORMATS}")
    out = Path(out)
    if format == "json":
        with replace_on_success(out) as (tmp,):
            tmp.write_text(json.dumps(sensor.to_dict(), indent=2, default=str))
        return out
    problem = exportable_problem(sensor)
    if problem is not None:
        raise ValueError(problem)
    import torch

    module = _folded_module(sensor)
    example = torch.zeros((1, sensor.window, 4), dtype=torch.float32)
    meta = _metadata(sensor)
    with replace_on_success(out) as (tmp,), torch.inference_mode(False), torch.no_grad():
        if format == "torchscript":
            with warnings.catch_warnings():  # torch.jit announces torch.export as successor
                warnings.simplefilter("ignore", DeprecationWarning)
                traced = torch.jit.trace(module, example)
                torch.jit.save(traced, str(tmp), _extra_files={"sensor.json": json.dumps(meta)})
        else:
            _export_onnx(module, example, tmp, meta)
    return out


def _export_onnx(module, example, path: Path, meta: dict[str, Any]) -> None:
    import onnx
    import torch

    with warnings.catch_warnings():  # the TorchScript-based exporter announces its successor
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            (example,),
            str(path),
            input_names=[_INPUT],
            output_names=[_OUTPUT],
            dynamic_axes={_INPUT: {0: "batch"}, _OUTPUT: {0: "batch"}},
            opset_version=17,
            dynamo=False,  # a plain feed-forward graph; no onnxscript needed
        )
    model = onnx.load(str(path))
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key = key
        entry.value = value if isinstance(value, str) else json.dumps(value)
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def window_stack(points_mm: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """``(windows (m, window, 4) float32, last frame index (m,))`` of every full window of
    finite frames of one run: what the exported graph takes, frame for frame as the sensor."""
    pts = np.asarray(points_mm, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"points_mm must have shape (n, 4), got {pts.shape}")
    n = pts.shape[0]
    if n < window:
        return np.zeros((0, window, 4), np.float32), np.zeros(0, int)
    finite = np.isfinite(pts).all(axis=1)
    full = np.convolve(finite.astype(np.int64), np.ones(window, np.int64), mode="valid") == window
    ends = np.arange(window - 1, n)[full]
    return pts[ends[:, None] + np.arange(1 - window, 1)], ends
