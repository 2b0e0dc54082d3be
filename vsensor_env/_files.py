"""Output files that appear whole or not at all: :func:`zoo._files.replace_on_success`.

It lives in the zoo, the leaf library both packages import, so that checkpoints, sensor files,
datasets, videos and metrics share one write-then-rename implementation.
"""

from __future__ import annotations

from zoo._files import replace_on_success

__all__ = ["replace_on_success"]
