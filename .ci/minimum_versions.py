"""Print pip requirements that pin every runtime dependency of pyproject.toml (the core and
the ``all`` extras) to the minimum it declares (``name>=X`` -> ``name==X``), for the
dependencies whose markers hold here.

torch is left out: its minimum on the package index is a CUDA build of several GiB; the
minimum-versions job installs the CPU wheel this project's machines keep (TORCH_SPEC) instead.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from pip._vendor.packaging.requirements import Requirement  # pip's own packaging: always here

try:
    import tomllib
except ImportError:  # Python 3.10: pip vendors tomli
    from pip._vendor import tomli as tomllib

LEFT_OUT = {"torch"}


def minimum_pins(pyproject: Path) -> list[str]:
    project = tomllib.loads(pyproject.read_text())["project"]
    extras = project.get("optional-dependencies", {})
    deps = list(project["dependencies"])
    for line in extras.get("all", []):  # "fourbarvision[learned,tune,rl]"
        deps += [d for extra in Requirement(line).extras for d in extras[extra]]
    pins: list[str] = []
    for line in deps:
        req = Requirement(line)
        if req.marker is not None and not req.marker.evaluate():
            continue
        if req.name in LEFT_OUT:
            continue
        floors = [s.version for s in req.specifier if s.operator == ">="]
        if len(floors) != 1 or not re.fullmatch(r"[0-9][0-9.]*", floors[0]):
            raise SystemExit(f"{line!r}: declare exactly one numeric lower bound (>=X)")
        pin = f"{req.name}=={floors[0]}"
        if pin not in pins:
            pins.append(pin)
    return pins


if __name__ == "__main__":
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1]
    print("\n".join(minimum_pins(root / "pyproject.toml")))
