"""``vsensor init``: write a commented machine file with the defaults, to edit for your machine.

The template describes the default linkage and the paper's Table 1 camera, so it loads back to
exactly the default env. Edit it, then ``vsensor check machine.toml``. Example::

    vsensor init --out machine.toml
    vsensor init --type slider-crank --out press.toml

``docs/your_machine.md`` walks through every key and the whole workflow.
"""

from __future__ import annotations

import argparse

from vsensor_env.commands._io import add_quiet_argument

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "init",
        help="write a machine file template (your linkage, camera and markers)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", required=True, help="machine file to write (.toml; .json: JSON)")
    p.add_argument(
        "--type",
        choices=("four-bar", "slider-crank"),
        default="four-bar",
        help="the mechanism: a four-bar linkage (default) or a slider-crank (press, pump)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    add_quiet_argument(p)


def run(args: argparse.Namespace) -> int:
    from vsensor_env.commands._io import check_output
    from vsensor_env.machine import Machine, write_machine

    out = check_output(args.out, force=args.force)
    write_machine(Machine.default(args.type), out)
    print(f"wrote {out}: the default {args.type} machine; edit it, then: vsensor check {out}")
    return 0
