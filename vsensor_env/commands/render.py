"""``vsensor render``: write a video of the env plus its ground truth (see vsensor_env.video)."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render",
        help="write an mp4 video of the linkage and a ground-truth CSV",
        description=(
            "Run FourBarVision-v0 along a crank-speed law (a seeded random multi-sine) and write "
            "OUT (mp4v), OUT_truth.csv (time, true reactions, crank state, true marker px) and "
            "OUT_meta.json (camera, law, mechanism). Existing files are kept unless --force; an "
            "interrupted render leaves none of the three behind."
        ),
    )
    p.add_argument("--out", required=True, help="video path, e.g. demo.mp4")
    p.add_argument("--seconds", type=float, required=True, help="duration [s]")
    p.add_argument(
        "--uncertainty",
        choices=("none", "paper", "paper_test"),
        default="none",
        help="camera pose: Table 1 (none), a Table 3 draw (paper) or Table 5 (paper_test)",
    )
    p.add_argument(
        "--camera",
        choices=("orthographic", "pinhole"),
        default="orthographic",
        help="projection model (pinhole: perspective, same pose)",
    )
    p.add_argument("--focal-length-px", type=float, default=None, help="pinhole focal length [px]")
    p.add_argument("--width", type=int, default=2240, help="[px]")
    p.add_argument("--height", type=int, default=1200, help="[px]")
    p.add_argument("--fps", type=float, default=60.0, help="frame rate [Hz]")
    p.add_argument("--seed", type=int, default=0, help="seeds the law, start angle and pose")
    p.add_argument(
        "--marker-colors",
        default=None,
        help="P0,P1,P2 marker colours: names or #RRGGBB, saturated (default red,green,blue)",
    )
    p.add_argument("--force", action="store_true", help="overwrite existing output files")


def run(args: argparse.Namespace) -> int:
    from vsensor_env.apps.video import render_video, truth_paths
    from vsensor_env.commands._io import check_output

    # The video and its two companions, before the work, not after it.
    for path in (args.out, *truth_paths(args.out)):
        check_output(path, force=args.force)
    report = render_video(
        args.out,
        args.seconds,
        uncertainty=args.uncertainty,
        camera=args.camera,
        focal_length_px=args.focal_length_px,
        width=args.width,
        height=args.height,
        fps=args.fps,
        seed=args.seed,
        marker_colors=args.marker_colors,
    )
    print(
        f"wrote {report.video} ({report.n_frames} frames, {report.width}x{report.height} px, "
        f"{report.fps:g} fps, {report.camera_model} camera) in {report.wall_s:.1f} s"
    )
    print(f"ground truth: {report.truth_csv}; metadata: {report.meta_json}")
    return 0
