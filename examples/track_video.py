"""Forces from a video, end to end: render a compressed video of the linkage, track it, compare.

CleanRL-style: one readable file, run top to bottom.

    python examples/track_video.py                          # 10 s at 2240 x 1200, multibody
    python examples/track_video.py --camera pinhole --uncertainty paper_test
    python examples/track_video.py --sensor runs/sensor.pt   # a trained sensor file
    python examples/track_video.py --smoke                  # seconds, for CI

Steps: 1. ``render_video`` writes ``<out-dir>/demo.mp4`` (mp4v) with its ground truth;
2. ``track_video`` decodes it, HSV-tracks the markers, calibrates px -> mm on the crank length
and runs the sensor; 3. the tracked pixels and the forces are compared with
the truth, and a plot is written. The same as ``vsensor render`` then ``vsensor track``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from vsensor_env.apps.args import parse_dataclass_args


@dataclass
class Args:
    seconds: float = 10.0
    """video length [s]"""
    width: int = 2240
    height: int = 1200
    camera: str = "orthographic"
    """orthographic or pinhole"""
    uncertainty: str = "none"
    """camera pose: none (Table 1), paper (a Table 3 draw) or paper_test (Table 5)"""
    sensor: str = "multibody-cal"
    """a built-in sensor name (vsensor sensors) or a sensor file (examples/train_sensor.py)"""
    seed: int = 0
    out_dir: str = "runs/track_video"
    threads: int = 1
    """torch / OpenCV threads, set on purpose"""
    smoke: bool = False
    """2 s at half resolution, for CI"""


def parse_args(argv: list[str] | None = None) -> Args:
    # --smoke: tiny sizes; flags given on the command line still win
    return parse_dataclass_args(
        Args,
        argv,
        description=__doc__.split("\n\n")[0],
        smoke=dict(seconds=2.0, width=1120, height=600),
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)

    import cv2
    import numpy as np
    import torch

    from vsensor_env.apps.video import (
        FORCE_COLUMNS,
        PX_COLUMNS,
        plot_forces,
        read_csv_columns,
        render_video,
        track_video,
        write_forces_csv,
    )

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    # 1. Render: the env along a random multi-sine, drawn at the chosen camera, mp4v-encoded.
    rendered = render_video(
        out_dir / "demo.mp4",
        args.seconds,
        uncertainty=args.uncertainty,
        camera=args.camera,
        width=args.width,
        height=args.height,
        seed=args.seed,
    )
    print(f"rendered {rendered.video} ({rendered.n_frames} frames) in {rendered.wall_s:.1f} s")

    # 2. Track: decode, find the markers, px -> mm from the crank length, estimate the forces.
    report = track_video(rendered.video, args.sensor)
    write_forces_csv(report, out_dir / "forces.csv")
    for message in report.messages:
        print(f"warning: {message}")
    n = report.n_frames
    print(
        f"tracked {n} frames: decode + track {n / report.decode_track_s:.0f} frames/s, "
        f"end to end {n / report.total_s:.0f} frames/s, {report.mm_per_px:.4f} mm/px"
    )

    # 3. Compare with the ground truth written next to the video.
    truth = read_csv_columns(rendered.truth_csv)
    true_px = np.stack([truth[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)[:n]
    err_px = report.points_px - true_px
    print(
        f"tracking error: RMS {np.sqrt(np.nanmean(err_px**2)):.3f} px, "
        f"max {np.nanmax(np.abs(err_px)):.3f} px"
    )
    true_f = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)[:n]
    ok = np.isfinite(report.forces).all(axis=1)
    rmse = np.sqrt(np.mean((report.forces[ok] - true_f[ok]) ** 2, axis=0))
    for col, r, span in zip(FORCE_COLUMNS, rmse, np.ptp(true_f, axis=0)):
        print(f"  {col:7s} RMSE {r:7.3f} N  ({100 * r / span:5.2f} % of peak-to-peak)")
    plot = plot_forces(report, out_dir / "forces.png", truth_csv=rendered.truth_csv)
    print(f"forces: {out_dir / 'forces.csv'}; plot: {plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
