"""A rendered run's ground truth (``vsensor render``'s ``*_truth.csv``) for the commands that
score what they estimated against it: ``vsensor track --truth`` and ``vsensor watch --truth``,
with the benchmark's scoring function, from frame 0."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["read_truth", "run_force_names", "truth_score_text"]


def run_force_names(machine: Any, sensor: str | None) -> tuple[str, ...]:
    """The reactions the run will report, known before tracking: the machine's linkage's, a
    sensor file's, else the default four-bar's (what a built-in sensor is made for)."""
    from vsensor_env.physics.mechanism import FourBarMechanism

    if machine is not None:
        return tuple(machine.mechanism.reaction_names)
    if sensor and Path(sensor).is_file():
        try:
            from vsensor_env.sensors.pipeline import SensorPipeline

            return tuple(SensorPipeline.load(sensor).mechanism.reaction_names)
        except (ValueError, OSError, KeyError):
            pass  # not a sensor file: the command says why, in its own words
    return tuple(FourBarMechanism.reaction_names)


def read_truth(path: str, names: tuple[str, ...], *, flag: str = "--truth") -> dict:
    """The ground-truth CSV of ``vsensor render`` (time and the linkage's forces ``names``),
    checked."""
    from vsensor_env.apps.video import force_columns, read_csv_columns

    if not Path(path).is_file():
        what = "is a directory" if Path(path).is_dir() else "does not exist"
        raise FileNotFoundError(f"{flag} {path!r} {what}")
    try:
        truth = read_csv_columns(path)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(
            f"{flag} {path!r} is not a numeric CSV (the *_truth.csv of vsensor render): {exc}"
        ) from exc
    missing = [c for c in ("time_s", *force_columns(names)) if c not in truth]
    if missing:
        raise ValueError(f"{flag} {path!r} has no column(s) {missing} (vsensor render's CSV has)")
    if truth["time_s"].size == 0:  # else nothing is scored, without a word (track)
        raise ValueError(f"{flag} {path!r} has no rows: give vsensor render's whole *_truth.csv")
    return truth


def truth_score_text(
    truth: dict, forces: Any, names: tuple[str, ...], *, flag: str = "--truth"
) -> str | None:
    """``"RMSE vs truth over ...: F_xA ... N (... % p-p), ..."``: the (n, forces) estimates
    [N] of frames 0..n-1 (NaN: none) scored against ``truth`` by the benchmark's scoring from
    frame 0, over the frames both have; None where no frame has an estimate."""
    from vsensor_env.apps.video import force_columns
    from vsensor_env.evaluation.metrics import score_estimates, scored_frames_text

    forces = np.asarray(forces, dtype=float)
    columns = force_columns(names)
    missing = [c for c in columns if c not in truth]
    if missing:
        raise ValueError(f"{flag} has no column(s) {missing} (the sensor's)")
    m = min(forces.shape[0], truth["time_s"].shape[0])
    true = np.stack([truth[c][:m] for c in columns], axis=1)
    score = score_estimates(true, forces[:m], names=names)
    if "metrics" not in score:
        return None
    per_force = [score["metrics"][f] for f in names]
    return f"RMSE vs truth over {scored_frames_text(score)}: " + ", ".join(
        f"{c[:-2]} {s['rmse']:.3f} N ({s['nrmse_pct']:.1f} % p-p)"
        for c, s in zip(columns, per_force)
    )
