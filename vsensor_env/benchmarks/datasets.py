"""``vsensor bench datasets``: dataset generation speed against the paper-scale targets.

* Dataset 2 in points mode (180,000 frames, 100 episodes) on one core: median of
  ``--repeats`` runs against the 30 s target; also the save time and the file size.
* Pixels mode (render + HSV tracking of every 2240 x 1200 frame): frames/s over a short run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

#: Target for Dataset 2 in points mode on one core [s].
TARGET_S = 30.0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="vsensor bench datasets", description=__doc__)
    p.add_argument("--repeats", type=int, default=3, help="Dataset 2 runs (median; default 3)")
    p.add_argument(
        "--seconds",
        type=float,
        default=3000.0,
        help="Dataset 2 duration in s (default the paper's 3000)",
    )
    p.add_argument(
        "--pixel-seconds",
        type=float,
        default=4.0,
        help="duration of the pixels-mode run in s (default 4 = 240 frames)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="workers for an extra parallel pixels-mode run (default 1: none)",
    )
    args = p.parse_args(argv)
    if args.repeats < 1 or args.seconds <= 0 or args.pixel_seconds <= 0 or args.workers < 1:
        raise ValueError("--repeats, --seconds, --pixel-seconds and --workers must be positive")

    from vsensor_env import datasets

    times = []
    data = None
    for _ in range(args.repeats):
        start = time.perf_counter()
        data = datasets.generate(2, seconds=args.seconds, workers=1, progress=False)
        times.append(time.perf_counter() - start)
    med = statistics.median(times)
    frames = data["metadata"]["frames"]
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "d2.npz")
        start = time.perf_counter()
        datasets.save(path, data)
        save_s = time.perf_counter() - start
        size_mb = os.path.getsize(path) / 1e6
        start = time.perf_counter()
        datasets.load(path)
        load_s = time.perf_counter() - start
    verdict = "PASS" if med <= TARGET_S * args.seconds / 3000.0 else "FAIL"
    print(
        f"Dataset 2, points mode, 1 core: {frames} frames, {data['metadata']['episodes']} "
        f"episodes; median {med:.2f} s of {args.repeats} "
        f"({', '.join(f'{t:.2f}' for t in times)}), {frames / med:,.0f} frames/s; "
        f"target {TARGET_S * args.seconds / 3000.0:.1f} s: {verdict}"
    )
    print(f"  save {save_s:.2f} s, load {load_s:.2f} s, file {size_mb:.1f} MB")

    start = time.perf_counter()
    pix = datasets.generate(2, seconds=args.pixel_seconds, mode="pixels", progress=False)
    pix_s = time.perf_counter() - start
    n = pix["metadata"]["frames"]
    print(f"Dataset 2, pixels mode, 1 core: {n} frames in {pix_s:.2f} s = {n / pix_s:.1f} frames/s "
          f"(180,000 frames: {180_000 / (n / pix_s) / 60:.0f} min)")  # fmt: skip
    if args.workers > 1:
        start = time.perf_counter()
        pix = datasets.generate(2, seconds=args.pixel_seconds, episode_seconds=args.pixel_seconds
                                / args.workers, mode="pixels", workers=args.workers,
                                progress=False)  # fmt: skip
        par_s = time.perf_counter() - start
        print(f"  with {args.workers} workers ({args.workers} episodes): {n / par_s:.1f} frames/s "
              "(process start-up included)")  # fmt: skip
    return 0 if verdict == "PASS" else 1
