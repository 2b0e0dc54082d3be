"""``vsensor bench TARGET``: benchmarks that print fidelity, speed and accuracy figures.

Each target is a module with ``main(argv) -> int`` that parses its own options, so that
``vsensor bench physics --help`` lists the physics benchmark's options.
"""

from __future__ import annotations

import argparse
import importlib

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
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="run a benchmark (" + ", ".join(TARGETS) + ")",
        description=__doc__,
    )
    p.add_argument("target", choices=sorted(TARGETS), help="what to benchmark")
    add_quiet_argument(p)
    p.add_argument("options", nargs=argparse.REMAINDER, help="options of the target")


def run(args: argparse.Namespace) -> int:
    try:
        module = importlib.import_module(TARGETS[args.target])
    except ModuleNotFoundError as exc:
        raise ValueError(f"benchmark {args.target!r} is not available: {exc}") from exc
    # The targets print figures, no progress: --quiet (before or after TARGET) has nothing to
    # turn off there, and is taken so that scripts can pass it to every command.
    return int(module.main([o for o in args.options if o != "--quiet"]) or 0)
