"""Output files that appear whole or not at all (:func:`zoo._files.replace_on_success`), and
names read from files made safe to use: as a file name inside a chosen folder, and as text for
a terminal or a Markdown table.

A sensor's ``name`` (or a scenario's) comes from a file anyone may have written; it is a label,
never a path, and never terminal control input. ``replace_on_success`` lives in the zoo, the
leaf library both packages import, so that checkpoints, sensor files, datasets, videos and
metrics share one write-then-rename implementation.
"""

from __future__ import annotations

import os
import re
import unicodedata
from pathlib import Path

from zoo._files import OutputExistsError, replace_on_success

__all__ = [
    "VIDEO_SUFFIXES",
    "OutputExistsError",
    "file_label",
    "markdown_cell",
    "parse_nested",
    "path_inside",
    "printable",
    "read_text_file",
    "replace_on_success",
]

#: Containers the mp4v videos are written in (OpenCV picks the container from the suffix;
#: .gif, .png or .jpg names give image sequences or nothing readable).
VIDEO_SUFFIXES = (".mp4", ".mkv", ".avi")

#: The longest label used in a file name (file systems take 255 bytes; room for affixes).
MAX_FILE_LABEL = 96


def printable(text: object) -> str:
    """``text`` safe to print on a terminal: control characters (escape sequences, carriage
    returns, newlines, bidi overrides) shown as ``\\x1b``-style escapes instead of acting."""
    out = []
    for ch in str(text):
        if unicodedata.category(ch) in ("Cc", "Cf", "Zl", "Zp") and ch != "\t":
            out.append(ch.encode("unicode_escape").decode("ascii"))
        else:
            out.append(ch)
    return "".join(out)


def markdown_cell(text: object) -> str:
    """``text`` for one cell of a Markdown table: printable, one line, ``|`` escaped."""
    return printable(text).replace("\t", " ").replace("|", "\\|")


def file_label(label: object) -> str:
    """``label`` as one file-name component: letters, digits, ``.``, ``-`` and ``_`` only
    (anything else becomes ``_``), no leading dot, at most :data:`MAX_FILE_LABEL` characters.
    Never a path: ``x/../../ESCAPED`` becomes ``x_.._.._ESCAPED``."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", unicodedata.normalize("NFKC", str(label)))
    name = name.lstrip(".")[:MAX_FILE_LABEL]
    return name or "unnamed"


def path_inside(folder: str | os.PathLike, name: str) -> Path:
    """``folder / name``, refused (ValueError) unless it resolves inside ``folder``."""
    base = Path(folder).resolve()
    path = (base / name).resolve()
    if path.parent != base and base not in path.parents:
        raise ValueError(f"{printable(name)!r} would be written outside {str(folder)!r}")
    return Path(folder) / path.relative_to(base)


#: The largest text file (machine file, parameters JSON) read whole: far above any real one.
MAX_TEXT_BYTES = 4 << 20


def read_text_file(path: str | os.PathLike, *, what: str) -> str:
    """A small text file read whole, refused above :data:`MAX_TEXT_BYTES` (``what`` names it)."""
    p = Path(path)
    size = p.stat().st_size
    if size > MAX_TEXT_BYTES:
        raise ValueError(
            f"{what} {str(p)!r} is {size:,} bytes; at most {MAX_TEXT_BYTES:,} are read (is it "
            "the right file?)"
        )
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what} {str(p)!r} is not UTF-8 text ({exc.reason})") from None


def parse_nested(parse, text: str, *, source: str):
    """``parse(text)`` (``json.loads``, ``tomllib.loads``) with nesting too deep for the
    parser's recursion as a one-line ``ValueError`` naming ``source``."""
    try:
        return parse(text)
    except RecursionError:
        raise ValueError(
            f"{source}: nested too deeply to be read (a damaged or crafted file)"
        ) from None
