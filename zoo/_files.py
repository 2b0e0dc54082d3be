"""Output files that appear whole or not at all.

:func:`replace_on_success` hands out temporary names next to the final ones; the files are
moved into place only when the block ends normally, and deleted when it raises (Ctrl-C
included). An interrupted or failed writer therefore never leaves a partial file, nor a
temporary one, and an existing file is only replaced by a complete one. With
``overwrite=False`` the move is create-exclusive: of two writers racing to one new name, one
wins and the other gets :class:`OutputExistsError`, never a silent replace.
"""

from __future__ import annotations

import errno
import os
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

__all__ = ["NoRoomError", "OutputExistsError", "replace_on_success"]


#: Write errors that mean "no room": a full disk, a quota, a file-size limit.
_NO_SPACE = {errno.ENOSPC, errno.EFBIG, getattr(errno, "EDQUOT", errno.ENOSPC)}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


class NoRoomError(OSError):
    """No room to write (a full disk, a quota, a file-size limit): nothing was written."""

    def __init__(self, code: int, reason: str, outputs: Sequence[Path]) -> None:
        shown = ", ".join(repr(str(f)) for f in outputs)
        super().__init__(
            code,
            f"cannot write {shown}: {reason} (is the disk full, or a file-size limit set?); "
            "nothing was written",
        )
        self.reason = reason


class OutputExistsError(FileExistsError):
    """An output that did not exist when the work started appeared before it was committed
    (another writer): nothing of this run was moved into place."""


def _commit_exclusive(pairs: list[tuple[Path, Path]]) -> None:
    """Move each temporary file onto its final name only if that name is still free (a hard
    link is create-exclusive); all or none: on a clash the links already made are undone."""
    linked: list[Path] = []
    try:
        for tmp, final in pairs:
            try:
                os.link(tmp, final)
            except FileExistsError:
                raise OutputExistsError(
                    f"{str(final)!r} was written by another run while this one worked; "
                    "nothing of this run was kept (pass --force to replace it)"
                ) from None
            except OSError:  # no hard links on this file system: the best check it allows
                if final.exists():
                    raise OutputExistsError(
                        f"{str(final)!r} was written by another run while this one worked; "
                        "nothing of this run was kept (pass --force to replace it)"
                    ) from None
                os.replace(tmp, final)
            linked.append(final)
    except BaseException:
        for final in linked:
            final.unlink(missing_ok=True)
        raise


@contextmanager
def replace_on_success(
    *paths: str | os.PathLike, overwrite: bool | Sequence[bool] = True, mode: int | None = None
) -> Iterator[list[Path]]:
    """Temporary paths (same folder, same suffix, hidden names) for ``paths``, in order.

    On normal exit each temporary file is flushed to disk, given the permissions a plain
    ``open()`` would give (mkstemp makes 0600), or ``mode``, and moved onto its final path;
    on an exception every temporary file is deleted and the final paths are left as they
    were. ``overwrite=False`` (or False at a path's place in a sequence): a final path that
    exists by then is never replaced (:class:`OutputExistsError`, and none of ``paths`` is
    written).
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
        try:
            yield list(temps)
        except OSError as exc:
            if exc.errno not in _NO_SPACE or (exc.filename and not isinstance(exc, NoRoomError)):
                raise
            # The writer's errno names no file: say which outputs (the outermost block's, when
            # these are nested) and that none is kept.
            raise NoRoomError(exc.errno, getattr(exc, "reason", exc.strerror), finals) from None
        mode = 0o666 & ~_umask() if mode is None else mode
        for tmp in temps:
            fd = os.open(tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.chmod(tmp, mode)
        replace = [overwrite] * len(finals) if isinstance(overwrite, bool) else list(overwrite)
        if len(replace) != len(finals):
            raise ValueError(f"overwrite has {len(replace)} entries for {len(finals)} paths")
        # The create-exclusive ones first: on a clash nothing at all is moved into place.
        _commit_exclusive([(t, f) for t, f, r in zip(temps, finals, replace) if not r])
        for tmp, final, r in zip(temps, finals, replace):
            if r:
                os.replace(tmp, final)
    finally:
        for tmp in temps:  # those not moved: the block failed or was interrupted
            try:
                tmp.unlink()
            except FileNotFoundError:
                pass
