"""``vsensor perf video``: decode + track and end-to-end frame rates on a rendered video.

Renders a ``--seconds`` long ``--width`` x ``--height`` mp4v video of the env (``vsensor
render``), then, on ONE core (the process is pinned to one CPU, OpenCV and torch get one thread,
the decoder one thread), measures in frames per second (median of ``--repeats`` runs):

* decode: ``cv2.VideoCapture.read`` alone;
* decode + track: decoding plus the marker tracker (FootageTracker; the target is >= 120 fps
  at 2240 x 1200);
* end to end: :func:`vsensor_env.apps.video.track_video` (decode, track, px -> mm calibration, the
  force estimator on every frame) plus writing the forces CSV.

Each figure is given per wall-clock second and per CPU second of this process (the second is
the frames' own cost when other processes load the machine). It also prints the tracking
error against the rendered ground truth (px) after compression.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

__all__ = [
    "build_parser",
    "main",
]


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import OneSensor, add_deprecated_alias

    p = argparse.ArgumentParser(prog="vsensor perf video", description=__doc__)
    p.add_argument("--seconds", type=float, default=5.0, help="video length [s]")
    p.add_argument("--width", type=int, default=2240, help="[px]")
    p.add_argument("--height", type=int, default=1200, help="[px]")
    p.add_argument(
        "--sensor",
        action=OneSensor,
        default="multibody",
        help="a sensor name or file (default multibody)",
    )
    add_deprecated_alias(p, "--model", "--sensor")
    p.add_argument("--repeats", type=int, default=3, help="runs per figure (median)")
    p.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU")
    p.add_argument("--keep", default=None, help="folder to keep the video in (default: temp)")
    return p


def _pin_one_core() -> str:
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no sched_setaffinity)"
    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return f"pinned to CPU {cpu}"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.repeats < 1:
        raise ValueError(f"--repeats={args.repeats} must be >= 1")
    pin = "not pinned" if args.no_pin else _pin_one_core()

    import cv2
    import numpy as np
    import torch

    from vsensor_env.apps.video import (
        PX_COLUMNS,
        open_video,
        read_csv_columns,
        render_video,
        track_video,
        write_forces_csv,
    )

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.keep) if args.keep else Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        rep = render_video(
            folder / "bench.mp4", args.seconds, width=args.width, height=args.height, seed=0
        )
        n = rep.n_frames
        print(
            f"video: {n} frames, {args.width}x{args.height} px, mp4v, "
            f"{rep.video.stat().st_size / 1e6:.1f} MB; rendered + encoded at "
            f"{n / rep.wall_s:.0f} frames/s; {pin}, 1 OpenCV/torch/decoder thread"
        )
        track_video(rep.video, args.sensor, max_frames=5)  # warm-up: imports, model load

        # Interleaved repeats, so that load from other processes hits all figures alike.
        # Wall-clock and this process's CPU time (the machine may be loaded by others).
        decode, decode_track, end_to_end = [], [], []
        decode_cpu, decode_track_cpu, end_to_end_cpu = [], [], []
        report = None
        for _ in range(args.repeats):
            cap = open_video(rep.video)
            frame, k = None, 0
            start, cpu = time.perf_counter(), time.process_time()
            while True:
                ok, frame = cap.read(frame)
                if not ok:
                    break
                k += 1
            decode.append(k / (time.perf_counter() - start))
            decode_cpu.append(k / (time.process_time() - cpu))
            cap.release()
            start, cpu = time.perf_counter(), time.process_time()
            report = track_video(rep.video, args.sensor)
            write_forces_csv(report, folder / "forces.csv")
            end_to_end.append(report.n_frames / (time.perf_counter() - start))
            end_to_end_cpu.append(report.n_frames / (time.process_time() - cpu))
            decode_track.append(report.n_frames / report.decode_track_s)
            decode_track_cpu.append(report.n_frames / report.decode_track_cpu_s)

        truth = read_csv_columns(rep.truth_csv)
        true_px = np.stack([truth[c] for c in PX_COLUMNS], axis=1).reshape(-1, 3, 2)
        err = report.points_px - true_px[: report.n_frames]
        med = statistics.median
        print("                    wall-clock   per CPU second (this process)")
        print(f"decode only:        {med(decode):7.1f}      {med(decode_cpu):7.1f} frames/s")
        print(
            f"decode + track:     {med(decode_track):7.1f}      {med(decode_track_cpu):7.1f} "
            "frames/s (target >= 120)"
        )
        print(
            f"end to end ({report.sensor}): {med(end_to_end):7.1f}      "
            f"{med(end_to_end_cpu):7.1f} frames/s"
        )
        print(
            f"tracking error after compression: RMS {np.sqrt(np.nanmean(err**2)):.3f} px, "
            f"max {np.nanmax(np.abs(err)):.3f} px, lost markers "
            f"{int((~report.visible).sum())} of {3 * report.n_frames}"
        )
        for message in report.messages:
            print(f"warning: {message}")
    return 0
