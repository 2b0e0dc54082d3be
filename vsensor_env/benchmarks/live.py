"""``vsensor perf live``: latency from a frame's arrival to its forces, on a 60 fps source.

Renders a ``--seconds`` long ``--width`` x ``--height`` mp4v video (``vsensor render``) and
plays it in real time at ``--frame-rate`` (:class:`~vsensor_env.live.LiveSensor` with
``realtime=True``: each frame falls due at ``k / fps`` like a camera's, and is dropped if
processing is still behind when the queue is full). On ONE core (the process pinned to one CPU:
the reading thread and processing share it; OpenCV, torch and the decoder get one thread) it
prints, over the frames after the calibration revolution, the latency from when a frame was
due to when its forces were out (decode + track + px -> mm + sensor, waits included): median,
95th and 99th percentile and maximum of ``--repeats`` runs (each figure the median over runs);
the same percentiles of each frame's CPU time (decode on the reading thread + track + sensor:
the latency on a core of its own, which a machine shared with other processes cannot show);
the frames dropped; the process CPU time per source frame; and each frame's CPU time when the
file is read as fast as it is processed (every frame, no gap: what keeping up costs).
Targets for ``kalman`` at 2240 x 1200: p50 <= 10 ms, p99 <= 25 ms, none dropped at 60 fps.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from vsensor_env.benchmarks.video import _pin_one_core

__all__ = [
    "build_parser",
    "main",
]


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import OneSensor, add_deprecated_alias

    p = argparse.ArgumentParser(prog="vsensor perf live", description=__doc__)
    p.add_argument("--seconds", type=float, default=10.0, help="video length [s]")
    p.add_argument("--width", type=int, default=2240, help="[px]")
    p.add_argument("--height", type=int, default=1200, help="[px]")
    p.add_argument(
        "--frame-rate", dest="frame_rate", type=float, default=60.0,
        help="source frame rate [Hz]",
    )  # fmt: skip
    add_deprecated_alias(p, "--fps", "--frame-rate", type=float)
    p.add_argument(
        "--sensor", action=OneSensor, default="kalman", help="a causal sensor (name or file)"
    )
    p.add_argument("--repeats", type=int, default=3, help="runs (each figure: their median)")
    p.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.repeats < 1:
        raise ValueError(f"--repeats={args.repeats} must be >= 1")
    pin = "not pinned" if args.no_pin else _pin_one_core()

    import cv2
    import numpy as np
    import torch

    from vsensor_env.apps.video import render_video
    from vsensor_env.live import LiveSensor

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        rep = render_video(
            Path(tmp) / "live.mp4", args.seconds, width=args.width, height=args.height,
            frame_rate=args.frame_rate, seed=0,
        )  # fmt: skip
        print(
            f"source: {rep.n_frames} frames, {args.width}x{args.height} px mp4v played in real "
            f"time at {args.frame_rate:g} fps; sensor {args.sensor}; {pin}, 1 OpenCV/torch/decoder "
            "thread"
        )
        figures: dict[str, list[float]] = {"p50": [], "p95": [], "p99": [], "max": []}
        own: dict[str, list[float]] = {"p50": [], "p95": [], "p99": [], "max": []}
        drops, counts, cpu = [], [], []
        steady: dict[str, list[float]] = {"p50": [], "p95": [], "p99": [], "max": []}
        for _ in range(args.repeats):
            # every frame, none dropped (read as fast as processed): the cost of keeping up
            with LiveSensor(rep.video, args.sensor) as live:
                ms = 1000.0 * np.array([f.cpu_s for f in live if not f.held])
            for key, q in (("p50", 50), ("p95", 95), ("p99", 99), ("max", 100)):
                steady[key].append(float(np.percentile(ms, q)))
            with LiveSensor(rep.video, args.sensor, realtime=True) as live:
                start = time.process_time()
                frames = [(f.latency_s, f.cpu_s) for f in live if not f.held]
                # every frame is decoded (a skipped one too): CPU time per source frame
                cpu.append(1000.0 * (time.process_time() - start) / rep.n_frames)
            ms = 1000.0 * np.array(frames)
            for key, q in (("p50", 50), ("p95", 95), ("p99", 99), ("max", 100)):
                figures[key].append(float(np.percentile(ms[:, 0], q)))
                own[key].append(float(np.percentile(ms[:, 1], q)))
            latency = frames
            drops.append(live.dropped)
            counts.append(len(latency))
        med = statistics.median
        print(
            f"latency arrival -> forces over {med(counts):.0f} frames after calibration "
            f"(median of {args.repeats} runs): p50 {med(figures['p50']):.2f} ms, p95 "
            f"{med(figures['p95']):.2f} ms, p99 {med(figures['p99']):.2f} ms, max "
            f"{med(figures['max']):.2f} ms (targets p50 <= 10, p99 <= 25)"
        )
        print(
            f"the same on a core of its own (CPU time per frame: decode + track + sensor): p50 "
            f"{med(own['p50']):.2f} ms, p95 {med(own['p95']):.2f} ms, p99 "
            f"{med(own['p99']):.2f} ms, max {med(own['max']):.2f} ms"
        )
        print(
            f"every frame, none dropped (the file read as fast as processed), CPU time per frame: "
            f"p50 {med(steady['p50']):.2f} ms, p95 {med(steady['p95']):.2f} ms, p99 "
            f"{med(steady['p99']):.2f} ms, max {med(steady['max']):.2f} ms"
        )
        print(f"frames dropped per run: {drops} of {rep.n_frames} (target 0)")
        print(
            f"process CPU time per source frame (everything, both threads): {med(cpu):.2f} ms "
            f"(a {args.frame_rate:g} fps source leaves {1000.0 / args.frame_rate:.1f} ms); the "
            "latency and the drops above also count the time other processes hold the core"
        )
    return 0
