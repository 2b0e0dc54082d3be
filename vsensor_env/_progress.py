"""The package's one progress bar: tqdm on stderr.

Long work (dataset generation, a render, a tracked video, a marker calibration) shows the
same bar as a zoo model's epochs: tqdm's, on stderr, redrawn at most ten times a second
(tqdm's ``mininterval``), so that stdout stays the command's result. It appears once the work
has taken :data:`DELAY_S` seconds (tqdm's ``delay``): a short run prints nothing but its
result, and a one-line error stays one line. The commands turn it off with their one
``--quiet`` flag (:func:`vsensor_env.commands._io.add_quiet_argument`).
"""

from __future__ import annotations

from typing import Any

__all__ = ["DELAY_S", "progress_bar"]

#: Seconds of work before a bar is drawn.
DELAY_S = 2.0


def progress_bar(total: int | None, *, desc: str, unit: str, enabled: bool = True) -> Any:
    """A tqdm bar over ``total`` ``unit`` (None: unknown, a counter), or one that draws
    nothing when not ``enabled``; use ``update(n)`` and ``close()``."""
    from tqdm.auto import tqdm  # lazy: only long work needs it

    return tqdm(
        total=total, desc=desc, unit=unit, smoothing=0.1, delay=DELAY_S, disable=not enabled
    )
