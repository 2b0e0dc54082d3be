"""``vsensor export``: a learned sensor as one ONNX or TorchScript file (scalers folded in,
outputs in newtons), or any sensor's configuration as JSON (see vsensor_env.sensors.export)."""

from __future__ import annotations

import argparse
from pathlib import Path

from vsensor_env.commands._io import add_quiet_argument

__all__ = [
    "add_parser",
    "run",
]

_SUFFIX = {"onnx": ".onnx", "torchscript": ".torchscript.pt", "json": ".json"}


def add_parser(sub: argparse._SubParsersAction) -> None:
    from vsensor_env.sensors.export import EXPORT_FORMATS

    p = sub.add_parser(
        "export",
        help="export a learned sensor to ONNX or TorchScript (outputs in newtons)",
        description=(
            "Write SENSOR (a sensor file or a built-in name) as one file another runtime can "
            "run: the network with its input and output scalers folded in, taking windows "
            "(batch, window, 4) float32 of [x1, y1, x2, y2] mm and giving the ground reactions "
            "(batch, 4) float64 in N. Physics sensors are numpy code and need no export: "
            "--format json writes the configuration of any sensor."
        ),
    )
    p.add_argument("sensor", help="sensor file, or a built-in name (vsensor sensors)")
    p.add_argument("--format", choices=EXPORT_FORMATS, default="onnx", help="what to write")
    p.add_argument(
        "--out",
        default=None,
        help="file to write (default: the sensor's name with .onnx, .torchscript.pt or .json)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    add_quiet_argument(p)


def run(args: argparse.Namespace) -> int:
    from vsensor_env.commands._io import check_output
    from vsensor_env.sensors.export import export_sensor
    from vsensor_env.sensors.registry import load_sensor

    sensor = load_sensor(args.sensor)
    out = args.out or Path(args.sensor).name.removesuffix(".pt") + _SUFFIX[args.format]
    check_output(out, force=args.force)
    path = export_sensor(sensor, out, format=args.format)
    what = "configuration" if args.format == "json" else f"window {sensor.window} -> forces [N]"
    print(f"{sensor.name}: {args.format} {what}: {path}")
    return 0
