"""``vsensor perf datasets``: dataset generation speed against the paper-scale targets.

* Dataset 2 in points mode (180,000 frames, 100 episodes) on one core: median of
  ``--repeats`` runs against the 30 s target; also the save time and the file size.
* The same with ``physics="analytic"`` (issue 17: <= 2 s on one core), and its agreement with
  the pymunk run: reactions RMS and max % of each component's half peak-to-peak (target RMS
  <= 0.01 %), crank state and measured points.
* Pixels mode (render + HSV tracking of every 2240 x 1200 frame): frames/s over a short run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import numpy as np

__all__ = [
    "TARGET_ANALYTIC_RMS_PCT",
    "TARGET_ANALYTIC_S",
    "TARGET_S",
    "main",
]

#: Target for Dataset 2 in points mode on one core [s].
TARGET_S = 30.0
#: Targets for Dataset 2 on the analytic backend: seconds on one core, reactions RMS [%].
TARGET_ANALYTIC_S = 2.0
TARGET_ANALYTIC_RMS_PCT = 0.01


def _timed_dataset2(seconds: float, repeats: int, physics: str):
    """``(data, wall medians and all, CPU median)`` of Dataset 2 generated ``repeats`` times."""
    from vsensor_env import datasets

    wall, cpu, data = [], [], None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        data = datasets.generate(2, seconds=seconds, workers=1, progress=False, physics=physics)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return data, wall, statistics.median(cpu)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vsensor perf datasets", description=__doc__)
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
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.repeats < 1 or args.seconds <= 0 or args.pixel_seconds <= 0 or args.workers < 1:
        raise ValueError("--repeats, --seconds, --pixel-seconds and --workers must be positive")

    from vsensor_env import datasets
    from vsensor_env.benchmarks.analytic import reaction_errors

    data, times, cpu = _timed_dataset2(args.seconds, args.repeats, "pymunk")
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
        f"({', '.join(f'{t:.2f}' for t in times)}), CPU {cpu:.2f} s ({frames / cpu:,.0f} "
        f"frames/s); target {TARGET_S * args.seconds / 3000.0:.1f} s: {verdict}"
    )
    print(f"  save {save_s:.2f} s, load {load_s:.2f} s, file {size_mb:.1f} MB")

    fast, fast_times, fast_cpu = _timed_dataset2(args.seconds, args.repeats, "analytic")
    fast_med = statistics.median(fast_times)
    target = TARGET_ANALYTIC_S * args.seconds / 3000.0
    # CPU time is the per-core figure on a shared machine; wall time is printed with it.
    fast_ok = fast_cpu <= target
    print(
        f"Dataset 2, points mode, physics='analytic', 1 core: median {fast_med:.2f} s wall "
        f"({', '.join(f'{t:.2f}' for t in fast_times)}), CPU {fast_cpu:.2f} s "
        f"({frames / fast_cpu:,.0f} frames/s, {cpu / fast_cpu:.0f}x pymunk's); "
        f"target CPU <= {target:.2f} s: "
        f"{'PASS' if fast_ok else 'FAIL'}"
    )
    err = reaction_errors(fast["reactions"], data["reactions"])
    fid_ok = max(err["rms_pct"]) <= TARGET_ANALYTIC_RMS_PCT
    print(
        "  against the pymunk run: reactions RMS % of half peak-to-peak "
        + " / ".join(f"{v:.4f}" for v in err["rms_pct"])
        + f" (max {max(err['max_pct']):.3f} %), target RMS <= {TARGET_ANALYTIC_RMS_PCT} %: "
        + ("PASS" if fid_ok else "FAIL")
    )
    print(
        f"  crank state max |diff| {np.max(np.abs(fast['crank'] - data['crank'])):.1e}, "
        f"measured points max |diff| {np.nanmax(np.abs(fast['points'] - data['points'])):.4f} "
        f"mm, identical uncertainty draws: "
        f"{np.array_equal(fast['centroid_offsets_px'], data['centroid_offsets_px'])}"
    )
    verdict = "PASS" if verdict == "PASS" and fast_ok and fid_ok else "FAIL"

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
