"""Training learned sensors: :func:`train_sensor` fits a sensor pipeline on a dataset, with an
optional wall-time budget, and records what it did in the sensor's ``info``.

Like ``vsensor train``, it sets torch's thread count on purpose (one thread by default: the
small zoo networks train several times faster on one thread than on torch's default, which
oversubscribes a shared machine) and shows a progress bar over epochs; ``threads=None`` and
``progress=False`` leave torch and the terminal alone.

The budget exists because the paper-scale runs (1000 epochs, patience 50) do not fit a CI or
laptop time box: training stops after the epoch that crosses ``time_budget_s`` and keeps the
best validation epoch, exactly as early stopping does.
"""

from __future__ import annotations

import contextlib
import copy
import math
import time
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from vsensor_env.sensors.pipeline import SensorPipeline

__all__ = ["train_sensor"]


class _TimeUp(Exception):
    """Raised from the epoch callback when the training time budget is spent."""


def train_sensor(
    sensor: SensorPipeline,
    data: Mapping[str, Any],
    *,
    time_budget_s: float | None = None,
    source: str = "",
    threads: int | None = 1,
    progress: bool = True,
) -> SensorPipeline:
    """Fit ``sensor`` (a learned one) on a dataset dict; returns it, trained.

    Arguments:
        sensor: e.g. :func:`~vsensor_env.sensors.registry.sensor_from_regressor` of an
            unfitted zoo model; its mechanism and frame rate must be the dataset's.
        data: a dataset (``points``, ``reactions``, ``episode``, ``metadata``).
        time_budget_s: wall-time cap [s] (None: the regressor's own stopping rules only).
        source: what ``data`` is, for ``sensor.info["trained_on"]``.
        threads: torch threads while training (restored afterwards); the regressor's own
            ``threads`` parameter wins when it is set. None: torch's current setting.
        progress: a progress bar over epochs (the regressor's ``verbose=1``) on stderr.
    """
    from vsensor_env.datasets.format import dataset_frame_rate, dataset_mechanism

    sensor.check_compatible(
        mechanism=dataset_mechanism(data), frame_rate=dataset_frame_rate(data),
        source=source or "the training data",
    )  # fmt: skip
    regressor = getattr(sensor.estimator, "regressor", None)
    if regressor is None:
        raise ValueError(f"sensor {sensor.name!r} ({sensor.kind}) has nothing to train")
    if time_budget_s is not None and not (math.isfinite(time_budget_s) and time_budget_s > 0):
        raise ValueError(f"time_budget_s={time_budget_s!r} must be a positive number of seconds")
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise ValueError(f"threads={threads!r} must be an integer >= 1 or None")
    with _training_settings(regressor, threads=threads, progress=progress):
        _fit(sensor, regressor, data, time_budget_s=time_budget_s, source=source)
    return sensor


@contextlib.contextmanager
def _training_settings(regressor: Any, *, threads: int | None, progress: bool) -> Iterator[None]:
    """torch's thread count and the regressor's progress bar for one training, put back after
    (the regressor's ``verbose`` is a constructor argument, so it must come back as given)."""
    import torch

    old_threads, old_verbose = torch.get_num_threads(), regressor.verbose
    want = regressor.threads if regressor.threads is not None else threads
    try:
        if want is not None:
            torch.set_num_threads(int(want))  # on purpose: see the module docstring
        if progress and not regressor.verbose:
            regressor.verbose = 1
        yield
    finally:
        regressor.verbose = old_verbose
        torch.set_num_threads(old_threads)


def _fit(
    sensor: SensorPipeline,
    regressor: Any,
    data: Mapping[str, Any],
    *,
    time_budget_s: float | None,
    source: str,
) -> None:
    start = time.perf_counter()
    best: dict[str, Any] = {"loss": math.inf, "state": None, "epoch": -1}
    hist: dict[str, list[float]] = {"train_loss": [], "val_loss": []}

    def on_epoch(epoch: int, train_loss: float, val_loss: float) -> None:
        hist["train_loss"].append(train_loss)
        hist["val_loss"].append(val_loss)
        if math.isfinite(val_loss) and val_loss < best["loss"]:
            state = copy.deepcopy(regressor.module_.state_dict())
            best.update(loss=val_loss, epoch=epoch, state=state)
        if time_budget_s is not None and time.perf_counter() - start > time_budget_s:
            raise _TimeUp

    try:
        sensor.fit(data["points"], data["reactions"], episode=data.get("episode"),
                   epoch_callback=on_epoch)  # fmt: skip
    except _TimeUp:
        # Stopped between epochs: restore the best one, as early stopping would.
        if best["state"] is not None:
            regressor.module_.load_state_dict(best["state"])
        regressor.module_.eval()
        regressor.refresh_fast_path()
        regressor.best_val_loss_ = best["loss"]
        regressor.history_ = {
            **hist,
            "best_epoch": best["epoch"],
            "n_epochs": len(hist["train_loss"]),
            "stop_reason": "time_budget",
        }
        sensor.estimator.window = int(regressor.window_)
        sensor.reset()
    h = getattr(regressor, "history_", {})
    sensor.info.update(
        trained_on=source,
        train_seconds=round(time.perf_counter() - start, 3),
        epochs=h.get("n_epochs"),
        best_epoch=h.get("best_epoch"),
        stop_reason=h.get("stop_reason"),
        best_val_loss=float(getattr(regressor, "best_val_loss_", np.nan)),
        time_budget_s=time_budget_s,
    )
