"""``vsensor render``: write a video of the env plus its ground truth (see vsensor_env.apps.video),
or, with ``--checkerboard``, checkerboard views for ``vsensor calibrate-camera``.

Examples::

    vsensor render --out demo.mp4 --seconds 10
    vsensor render --machine machine.toml --out test.mp4 --seconds 20      # your machine
    vsensor render --out phone.mp4 --seconds 10 --imaging phone            # real-camera effects
    vsensor render --out rs.mp4 --seconds 10 --imaging readout_s=0.03      # rolling shutter
    vsensor render --machine machine.toml --checkerboard --out board/      # 20 PNG views
"""

from __future__ import annotations

import argparse

from vsensor_env.commands._io import add_deprecated_alias, add_quiet_argument
from vsensor_env.commands._machine import add_machine_argument, machine_from_args

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render",
        help="write an mp4 video of the linkage and a ground-truth CSV (or checkerboard views)",
        description=(
            "Run FourBarVision-v0 along a crank-speed law (a seeded random multi-sine) and write "
            "OUT (mp4v), OUT_truth.csv (time, true reactions, crank state, true marker px) and "
            "OUT_meta.json (camera, law, mechanism). Existing files are kept unless --force; an "
            "interrupted render leaves none of the three behind. With --machine, the video shows "
            "that machine through its camera and lens. With --checkerboard, write checkerboard "
            "views for vsensor calibrate-camera instead (OUT: a video, one view per frame, or a "
            "folder of PNG images)."
        ),
        epilog=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", required=True, help="video path (demo.mp4), or a folder for boards")
    p.add_argument("--seconds", type=float, default=None, help="duration [s] (not for boards)")
    p.add_argument(
        "--uncertainty",
        choices=("none", "paper", "paper_test"),
        default="none",
        help="camera pose: Table 1 (none), a Table 3 draw (paper) or Table 5 (paper_test)",
    )
    p.add_argument(
        "--camera",
        choices=("orthographic", "pinhole"),
        default=None,
        help="projection model (default orthographic; pinhole: perspective, same pose)",
    )
    p.add_argument("--focal-length-px", type=float, default=None, help="pinhole focal length [px]")
    p.add_argument("--width", type=int, default=None, help="[px] (default 2240)")
    p.add_argument("--height", type=int, default=None, help="[px] (default 1200)")
    p.add_argument(
        "--frame-rate", dest="frame_rate", type=float, default=None,
        help="frame rate [Hz] (default 60)",
    )  # fmt: skip
    add_deprecated_alias(p, "--fps", "--frame-rate", type=float)
    p.add_argument("--seed", type=int, default=0, help="seeds the law, start angle and pose")
    p.add_argument(
        "--marker-colors",
        default=None,
        help="P0,P1,P2 marker colours: names or #RRGGBB, saturated (default red,green,blue)",
    )
    p.add_argument(
        "--imaging",
        default=None,
        metavar="SPEC",
        help="what a real camera adds, seeded by --seed: key=value pairs, e.g. "
        "'background=coffee,gradient=0.3,noise=3,jpeg_quality=30', or a preset ('phone'); "
        "keys and units in docs/imaging.md (default: ideal frames)",
    )
    p.add_argument(
        "--marker-type",
        choices=("color", "aruco"),
        default=None,
        help="colour discs (default) or printed ArUco markers (DICT_4X4_50, ids 0, 1, 2, "
        "30 mm; other dictionaries, sizes and ids: the machine file's [markers])",
    )
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    add_machine_argument(p)
    add_quiet_argument(p)
    board = p.add_argument_group("checkerboard views (--checkerboard)")
    board.add_argument(
        "--checkerboard", action="store_true", help="render checkerboard views instead"
    )
    board.add_argument("--views", type=int, default=20, help="board poses (default 20)")
    board.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    board.add_argument(
        "--square-mm", type=float, default=None,
        help="square size [mm] (default: the board about 40 %% of the view wide)",
    )  # fmt: skip


def _checkerboard(args: argparse.Namespace, machine) -> int:
    from pathlib import Path

    from vsensor_env.apps.calibration import default_board, render_checkerboard
    from vsensor_env.vision.camera import make_camera
    from vsensor_env.vision.checkerboard import board_from_spec

    if args.seconds is not None:
        raise ValueError("--seconds is for videos of the linkage, not for --checkerboard")
    out = Path(args.out)
    if out.exists() and not args.force and (out.is_file() or any(out.iterdir())):
        raise ValueError(f"{str(out)!r} exists; pass --force to overwrite it")
    if machine is not None:
        camera, fps = machine.camera(), machine.frame_rate
    else:
        camera = make_camera(
            args.camera or "orthographic", width=args.width or 2240, height=args.height or 1200,
            focal_px=args.focal_length_px,
        )  # fmt: skip
        fps = args.frame_rate or 30.0
    board = board_from_spec(args.board, args.square_mm)
    if args.square_mm is None and hasattr(camera, "focal_px"):
        board = default_board(camera, board.cols, board.rows)
    report = render_checkerboard(
        out, camera, board=board, views=args.views, seed=args.seed, fps=fps,
        progress=not args.quiet,
    )  # fmt: skip
    b = report.board
    print(
        f"wrote {report.out}: {report.views} views of a {b.cols} x {b.rows} board of "
        f"{b.square_mm:g} mm squares in {report.wall_s:.1f} s; true camera: {report.meta_json}"
    )
    print(
        f"calibrate with: vsensor calibrate-camera {report.out} --board {b.cols}x{b.rows} "
        f"--square-mm {b.square_mm:g} --machine MACHINE.toml"
    )
    return 0


def run(args: argparse.Namespace) -> int:
    from vsensor_env.apps.video import render_video, truth_paths
    from vsensor_env.commands._io import VIDEO_SUFFIXES, check_output, check_suffix

    machine = machine_from_args(args)
    if args.checkerboard:
        return _checkerboard(args, machine)
    if args.seconds is None:
        raise ValueError("--seconds is required (the video's duration)")
    check_suffix(args.out, VIDEO_SUFFIXES, flag="--out", what="the video (mp4v)")
    # The video and its two companions, before the work, not after it.
    for path in (args.out, *truth_paths(args.out)):
        check_output(path, force=args.force, inputs={"--machine": args.machine})
    report = render_video(
        args.out,
        args.seconds,
        uncertainty=args.uncertainty,
        camera=args.camera,
        focal_length_px=args.focal_length_px,
        width=args.width,
        height=args.height,
        frame_rate=args.frame_rate,
        seed=args.seed,
        marker_colors=args.marker_colors,
        machine=machine,
        imaging=args.imaging,
        fiducials=args.marker_type,
        overwrite=args.force,  # checked again at commit time: another run's is never replaced
        progress=not args.quiet,
    )
    print(
        f"wrote {report.video} ({report.n_frames} frames, {report.width}x{report.height} px, "
        f"{report.fps:g} fps, {report.camera_model} camera) in {report.wall_s:.1f} s"
    )
    print(f"ground truth: {report.truth_csv}; metadata: {report.meta_json}")
    return 0
