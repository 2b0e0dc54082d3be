"""Output-path rules shared by every command: checked before any work, never overwritten
without ``--force``."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "IMAGE_SUFFIXES",
    "OneSensor",
    "PLOT_SUFFIXES",
    "VIDEO_SUFFIXES",
    "add_deprecated_alias",
    "add_device_argument",
    "add_figures_out_argument",
    "add_quiet_argument",
    "check_device",
    "check_not_input",
    "check_output",
    "check_output_folder",
    "check_suffix",
    "check_threads",
    "parse_figures_args",
    "write_figures",
]

from vsensor_env._files import VIDEO_SUFFIXES

#: Files each writer makes: OpenCV images (previews), matplotlib figures (and mp4v videos).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
PLOT_SUFFIXES = (".png", ".pdf", ".svg")

#: What commands read: flag -> path (None: not given), or (flag, path) pairs.
Inputs = Mapping[str, "str | os.PathLike | None"] | Sequence[tuple[str, "str | os.PathLike | None"]]


def _same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` are one file (by any path: links, ``..``, symlinks)."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet): compare where they would be
        return a.resolve() == b.resolve()


def check_suffix(path: str | Path, allowed: tuple[str, ...], *, flag: str, what: str) -> None:
    """Refuse, before the work, an output whose name asks for a format the writer cannot make
    (``--plot out.csv2``, ``--preview prev.txt``, ``--out demo.gif``)."""
    suffix = Path(path).suffix.lower()
    if suffix not in allowed:
        raise ValueError(
            f"{flag} {str(path)!r}: {what} can be written as {', '.join(allowed)}; "
            f"{suffix or 'no extension'} is not one of them"
        )


def check_not_input(out: str | Path, inputs: Inputs, *, flag: str = "--out") -> None:
    """Refuse an output that is one of the command's inputs (``--force`` or not): writing it
    would destroy what the command reads."""
    for name, given in inputs.items() if isinstance(inputs, Mapping) else inputs:
        if given is not None and _same_file(Path(out), Path(given)):
            raise ValueError(
                f"{flag} {str(out)!r} is the {name} file {str(given)!r}: writing it would "
                f"replace an input; give another {flag}"
            )


def check_output(
    path: str | Path, *, force: bool, inputs: Inputs | None = None, flag: str = "--out"
) -> Path:
    """The output file ``path``, checked before the work: its folder exists and takes new
    files, it is not a folder itself, it is none of ``inputs`` (flag -> path of what the
    command reads), and an existing file is only replaced with ``--force``."""
    out = Path(path)
    check_not_input(out, inputs or {}, flag=flag)
    if out.is_dir():
        raise ValueError(f"{str(out)!r} is a directory; give a file name")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"folder {str(out.parent)!r} of {str(out)!r} does not exist")
    if out.exists() and not force:
        raise ValueError(f"{str(out)!r} exists; pass --force to overwrite it")
    try:  # the one reliable test (permissions, read-only mounts, root): create a file there
        with tempfile.NamedTemporaryFile(dir=out.parent, prefix=f".{out.name}.", suffix=".check"):
            pass
    except OSError as exc:
        raise ValueError(
            f"cannot write {str(out)!r}: folder {str(out.parent)!r} does not take new files "
            f"({exc.strerror or exc})"
        ) from exc
    return out


def check_output_folder(
    out: str | Path, names: tuple[str, ...], *, force: bool, what: str, inputs: Inputs | None = None
) -> Path:
    """The report folder ``out`` (``--out``), checked before the work: not a file, and the
    report files ``names`` already in it only replaced with ``--force`` (a new folder is made
    at the end), none of them one of ``inputs``; ``what`` says what the folder is for."""
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--out {str(out)!r} is a file; give a folder for {what}")
    for name in names:
        check_not_input(folder / name, inputs or {})
    if folder.is_dir():
        for name in names:
            check_output(folder / name, force=force)
    return folder


#: What ``--quiet`` means, on every command.
QUIET_HELP = "no progress output on stderr (results, warnings and errors are still printed)"


def add_quiet_argument(p: argparse.ArgumentParser) -> None:
    """``--quiet``, the one switch for progress output (bars, status and stage lines on
    stderr), with the same meaning on every command; a command that prints no progress takes
    it too, so that scripts can pass it to any command."""
    p.add_argument("--quiet", action="store_true", help=QUIET_HELP)


def add_figures_out_argument(p: argparse.ArgumentParser) -> None:
    """``--out PATH`` of a ``vsensor perf`` target (its figures as JSON; ``--json PATH`` is the
    old spelling) and ``--force``; parse them with :func:`parse_figures_args`."""
    p.add_argument("--out", metavar="PATH", help="also write the figures to PATH as JSON")
    add_deprecated_alias(p, "--json", "--out")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")


def figures_parser(prog: str, description: str | None) -> argparse.ArgumentParser:
    """The parser of a ``vsensor perf`` target with no options but ``--out``/``--force``: its
    module docstring as the description, kept as written."""
    parser = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_figures_out_argument(parser)
    return parser


def parse_figures_args(
    parser: argparse.ArgumentParser, argv: list[str] | None
) -> argparse.Namespace:
    """A ``vsensor perf`` target's arguments, with its ``--out`` checked before the work: an
    existing file without ``--force`` is refused at once, not after a long run."""
    args = parser.parse_args(argv)
    if args.out:
        check_output(args.out, force=args.force)
    return args


def write_figures(out: str | os.PathLike, figures: Any) -> None:
    """A ``vsensor perf`` target's ``figures`` as JSON at ``out``, whole or not at all: a value
    JSON cannot hold (or a full disk) raises and leaves no half-written file behind."""
    import json

    from vsensor_env._files import replace_on_success

    with replace_on_success(out) as (tmp,):
        with open(tmp, "w") as fh:
            json.dump(figures, fh, indent=2)


def add_device_argument(p: argparse.ArgumentParser, *, what: str = "learned models train") -> None:
    """``--device``: where torch work runs (``zoo.base.resolve_device`` checks it)."""
    p.add_argument(
        "--device",
        default="cpu",
        metavar="DEVICE",
        help=f"where {what}: cpu (default), cuda, cuda:N, mps or auto",
    )


def check_device(device: str) -> str:
    """``--device``, checked up front (before any work) with the fix in the message."""
    if device == "cpu":  # always there; and the physics sensors run without torch
        return device
    from zoo.base import resolve_device

    try:
        resolve_device(device)
    except ValueError as exc:
        raise ValueError(f"--device: {exc}") from exc
    return device


def check_threads(threads: int, *, flag: str = "--threads") -> int:
    """A torch thread count between 1 and the CPUs this process may use (torch crashes on
    absurd counts, and more threads than CPUs never help)."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    cpus = max(1, cpus or 1)
    if not 1 <= threads <= cpus:
        raise ValueError(f"{flag}={threads} must be between 1 and {cpus} (the CPUs available)")
    return threads


class _DeprecatedOption(argparse.Action):
    """An old spelling of an option: does what the new one does, and says so on stderr."""

    def __init__(self, option_strings, dest, *, new: str, **kwargs) -> None:
        self.new = new
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        print(f"{parser.prog}: warning: {option_string} is deprecated; use {self.new}",
              file=sys.stderr)  # fmt: skip
        setattr(namespace, self.dest, self.const if self.nargs == 0 else values)


class _DefaultName(str):
    """A default sensor name as an object of its own (a typed ``kalman`` may be the same
    interned string as the default)."""


class OneSensor(argparse.Action):
    """``--sensor`` of a command that runs one sensor (track, evaluate, watch, perf video and
    live): given twice, argparse would keep the last one without a word, and a user comparing
    two sensors would get one; so a second is refused with the command that compares."""

    def __init__(self, option_strings, dest, *, default: Any = None, **kwargs) -> None:
        if isinstance(default, str):  # its own object, so that `is` tells it from a typed value
            default = _DefaultName(default)
        super().__init__(option_strings, dest, default=default, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        first = getattr(namespace, self.dest, None)
        if first is not None and first is not self.default:
            parser.error(
                f"{option_string} given twice ({first!r} and {values!r}): this command runs "
                "one sensor; compare several with vsensor benchmark --sensor A --sensor B"
            )
        setattr(namespace, self.dest, values)


def add_deprecated_alias(
    p: Any,
    old: str,
    new: str,
    *,
    dest: str | None = None,
    flag: bool = False,
    type: Any = None,
    const: Any = True,
) -> None:
    """Keep ``old`` working as a hidden spelling of ``new`` (one vocabulary across commands:
    ``--workers``, ``--num-envs``, ``--sensor``, ``--quiet``), with a warning. ``flag``: ``old``
    takes no value and sets ``const`` (``--no-prune`` is ``--pruner none``)."""
    dest = dest or new.split()[0].lstrip("-").replace("-", "_")
    kwargs: dict[str, Any] = {"nargs": 0, "const": const} if flag else {"type": type}
    p.add_argument(old, dest=dest, action=_DeprecatedOption, new=new, help=argparse.SUPPRESS,
                   default=argparse.SUPPRESS, **kwargs)  # fmt: skip
