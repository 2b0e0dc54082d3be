"""``vsensor reproduce``: the paper's section 3 end to end (datasets, Models 1-2, multibody
sensor, our zoo models) with a report comparing against its Table 6 and Figure 10."""

from __future__ import annotations

import argparse
import os

from vsensor_env.commands._io import add_deprecated_alias, add_device_argument, add_quiet_argument
from vsensor_env.commands._machine import add_machine_argument, machine_from_args

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper's results (datasets, training, evaluation, report)",
        description=__doc__,
    )
    p.add_argument("--out", required=True, help="output folder (datasets are cached there)")
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--quick",
        action="store_true",
        help="300 s datasets and capped epochs: a few minutes on 2 cores",
    )
    # Hidden: seconds-long run for tests and CI.
    group.add_argument("--smoke", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help="base seed (Dataset k uses seed + k - 1)")
    p.add_argument(
        "--tuned",
        metavar="PARAMS.json",
        help="tuned hyperparameters {'model1': {...}, 'model2': {...}} instead of Table 4",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        help="torch threads (default 1: small networks run faster on one)",
    )
    add_device_argument(p)
    p.add_argument(
        "--max-epochs",
        type=int,
        default=None,
        help="override the profile's epoch limit (all models)",
    )
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="SECONDS",
        help="wall-time cap per model [s] (full profile default 540; best epoch kept)",
    )
    p.add_argument(
        "--cutoff-hz", type=float, default=None, help="multibody sensor low-pass cutoff [Hz]"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="learned sensors trained at once, one process each (default: 2, or 1 on one core)",
    )
    add_deprecated_alias(p, "--jobs", "--workers", type=int)
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    add_machine_argument(p)
    add_quiet_argument(p)
    p.add_argument("--force", action="store_true", help="overwrite a previous run in --out")


def run(args: argparse.Namespace) -> int:
    from vsensor_env.apps.reproduce import read_tuned, reproduce
    from vsensor_env.commands._io import check_device, check_output_folder, check_threads
    from vsensor_env.sensors.multibody import DEFAULT_CUTOFF_HZ

    if args.threads is not None:
        check_threads(args.threads)
    check_output_folder(args.out, ("report.md", "report.json"), force=args.force, what="the run")
    profile = "smoke" if args.smoke else "quick" if args.quick else "full"
    report = reproduce(
        args.out,
        profile=profile,
        seed=args.seed,
        tuned=read_tuned(args.tuned) if args.tuned else None,
        threads=args.threads,
        device=check_device(args.device),
        max_epochs=args.max_epochs,
        time_budget_s=args.time_budget,
        cutoff_hz=DEFAULT_CUTOFF_HZ if args.cutoff_hz is None else args.cutoff_hz,
        plots=not args.no_plots,
        jobs=args.workers if args.workers is not None else min(2, os.cpu_count() or 1),
        machine=machine_from_args(args),
        progress=not args.quiet,
    )
    f = report["findings"]
    print(f"report: {args.out}/report.md")
    print(f"Model 2 beats Model 1 on all forces: {f['model2_beats_model1_on_all']}")
    if "best_zoo" in f:
        print(
            f"best zoo model {f['best_zoo']} <= half of Model 2's NRMSE on every force: "
            f"{f['best_zoo_at_most_half_of_model2']}"
        )
    return 0
