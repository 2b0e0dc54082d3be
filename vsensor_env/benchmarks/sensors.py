"""``vsensor perf sensors``: streaming latency of the physics-based force sensors.

Feeds Dataset 3 (``generate(3, seed=0)``, 900 frames) one frame at a time to each sensor's
``update(row)`` and prints the per-frame latency p50/p99 [us] (one thread; the median over
repeats of each repeat's percentile), with and without ``return_std``:

* ``kalman``: the built-in sensor (the causal IMM filter with the camera correction estimated
  jointly with the crank state, from the first frame) on the raw points, and
  ``kalman-estimator``: :class:`vsensor_env.sensors.kalman.KalmanEstimator` alone, on the points
  mapped into the mechanism frame by the self-calibration map fitted on the run;
* ``multibody``: the paper's multibody sensor
  (:class:`vsensor_env.sensors.multibody.MultibodySensor`) on the raw points, and
  ``multibody-cal``, its pipeline with the online self-calibration step (its p99 includes the
  calibration refits at frames 30, 60, 120 and 240);
* ``structured``: the shipped learned sensor's pipeline (self-calibration, filter, correction
  network, inverse dynamics).

Targets: Kalman ``update`` p50 <= 50 us per frame with forces (issue 13); with ``return_std``
at most 2x that, for the Kalman and the multibody sensor (issue 18); ``structured`` p50 <= 100
us (issue 15).
:func:`latency_percentiles` is the timing helper; ``vsensor benchmark`` uses it for every
sensor's streaming ``update``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["latency_percentiles", "main"]

TARGET_P50_US = 50.0
TARGET_STD_RATIO = 2.0
#: Streaming p50 target of the learned structured sensor [us] (issue 15).
TARGET_LEARNED_P50_US = 100.0


def _latencies_us(
    sensor: Any,
    rows: list[np.ndarray],
    frame_inputs: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> np.ndarray:
    """Per-frame wall time [us] of ``sensor.update(row, **kwargs)`` over one run; row k also
    gets ``frame_inputs[name][k]`` (e.g. the true crank state of a reference sensor)."""
    sensor.reset()
    out = np.empty(len(rows))
    clock = time.perf_counter_ns
    update = sensor.update
    per_frame = [
        {name: values[k] for name, values in (frame_inputs or {}).items()} for k in range(len(rows))
    ]
    for k, row in enumerate(rows):
        extra = per_frame[k]
        t0 = clock()
        update(row, **extra, **kwargs)
        out[k] = clock() - t0
    return out * 1e-3


def latency_percentiles(
    sensor: Any,
    rows: list[np.ndarray],
    repeats: int,
    *,
    frame_inputs: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> dict:
    """p50 and p99 [us] of the per-frame ``update`` time over a run, each the median over
    ``repeats`` runs (``vsensor perf sensors`` and ``vsensor benchmark`` use it)."""
    runs = [_latencies_us(sensor, rows, frame_inputs, **kwargs) for _ in range(repeats)]
    return {
        "p50_us": statistics.median(float(np.percentile(r, 50)) for r in runs),
        "p99_us": statistics.median(float(np.percentile(r, 99)) for r in runs),
    }


def _status(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import add_figures_out_argument

    parser = argparse.ArgumentParser(
        prog="vsensor perf sensors",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--repeats", type=int, default=7, help="runs per sensor (median)")
    add_figures_out_argument(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    from vsensor_env.commands._io import parse_figures_args, write_figures

    args = parse_figures_args(parser, argv)
    if args.repeats < 1:
        parser.error("--repeats must be positive")
    os.environ.setdefault("OMP_NUM_THREADS", "1")

    from vsensor_env.datasets.generation import generate
    from vsensor_env.measurement.self_calibration import fit_plane_calibration
    from vsensor_env.physics.linkage import linkage_from_dict
    from vsensor_env.sensors.kalman import KalmanEstimator
    from vsensor_env.sensors.multibody import MultibodySensor
    from vsensor_env.sensors.registry import make_sensor

    data = generate(3, seed=0, progress=False)
    mech = linkage_from_dict(data["metadata"]["mechanism"])
    fs = float(data["metadata"]["frame_rate"])
    raw = list(data["points"])
    # The kalman estimator alone (no joint calibration), on points in the mechanism frame (the
    # self-calibration map fitted on the run).
    mapped = list(fit_plane_calibration(data["points"], mech).to_mechanism(data["points"]))
    cases = {
        "kalman-estimator": (KalmanEstimator(mech, frame_rate=fs), mapped, True),
        # The built-in sensor: the camera correction estimated with the crank state per frame.
        "kalman": (make_sensor("kalman", mechanism=mech, frame_rate=fs), raw, True),
        "multibody": (MultibodySensor(mech, frame_rate=fs), raw, True),
        "multibody-cal": (make_sensor("multibody-cal", mechanism=mech, frame_rate=fs), raw, True),
        "structured": (make_sensor("structured", mechanism=mech, frame_rate=fs), raw, True),
    }
    figures: dict[str, Any] = {"frames": len(raw), "repeats": args.repeats}
    print(
        f"sensor update() latency on Dataset 3 ({len(raw)} frames, one thread, "
        f"medians of {args.repeats} repeats)"
    )
    print(f"  {'sensor':14s} {'p50 us':>8s} {'p99 us':>8s} {'std p50':>8s} {'std p99':>8s}")
    for name, (sensor, rows, has_std) in cases.items():
        fig = {"plain": latency_percentiles(sensor, rows, args.repeats)}
        if has_std:
            fig["return_std"] = latency_percentiles(sensor, rows, args.repeats, return_std=True)
        figures[name] = fig
        std = fig.get("return_std")
        print(
            f"  {name:14s} {fig['plain']['p50_us']:8.1f} {fig['plain']['p99_us']:8.1f} "
            + (f"{std['p50_us']:8.1f} {std['p99_us']:8.1f}" if std else f"{'n/a':>8s} {'n/a':>8s}")
        )
    k = figures["kalman"]
    p50 = k["plain"]["p50_us"]
    ok_p50 = p50 <= TARGET_P50_US
    print(f"  kalman p50 {p50:.1f} us (target <= {TARGET_P50_US:.0f}) {_status(ok_p50)}")
    learned = figures["structured"]["plain"]["p50_us"]
    ok_learned = learned <= TARGET_LEARNED_P50_US
    print(
        f"  structured p50 {learned:.1f} us (target <= {TARGET_LEARNED_P50_US:.0f}) "
        f"{_status(ok_learned)}"
    )
    ok_ratio = True
    for name in ("kalman", "multibody"):
        fig = figures[name]
        ratio = fig["return_std"]["p50_us"] / fig["plain"]["p50_us"]
        figures[f"{name}_std_ratio_p50"] = ratio
        ok_ratio &= ratio <= TARGET_STD_RATIO
        print(
            f"  {name} with std {ratio:.2f}x its p50 (target <= {TARGET_STD_RATIO:.0f}x) "
            f"{_status(ratio <= TARGET_STD_RATIO)}"
        )
    if args.out:
        write_figures(args.out, figures)
    return 0 if ok_p50 and ok_ratio and ok_learned else 1
