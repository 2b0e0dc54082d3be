"""``vsensor check``: validate a machine file and say what it describes.

Prints the linkage's Grashof class and transmission angle, the crank-speed range and how far
the crank turns per frame, the ground reactions at 2 rev/s (peaks over a revolution, from the
closed-form inverse dynamics), the camera's mm/px and where the linkage lies in the frame, and
writes a preview PNG (one frame as the camera sees it, lens included, with the P1 and P2 paths).
Every error names the key and what it allows. Example::

    vsensor check machine.toml                 # preview: machine_preview.png
"""

from __future__ import annotations

import argparse

from vsensor_env.commands._io import add_quiet_argument

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check",
        help="validate a machine file and print what it describes",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("machine_file", nargs="?", metavar="MACHINE", help="machine file (.toml/.json)")
    p.add_argument("--machine", help="the same, as every other command takes it")
    p.add_argument(
        "--preview", default=None,
        help="preview PNG (default: MACHINE_preview.png next to the file, replaced each time)",
    )  # fmt: skip
    p.add_argument("--speed", type=float, default=2.0, help="crank speed [rev/s] of the forces")
    p.add_argument("--json", action="store_true", help="print the figures as JSON instead")
    p.add_argument("--force", action="store_true", help="overwrite an existing --preview file")
    add_quiet_argument(p)


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from vsensor_env.commands._io import IMAGE_SUFFIXES, check_output, check_suffix
    from vsensor_env.machine import Machine, format_report, machine_report, render_preview

    if (args.machine is None) == (args.machine_file is None):
        raise ValueError("give the machine file once: vsensor check FILE or --machine FILE")
    args.machine = args.machine or args.machine_file

    machine = Machine.from_file(args.machine)
    if not (args.speed > 0):
        raise ValueError(f"--speed {args.speed} must be a positive crank speed [rev/s]")
    if args.preview is None:
        path = Path(args.machine)
        preview = path.with_name(path.stem + "_preview.png")  # ours: replaced every check
    else:
        check_suffix(args.preview, IMAGE_SUFFIXES, flag="--preview", what="the preview image")
        preview = check_output(args.preview, force=args.force, inputs={"machine": args.machine})
    report = machine_report(machine, speed_rev_s=args.speed)
    render_preview(machine, preview)
    report["preview"] = str(preview)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print("\n".join(format_report(report)))
        print(f"preview: {preview}")
        print("ok: the machine file is valid")
    return 0
