"""``vsensor calibrate-camera``: measure the lens from checkerboard footage into a machine file.

OpenCV's checkerboard calibration (``cv2.findChessboardCorners``, ``cv2.cornerSubPix``,
``cv2.calibrateCamera`` with square pixels and, by default, ``k3 = 0``) on a video or a folder
of images of a flat checkerboard held in several poses in front of the camera. The focal
length, the principal point, the distortion ``k1, k2, p1, p2, k3`` and what was measured go
into the machine file's ``[camera]`` (rewritten as ``vsensor init`` lays it out: comments of
your own are not kept). Examples::

    vsensor calibrate-camera board/ --board 9x6 --square-mm 30 --machine machine.toml
    vsensor calibrate-camera board.mp4 --board 9x6 --square-mm 30 --machine machine.toml \\
        --out calibrated.toml --every 5

``vsensor render --checkerboard --machine machine.toml --out board/`` renders a test set.
"""

from __future__ import annotations

import argparse
import sys

from vsensor_env.commands._io import add_quiet_argument
from vsensor_env.commands._machine import add_machine_argument, machine_from_args

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate-camera",
        help="calibrate the camera's lens from checkerboard footage into the machine file",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("source", help="video, or folder of images, of the checkerboard")
    p.add_argument("--board", required=True, help="inner corners COLSxROWS, e.g. 9x6")
    p.add_argument("--square-mm", type=float, required=True, help="square size [mm]")
    p.add_argument(
        "--out", default=None,
        help="machine file to write (default: the --machine file itself, rewritten)",
    )  # fmt: skip
    p.add_argument("--every", type=int, default=1, help="use every N-th video frame")
    p.add_argument("--k3", action="store_true", help="also estimate k3 (wide-angle lenses)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    add_machine_argument(p)
    add_quiet_argument(p)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vsensor_env.apps.calibration import calibrate_source, calibrated_machine
    from vsensor_env.commands._io import check_output
    from vsensor_env.vision.checkerboard import board_from_spec

    machine = machine_from_args(args)
    if machine is None:
        raise ValueError("--machine FILE is required: the calibration is written into it")
    if args.out is None:
        out = Path(args.machine)  # in place: that is what the command is for
    else:
        out = check_output(args.out, force=args.force, inputs={"source": args.source})
    if not Path(args.source).exists():
        raise FileNotFoundError(f"{args.source!r} does not exist")
    board = board_from_spec(args.board, args.square_mm)
    result = calibrate_source(
        args.source, board, every=args.every, fix_k3=not args.k3,
        log=None if args.quiet else _log,
    )  # fmt: skip
    updated = calibrated_machine(machine, result, board, args.source)
    header = (
        f"Camera calibrated by vsensor calibrate-camera from {args.source}: "
        f"{result.views} views, {result.rms_px:.3f} px RMS reprojection error."
    )
    _write_calibrated(updated, out, source=Path(args.machine), header=header)
    k = ", ".join(f"{n} {v:.5g}" for n, v in result.distortion_dict().items())
    print(
        f"{result.views} views ({len(result.skipped)} without the board); focal "
        f"{result.focal_px:.2f} px, principal point ({result.principal_px[0]:.2f}, "
        f"{result.principal_px[1]:.2f}) px (OpenCV), {k}"
    )
    worst = max(result.view_rms_px)
    print(f"reprojection error {result.rms_px:.4f} px RMS (worst view {worst:.4f} px)")
    print(f"wrote {out}")
    return 0


def _log(msg: str) -> None:
    print(f"[calibrate-camera] {msg}", file=sys.stderr, flush=True)


def _write_calibrated(machine, out, *, source, header: str) -> None:
    """The calibrated machine into ``out``: the user's TOML file edited in place (their
    comments kept) when the input is TOML, else the file written whole."""
    from vsensor_env._files import replace_on_success
    from vsensor_env.machine import write_machine
    from vsensor_env.machine.files import updated_machine_toml

    text = None
    if source.suffix.lower() != ".json" and out.suffix.lower() != ".json":
        keys = {"camera": ("focal_px", "principal_px", "distortion", "calibration")}
        text = updated_machine_toml(
            source.read_text(encoding="utf-8"), machine, keys=keys, header=header
        )
    if text is None:
        write_machine(machine, out, header=header)
        return
    with replace_on_success(out) as (tmp,):
        tmp.write_text(text, encoding="utf-8")
