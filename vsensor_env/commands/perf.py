"""``vsensor perf TARGET``: the package's own performance figures (speed, fidelity, accuracy)
that BENCHMARKS.md quotes.

Each target is a module with ``main(argv) -> int`` that parses its own options, so that
``vsensor perf physics --help`` lists the physics target's options. ``perf`` was called
``bench``, one letter from ``vsensor benchmark`` (which scores sensors on a suite of
scenarios); ``vsensor bench`` still works and warns.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from vsensor_env.commands._io import add_quiet_argument

__all__ = [
    "TARGETS",
    "add_parser",
    "run",
]

#: target -> module with ``main(argv)``.
TARGETS: dict[str, str] = {
    "physics": "vsensor_env.benchmarks.physics",
    "analytic": "vsensor_env.benchmarks.analytic",
    "env": "vsensor_env.benchmarks.env",
    "datasets": "vsensor_env.benchmarks.datasets",
    "zoo": "vsensor_env.benchmarks.zoo",
    "video": "vsensor_env.benchmarks.video",
    "live": "vsensor_env.benchmarks.live",
    "rl": "vsensor_env.benchmarks.rl",
    "sensors": "vsensor_env.benchmarks.sensors",
    "tune": "vsensor_env.benchmarks.tune",
    "slider-crank": "vsensor_env.benchmarks.slider_crank",
    "start-limit": "vsensor_env.benchmarks.start_limit",
    "transient-limit": "vsensor_env.benchmarks.transient_limit",
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "perf",
        help="the package's speed and fidelity figures (" + ", ".join(TARGETS) + ")",
        description=__doc__,
    )
    _arguments(p)
    # The old name: not listed (no help), warns when run.
    _arguments(sub.add_parser("bench", description=__doc__))


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", choices=sorted(TARGETS), help="what to measure")
    add_quiet_argument(p)
    p.add_argument("options", nargs=argparse.REMAINDER, help="options of the target")


def run(args: argparse.Namespace) -> int:
    if getattr(args, "command", "perf") == "bench":
        print("vsensor: warning: bench is deprecated; use vsensor perf", file=sys.stderr)
    try:
        module = importlib.import_module(TARGETS[args.target])
    except ModuleNotFoundError as exc:
        raise ValueError(f"perf target {args.target!r} is not available: {exc}") from exc
    # The targets print figures, no progress: --quiet (before or after TARGET) has nothing to
    # turn off there, and is taken so that scripts can pass it to every command.
    return int(module.main([o for o in args.options if o != "--quiet"]) or 0)
