"""``vsensor benchmark``: score virtual sensors on a fixed, versioned suite of scenarios.

Each sensor (a built-in name, ``vsensor sensors`` lists them, or a sensor file) is scored on
every scenario of the suite next to the reference rows (oracle, oracle-angle, the paper's
Model 2 and the multibody sensor), and ``--out`` gets ``leaderboard.md``, ``leaderboard.json``
and the figures; the scenarios' datasets are cached in ``--out``/scenarios::

    vsensor benchmark --sensor multibody-cal --sensor runs/gru.pt --suite quick --out runs/bench
    vsensor benchmark --sensor kalman --scenario chirp --scenario dropout --out runs/bench

``--suite quick`` is a five-scenario subset (under 2 minutes on one core); ``default`` the
whole suite. See ``vsensor_env.apps.benchmark`` for the scenarios and the scoring.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from vsensor_env.commands._io import add_device_argument, add_quiet_argument
from vsensor_env.commands._machine import add_machine_argument, machine_from_args

__all__ = [
    "add_parser",
    "command_line",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "benchmark",
        help="score sensors on a versioned suite of scenarios (leaderboard)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--sensor",
        action="append",
        required=True,
        metavar="S",
        help="sensor file or built-in name; repeat for several",
    )
    p.add_argument("--out", required=True, help="folder for the leaderboard and the cache")
    # Checked by the library, so that the hidden two-scenario "smoke" suite (tests) stays out
    # of the help.
    p.add_argument(
        "--suite", default="default", metavar="{default,quick,imaging}",
        help="default: every scenario; quick: a subset for CI; imaging: rendered mp4 videos "
        "with real-camera effects, tracked (docs/imaging.md) (default: default)",
    )  # fmt: skip
    p.add_argument(
        "--scenario", action="append", default=None, metavar="NAME",
        help="only these scenarios of the suite (repeat)",
    )  # fmt: skip
    p.add_argument(
        "--repeats", type=int, default=3, help="latency runs per sensor (median, default 3)"
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    add_device_argument(p, what="learned sensors predict (batched)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    p.add_argument(
        "--force", action="store_true", help="overwrite an existing leaderboard in --out"
    )
    add_machine_argument(p)
    add_quiet_argument(p)


def _logger(args: argparse.Namespace):
    """The stage lines on stderr (nothing with ``--quiet``)."""
    if args.quiet:
        return lambda msg: None
    return lambda msg: print(f"[benchmark] {msg}", file=sys.stderr, flush=True)


def command_line(args: argparse.Namespace) -> str:
    """The canonical command that reproduces this run (recorded in the leaderboard)."""
    parts = ["vsensor", "benchmark"]
    for s in args.sensor:
        parts += ["--sensor", s]
    parts += ["--suite", args.suite]
    for s in args.scenario or ():
        parts += ["--scenario", s]
    parts += ["--out", args.out]
    if getattr(args, "machine", None):
        parts += ["--machine", args.machine]
    return " ".join(shlex.quote(p) for p in parts)


def run(args: argparse.Namespace) -> int:
    from vsensor_env.apps.benchmark import run_benchmark
    from vsensor_env.commands._io import check_device, check_output_folder

    if args.suite == "imaging":
        return _run_imaging(args)
    sensor_files = [("--sensor", s) for s in args.sensor if Path(s).is_file()]
    out = check_output_folder(
        args.out, ("leaderboard.md", "leaderboard.json"), force=args.force,
        what="the leaderboard", inputs=[*sensor_files, ("--machine", args.machine)],
    )  # fmt: skip
    report = run_benchmark(
        args.sensor,
        out,
        suite=args.suite,
        scenarios=args.scenario,
        repeats=args.repeats,
        plots=not args.no_plots,
        threads=args.threads,
        device=check_device(args.device),
        command=command_line(args),
        log=_logger(args),
        machine=machine_from_args(args),
        overwrite=args.force,  # checked again at commit time: another run's is never replaced
    )
    from vsensor_env.apps.benchmark import leaderboard_table

    print(leaderboard_table(report))
    print(f"wrote {out / 'leaderboard.md'} and {out / 'leaderboard.json'}")
    return 0


def _run_imaging(args: argparse.Namespace) -> int:
    from vsensor_env.apps.imaging_suite import render_imaging_table, run_imaging_suite
    from vsensor_env.commands._io import check_output_folder

    if getattr(args, "machine", None):
        raise ValueError("--suite imaging renders its own cameras; leave --machine out")
    out = check_output_folder(
        args.out, ("imaging.md", "imaging.json"), force=args.force, what="the imaging suite"
    )
    report = run_imaging_suite(
        args.sensor, out, scenarios=args.scenario, command=command_line(args),
        log=_logger(args),
    )  # fmt: skip
    print(render_imaging_table(report))
    print(f"wrote {out / 'imaging.md'} and {out / 'imaging.json'}")
    return 0
