"""``vsensor track``: ground reactions from a video (see vsensor_env.apps.video.track_video)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from vsensor_env.commands._io import OneSensor, add_deprecated_alias, add_quiet_argument
from vsensor_env.commands._machine import add_machine_argument, machine_from_args
from vsensor_env.commands._truth import read_truth, run_force_names, truth_score_text

__all__ = [
    "add_exposure_argument",
    "add_marker_arguments",
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track",
        help="track the markers in a video and estimate the ground reactions",
        description=(
            "Read VIDEO with OpenCV, HSV-track the P0, P1, P2 markers, calibrate px -> mm from "
            "the crank length (mean |P1 - P0| over the first revolution), run the SENSOR (a "
            "sensor file or a built-in name: vsensor sensors) and write the forces CSV (time, "
            "F_xA..F_yB [N], their 1-sigma std F_xA_std_N.. for sensors that report one, "
            "tracking flags, px, mm; --plot draws the std as a +-2 sigma band). "
            "A video that ends early or a lost marker gives partial results and a warning. "
            "With --machine, built-in sensors are made for its mechanism, and a distorting "
            "lens is undistorted (cv2.undistortPoints) before the measurement chain."
        ),
    )
    p.add_argument("video", help="video file")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--sensor", action=OneSensor, help="sensor file, or a built-in name (vsensor sensors)"
    )
    add_deprecated_alias(what, "--model", "--sensor")
    p.add_argument(
        "--preprocess",
        choices=("none", "self-calibrate"),
        default=None,
        help="only for a bare zoo regressor checkpoint: the preprocessing it was trained with",
    )
    p.add_argument(
        "--offline",
        action="store_true",
        help="the video is a recording: use the sensor's non-causal counterpart over all of it "
        "(kalman -> its RTS smoother, several times more accurate)",
    )
    p.add_argument("--out", required=True, help="forces CSV to write")
    p.add_argument("--force", action="store_true", help="overwrite existing --out/--plot files")
    p.add_argument(
        "--crank-length-mm", type=float, default=None,
        help="crank length [mm] for the px -> mm calibration (default: the sensor's mechanism)",
    )  # fmt: skip
    p.add_argument(
        "--marker-colors",
        default=None,
        help="P0,P1,P2 colours: names, hues [deg] or #RRGGBB (default: the machine's, else "
        "red,green,blue)",
    )
    p.add_argument("--plot", default=None, help="PNG of the forces over time")
    p.add_argument(
        "--frame-rate", dest="frame_rate", type=float, default=None,
        help="frame rate [Hz]; default: the machine's, else the file's",
    )  # fmt: skip
    add_deprecated_alias(p, "--fps", "--frame-rate", type=float)
    p.add_argument("--truth", default=None, help="ground-truth CSV (vsensor render) to compare")
    p.add_argument(
        "--calibration-revolutions", type=float, default=1.0, help="crank turns averaged"
    )
    p.add_argument("--hue-tol-deg", type=float, default=25.0, help="accepted hue distance")
    p.add_argument("--min-chroma", type=float, default=40.0, help="least marker chroma 0..255")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    add_marker_arguments(p)
    add_readout_argument(p)
    add_exposure_argument(p)
    add_machine_argument(p)
    add_quiet_argument(p)
    p.add_argument(
        "--no-geometry-check", action="store_true",
        help="skip the check that the tracked markers move like the linkage (P0 fixed, P1 on a "
        "circle about it, P2 at the coupler length): it catches swapped marker colours",
    )  # fmt: skip


def add_marker_arguments(p: argparse.ArgumentParser) -> None:
    """``--marker-model`` and ``--marker-type`` (``--markers`` its old name), as track and watch
    take them: one tracker construction (vsensor_env.apps.video.camera_tracker)."""
    p.add_argument(
        "--marker-model", default=None,
        help="colour model of the markers from a calibration clip (vsensor calibrate-markers)",
    )  # fmt: skip
    p.add_argument(
        "--marker-type", choices=("color", "aruco"), default=None,
        help="marker type: colour discs, or printed ArUco fiducials found by id (default: the "
        "machine's [markers] type, else color)",
    )  # fmt: skip
    add_deprecated_alias(p, "--markers", "--marker-type")


def add_exposure_argument(p: argparse.ArgumentParser) -> None:
    """``--exposure-s``, as track and watch take it: a time, or ``fit`` (track fits it on the
    recording's first frames, watch on the frames it holds for the px -> mm calibration)."""
    p.add_argument(
        "--exposure-s", type=_seconds_or_fit("an exposure time"), default=None,
        metavar="SECONDS|fit",
        help="exposure time [s] of each frame: the tracker and the sensors model its motion "
        "blur; 'fit': fitted from the markers' smear on the first frames (default: the "
        "machine's camera.exposure_s, else fitted, 0 where they are sharp)",
    )  # fmt: skip


def _seconds_or_fit(what: str) -> Callable[[str], float | str]:
    """The argparse type of ``--exposure-s`` / ``--readout-s``: a time [s] or ``fit``
    (``what``: the time named in the error, e.g. "an exposure time")."""

    def parse(text: str) -> float | str:
        if text == "fit":
            return text
        try:
            return float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is neither {what} [s] nor 'fit'") from None

    return parse


def add_readout_argument(p: argparse.ArgumentParser, *, fit: bool = True) -> None:
    """``--readout-s``, as track and watch take it (watch: a time only, ``fit`` needs a
    recording)."""
    p.add_argument(
        "--readout-s", type=_seconds_or_fit("a readout time"), default=None,
        metavar="SECONDS|fit" if fit else "SECONDS",
        help="rolling-shutter readout time [s]: each marker is taken at its row's time"
        + ("; 'fit': fitted from the video" if fit else "")
        + " (default: the machine's camera.readout_s, else 0, a global shutter)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from vsensor_env.apps.video import plot_forces, track_video, write_forces_csv
    from vsensor_env.commands._io import PLOT_SUFFIXES, check_not_input, check_output, check_suffix

    sensor = args.sensor
    inputs = {"video": args.video, "--truth": args.truth, "--machine": args.machine,
              "--sensor": sensor if sensor and Path(sensor).is_file() else None}  # fmt: skip
    if args.plot:
        check_suffix(args.plot, PLOT_SUFFIXES, flag="--plot", what="the forces plot")
        check_not_input(args.plot, {"--out": args.out}, flag="--plot")
        check_output(args.plot, force=args.force, inputs=inputs, flag="--plot")
    check_output(args.out, force=args.force, inputs=inputs)  # before the work, not after it
    machine = machine_from_args(args)
    # A bad file fails now too, before the work.
    truth = read_truth(args.truth, run_force_names(machine, sensor)) if args.truth else None
    report = track_video(
        args.video,
        args.sensor,
        preprocess=args.preprocess,
        crank_length_mm=args.crank_length_mm,
        marker_colors=args.marker_colors,
        frame_rate=args.frame_rate,
        calibration_revolutions=args.calibration_revolutions,
        hue_tol_deg=args.hue_tol_deg,
        min_chroma=args.min_chroma,
        max_frames=args.max_frames,
        machine=machine,
        check_geometry=not args.no_geometry_check,
        readout_s=args.readout_s,
        exposure_s=args.exposure_s,
        fiducials=args.marker_type,
        marker_model=args.marker_model,
        offline=args.offline,
        progress=not args.quiet,
    )
    write_forces_csv(report, args.out)
    for message in report.messages:
        print(f"vsensor track: warning: {message}", file=sys.stderr)
    n = report.n_frames
    print(
        f"{report.video}: {n} frames at {report.fps:g} fps, {report.mm_per_px:.4f} mm/px "
        f"(from {report.calibration_frames} frames), sensor {report.sensor}"
        + (f", machine {machine.name!r}" if machine is not None else "")
        + (", centroids undistorted" if report.undistorted_px is not None else "")
    )
    print(
        f"decode + track {n / report.decode_track_s:.0f} frames/s, "
        f"end to end {n / report.total_s:.0f} frames/s; forces: {args.out}"
    )
    if truth is not None:
        _print_centroid_errors(report, truth, min(n, truth["time_s"].shape[0]))
        line = truth_score_text(truth, report.forces, report.force_names, flag="--truth")
        if line:
            print(line)
    if args.plot:
        plot_forces(report, args.plot, truth_csv=args.truth)
        print(f"plot: {args.plot}")
    # Partial results are results; only a run with no estimate at all is a failure.
    return 0 if np.isfinite(report.forces).any() else 1


def _print_centroid_errors(report, truth: dict, m: int) -> None:
    """RMS of the tracked centroids against the render's truth [px] (and of the undistorted
    ones against where an ideal lens puts the markers, when both are there)."""
    import numpy as np

    from vsensor_env.apps.video import PX_COLUMNS, UNDIST_PX_COLUMNS

    pairs = [("tracked", report.points_px, PX_COLUMNS)]
    if report.undistorted_px is not None and UNDIST_PX_COLUMNS[0] in truth:
        pairs.append(("undistorted", report.undistorted_px, UNDIST_PX_COLUMNS))
    for label, measured, columns in pairs:
        true = np.stack([truth[c][:m] for c in columns], axis=1).reshape(-1, 3, 2)
        err = (measured[:m] - true)[np.isfinite(measured[:m]).all(axis=2)]
        if err.size:
            rms = float(np.sqrt(np.mean(err**2)))
            print(
                f"{label} centroids vs truth: {rms:.4f} px RMS per coordinate ({len(err)} markers)"
            )
