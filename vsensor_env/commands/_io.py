"""Output-path rules shared by every command: checked before any work, never overwritten
without ``--force``."""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

__all__ = [
    "add_device_argument",
    "check_device",
    "check_output",
    "check_output_folder",
    "check_threads",
]


def check_output(path: str | Path, *, force: bool) -> Path:
    """The output file ``path``, checked before the work: its folder exists and takes new
    files, it is not a folder itself, and an existing file is only replaced with ``--force``."""
    out = Path(path)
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


def check_output_folder(out: str | Path, names: tuple[str, ...], *, force: bool, what: str) -> Path:
    """The report folder ``out`` (``--out``), checked before the work: not a file, and the
    report files ``names`` already in it only replaced with ``--force`` (a new folder is made
    at the end); ``what`` says what the folder is for."""
    folder = Path(out)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"--out {str(out)!r} is a file; give a folder for {what}")
    if folder.is_dir():
        for name in names:
            check_output(folder / name, force=force)
    return folder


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
