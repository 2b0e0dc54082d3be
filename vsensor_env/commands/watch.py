"""``vsensor watch``: forces from a camera, a stream, an image folder or a video in real time,
streamed per frame (see vsensor_env.live)."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from typing import Any

from vsensor_env.commands._io import OneSensor, add_deprecated_alias, add_quiet_argument
from vsensor_env.commands._machine import add_machine_argument, machine_from_args
from vsensor_env.commands._truth import read_truth, run_force_names, truth_score_text
from vsensor_env.commands.track import (
    add_exposure_argument,
    add_marker_arguments,
    add_readout_argument,
)

__all__ = [
    "add_parser",
    "run",
]

DEFAULT_DASHBOARD_PORT = 8765


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "watch",
        help="forces live from a camera, stream, image folder or video (CSV, JSON lines, MQTT, "
        "dashboard)",
        description=(
            "Track the P0, P1, P2 markers in SOURCE as frames arrive and stream the ground "
            "reactions per frame: SOURCE is a camera index (0), a stream URL (rtsp://..., "
            "http://.../video.mjpg), a folder or quoted pattern of images, or a video file "
            "(--realtime plays it at its frame rate). The same tracking, calibration and sensor "
            "as vsensor track; the first crank revolution calibrates px -> mm before the first "
            "forces, and on the same frames an exposure stated nowhere is fitted from the "
            "markers' smear (as vsensor track fits it). When processing falls behind, frames "
            "are dropped (counted, and given to the sensor as lost frames). Ctrl-C or SIGTERM "
            "stops cleanly. Logs go to stderr."
        ),
    )
    p.add_argument("source", help="camera index, stream URL, image folder/pattern, or video")
    p.add_argument(
        "--sensor", action=OneSensor, default="kalman", help="sensor file or built-in name (causal)"
    )
    p.add_argument("--csv", default=None, help="CSV of the forces, a row per frame (- : stdout)")
    p.add_argument("--jsonl", default=None, help="JSON lines, one per frame (- : stdout)")
    p.add_argument("--mqtt", default=None, help="publish each frame: mqtt://HOST[:PORT]/TOPIC")
    p.add_argument(
        "--dashboard", nargs="?", type=int, const=DEFAULT_DASHBOARD_PORT, default=None,
        metavar="PORT", help=f"serve a live page on 127.0.0.1:PORT ({DEFAULT_DASHBOARD_PORT})",
    )  # fmt: skip
    p.add_argument(
        "--host", default="127.0.0.1",
        help="address the dashboard listens on (0.0.0.0: every interface; no password)",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite existing --csv/--jsonl")
    p.add_argument(
        "--frame-rate", dest="frame_rate", type=float, default=None,
        help="frame rate [Hz]; default the machine's, else what the source states",
    )  # fmt: skip
    add_deprecated_alias(p, "--fps", "--frame-rate", type=float)
    p.add_argument(
        "--realtime", action="store_true", help="play a file or folder at its frame rate"
    )
    p.add_argument(
        "--lossless", action="store_true",
        help="never drop a frame: wait for processing (files, folders, TCP streams)",
    )  # fmt: skip
    p.add_argument(
        "--max-queue", type=int, default=4, help="frames queued before the oldest is dropped"
    )
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    add_quiet_argument(p)
    p.add_argument("--crank-length-mm", type=float, default=None, help="crank length [mm]")
    p.add_argument("--marker-colors", default=None, help="P0,P1,P2 colours (as vsensor track)")
    p.add_argument(
        "--calibration-revolutions", type=float, default=1.0, help="crank turns averaged"
    )
    p.add_argument("--hue-tol-deg", type=float, default=25.0, help="accepted hue distance")
    p.add_argument("--min-chroma", type=float, default=40.0, help="least marker chroma 0..255")
    p.add_argument("--no-geometry-check", action="store_true", help="as for vsensor track")
    p.add_argument(
        "--truth", default=None,
        help="ground-truth CSV of a rendered source (vsensor render's *_truth.csv): at the "
        "end the forces are scored against it by frame, as vsensor track --truth scores them",
    )  # fmt: skip
    add_marker_arguments(p)
    add_exposure_argument(p)
    add_readout_argument(p, fit=False)
    add_machine_argument(p)


def _outputs(args: argparse.Namespace, live) -> list:
    from vsensor_env.live.outputs import CsvOutput, JsonLinesOutput, MqttOutput, parse_mqtt_url

    outputs = []
    try:
        if args.csv:
            undistorted = live.camera is not None and live.camera.lens is not None
            outputs.append(CsvOutput(args.csv, has_std=live.has_std, undistorted=undistorted,
                                     names=live.sensor.mechanism.reaction_names))  # fmt: skip
        if args.jsonl:
            outputs.append(JsonLinesOutput(args.jsonl))
        if args.mqtt:
            host, port, topic = parse_mqtt_url(args.mqtt)
            outputs.append(MqttOutput(host, port, topic))
    except BaseException:
        for out in outputs:
            out.close()
        raise
    return outputs


class _Status:
    """A status line on stderr about once a second."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.latencies: list[float] = []
        self.start = self.last = time.perf_counter()
        self.count = 0

    def update(self, frame) -> None:
        self.count += 1
        self.latencies.append(frame.latency_s)
        now = time.perf_counter()
        if self.quiet or now - self.last < 1.0:
            return
        rate = self.count / (now - self.start)
        p50 = 1000.0 * float(_median(self.latencies[-120:]))
        forces = " ".join("  nan " if not math.isfinite(v) else f"{v:+6.2f}" for v in frame.forces)
        print(
            f"t={frame.time_s:8.2f} s  {rate:5.1f} fps  latency {p50:5.1f} ms  dropped "
            f"{frame.dropped_total}  lost {frame.markers_lost}  {frame.calibration.state}  "
            f"F [N] {forces}",
            file=sys.stderr,
            flush=True,
        )
        self.last = now


def _median(values: list[float]) -> float:
    import numpy as np

    return float(np.median(values)) if values else math.nan


def run(args: argparse.Namespace) -> int:
    from vsensor_env.commands._io import check_output
    from vsensor_env.live import LiveSensor

    if not (args.csv or args.jsonl or args.mqtt or args.dashboard is not None):
        raise ValueError("give at least one output: --csv, --jsonl, --mqtt or --dashboard")
    if args.csv and args.csv == args.jsonl and args.csv != "-":
        raise ValueError(f"--csv and --jsonl are both {args.csv!r}; give two files")
    if args.csv == "-" and args.jsonl == "-":
        raise ValueError("--csv - and --jsonl - would mix on stdout; send one to a file")
    for flag, path in (("--csv", args.csv), ("--jsonl", args.jsonl)):
        if path and path != "-":
            check_output(path, force=args.force, inputs={"--truth": args.truth}, flag=flag)
    machine = machine_from_args(args)
    # A bad truth file fails now, before the run.
    truth = read_truth(args.truth, run_force_names(machine, args.sensor)) if args.truth else None
    dashboard = None
    if args.dashboard is not None:
        from vsensor_env.live.dashboard import Dashboard

        dashboard = Dashboard(port=args.dashboard, host=args.host)
    live = LiveSensor(
        args.source, args.sensor, frame_rate=args.frame_rate, realtime=args.realtime,
        lossless=True if args.lossless else None, max_queue=args.max_queue,
        machine=machine, crank_length_mm=args.crank_length_mm,
        marker_colors=args.marker_colors, calibration_revolutions=args.calibration_revolutions,
        hue_tol_deg=args.hue_tol_deg, min_chroma=args.min_chroma,
        check_geometry=not args.no_geometry_check, max_frames=args.max_frames,
        exposure_s=args.exposure_s, fiducials=args.marker_type, marker_model=args.marker_model,
        readout_s=args.readout_s,
        preview=None if dashboard is None else dashboard.show,
    )  # fmt: skip
    stopped_by: list[str] = []

    def _stop(signum, _frame) -> None:
        stopped_by.append(signal.Signals(signum).name)
        live.stop()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    status = _Status(args.quiet)
    outputs = []
    said = 0  # live.messages printed so far
    estimates: dict[int, Any] = {}  # the forces by frame, for --truth
    try:
        outputs = _outputs(args, live)
        if dashboard is not None:
            dashboard.start(
                sensor=live.sensor_name, source=live.source.name, frame_rate=live.frame_rate
            )
            print(f"dashboard: {dashboard.url}", file=sys.stderr, flush=True)
        print(
            f"watching {live.source.name} at {live.frame_rate:g} fps with {live.sensor_name} "
            "(Ctrl-C stops)",
            file=sys.stderr,
            flush=True,
        )
        with live:
            for frame in live:
                for out in outputs:
                    out.write(frame)
                status.update(frame)
                if truth is not None:
                    estimates[frame.index] = frame.forces
                said = _warn(live.messages, said)  # a stream may run for hours: say it now
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        for out in outputs:
            out.close()
        if dashboard is not None:
            dashboard.close()
    _warn(live.messages, said)
    how = f"stopped by {stopped_by[0]}" if stopped_by else "source ended"
    print(
        f"{live.source.name}: {live.frames} frames, {live.dropped} dropped, median latency "
        f"{1000.0 * _median(status.latencies):.1f} ms; {how}",
        file=sys.stderr,
    )
    if truth is not None and estimates:
        line = truth_score_text(truth, _by_frame(estimates), live.sensor.mechanism.reaction_names)
        print(line or "no frame has an estimate to score against --truth", file=sys.stderr)
    return 0 if live.frames else 1


def _warn(messages: list[str], said: int) -> int:
    """Print the ``messages`` from index ``said`` on as warnings; how many are printed now."""
    for message in messages[said:]:
        print(f"vsensor watch: warning: {message}", file=sys.stderr, flush=True)
    return len(messages)


def _by_frame(estimates: dict[int, Any]) -> Any:
    """(last frame + 1, forces) [N]: each frame's forces at its index, NaN for frames dropped
    (the sensor gave them no estimate either)."""
    import numpy as np

    rows = np.full((max(estimates) + 1, len(next(iter(estimates.values())))), np.nan)
    for index, forces in estimates.items():
        rows[index] = forces
    return rows
