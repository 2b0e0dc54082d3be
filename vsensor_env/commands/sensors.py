"""``vsensor sensors``: every sensor available by name, one per line: name, kind (physics,
learned or reference), description. Any of them goes where a sensor file does (``--sensor``)."""

from __future__ import annotations

import argparse

from vsensor_env.commands._io import add_quiet_argument

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sensors", help="list the sensors available by name", description=__doc__)
    add_quiet_argument(p)


def run(args: argparse.Namespace) -> int:
    from vsensor_env.sensors.registry import available_sensors

    entries = available_sensors()
    width = max(len(e.name) for e in entries)
    for e in entries:
        print(f"{e.name:<{width}}  {e.kind:<9}  {e.description}")
    return 0
