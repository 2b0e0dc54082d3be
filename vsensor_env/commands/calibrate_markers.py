"""``vsensor calibrate-markers``: learn the markers' colours from a short clip of the machine.

Runs the footage tracker (:class:`~vsensor_env.vision.tracking.FootageTracker`) over the first
``--max-frames`` frames of CLIP (a few seconds of the machine running, in the light and with
the camera it will be filmed with) and writes what it learnt, each marker's hue, hue gate and
chroma floor, to a marker-model JSON file that ``vsensor track --marker-model`` starts from.
A marker located on fewer than 90 % of the frames is refused (check the colours and the
light). Example::

    vsensor calibrate-markers calibration.mp4 --machine machine.toml --out markers.json
    vsensor track run.mp4 --sensor kalman --machine machine.toml --marker-model markers.json \\
        --out forces.csv
"""

from __future__ import annotations

import argparse
import json

from vsensor_env.commands._io import add_quiet_argument
from vsensor_env.commands._machine import add_machine_argument, machine_from_args

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate-markers",
        help="learn the markers' colours from a short clip into a marker-model file",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("clip", help="video of the machine running (a few seconds)")
    p.add_argument("--out", required=True, help="marker-model JSON file to write")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.add_argument(
        "--marker-colors", default=None,
        help="P0,P1,P2 nominal colours (default: the machine's, else red,green,blue)",
    )  # fmt: skip
    p.add_argument("--max-frames", type=int, default=120, help="frames to learn from")
    add_machine_argument(p)
    add_quiet_argument(p)


def run(args: argparse.Namespace) -> int:
    from vsensor_env._files import replace_on_success
    from vsensor_env.apps.video import calibrate_markers
    from vsensor_env.commands._io import check_output

    check_output(args.out, force=args.force, inputs={"clip": args.clip})
    model = calibrate_markers(
        args.clip,
        marker_colors=args.marker_colors,
        machine=machine_from_args(args),
        max_frames=args.max_frames,
        progress=not args.quiet,
    )
    with replace_on_success(args.out) as (tmp,):
        tmp.write_text(json.dumps(model, indent=2))
    hues = ", ".join(f"{k} {v['hue_deg']:g} deg +-{v['hue_tol_deg']:g}"
                     for k, v in model["markers"].items())  # fmt: skip
    print(f"wrote {args.out}: {hues} (from {model['frames']} frames)")
    return 0
