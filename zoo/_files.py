"""Output files that appear whole or not at all.

:func:`replace_on_success` hands out temporary names next to the final ones; the files are
moved into place only when the block ends normally, and deleted when it raises (Ctrl-C
included). An interrupted or failed writer therefore never leaves a partial file, nor a
temporary one, and an existing file is only replaced by a complete one.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["replace_on_success"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def replace_on_success(*paths: str | os.PathLike) -> Iterator[list[Path]]:
    """Temporary paths (same folder, same suffix, hidden names) for ``paths``, in order.

    On normal exit each temporary file is flushed to disk, given the permissions a plain
    ``open()`` would give (mkstemp makes 0600) and moved onto its final path; on an exception
    every temporary file is deleted and the final paths are left as they were.
    """
    finals = [Path(p) for p in paths]
    temps: list[Path] = []
    try:
        for final in finals:
            folder = final.parent if str(final.parent) else Path(".")
            fd, tmp = tempfile.mkstemp(
                prefix=f".{final.stem}.", suffix=f".partial{final.suffix}", dir=folder
            )
            os.close(fd)
            temps.append(Path(tmp))
        yield list(temps)
        mode = 0o666 & ~_umask()
        for tmp in temps:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.chmod(tmp, mode)
        for tmp, final in zip(temps, finals):
            os.replace(tmp, final)
    finally:
        for tmp in temps:  # those not moved: the block failed or was interrupted
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
