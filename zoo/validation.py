"""K-fold cross-validation for time series (paper sec. 2.4: 3 folds).

Folds are **contiguous blocks in the given order**, never shuffled: the data are time series and
neighbouring windows overlap (4 of 5 frames), so shuffled folds would leak near-copies of the
test windows into training. Fold ``i`` tests on block ``i`` and trains on the other blocks
(concatenated in order); the model's own ``val_fraction`` then holds out the end of that
training part for early stopping.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from zoo.base import ZooRegressor, check_X, check_y

__all__ = ["FoldEpochCallback", "cross_validate", "kfold_indices"]

#: (fold, epoch, train_loss, val_loss) hook, e.g. to report to an Optuna pruner.
FoldEpochCallback = Callable[[int, int, float, float], None]


def kfold_indices(n: int, k: int = 3) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(train_idx, test_idx)`` per fold; test blocks are contiguous and cover ``range(n)``.

    ``k`` (the number of folds) is this splitter's primary parameter and may be given
    positionally, as ``n_splits`` of scikit-learn's ``KFold(n_splits=5, *, ...)``.
    """
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 2:
        raise ValueError(f"k={k!r} must be an integer >= 2")
    if n < 2 * k:
        raise ValueError(f"{n} samples are too few for k={k} folds (need at least {2 * k})")
    edges = np.linspace(0, n, k + 1).round().astype(int)
    all_idx = np.arange(n)
    return [
        (np.r_[all_idx[:lo], all_idx[hi:]], all_idx[lo:hi])
        for lo, hi in zip(edges[:-1], edges[1:], strict=True)
    ]


def cross_validate(
    make_model: Callable[[], ZooRegressor],
    X: Any,
    y: Any,
    *,
    k: int = 3,
    seed: int = 0,
    units: str = "normalised",
    on_epoch: FoldEpochCallback | None = None,
) -> np.ndarray:
    """MAE of each of ``k`` contiguous folds, shape ``(k,)``.

    make_model: called once per fold, returns a fresh unfitted model; its ``seed`` parameter is
        set to ``seed + fold`` so the whole run is deterministic under ``seed``.
    units: "normalised" (paper units, scaled with each fold model's output scaler, which is
        fitted on that fold's training data) or "newton".
    on_epoch: optional ``(fold, epoch, train_loss, val_loss)`` hook; exceptions propagate.
    """
    if units not in ("normalised", "newton"):
        raise ValueError(f"units={units!r}; allowed: 'normalised', 'newton'")
    X = check_X(X)
    y = check_y(y, X.shape[0])
    key = "mae_normalised" if units == "normalised" else "mae_newton"
    maes = []
    for fold, (train_idx, test_idx) in enumerate(kfold_indices(X.shape[0], k)):
        model = make_model()
        if not isinstance(model, ZooRegressor):
            raise ValueError(f"make_model() must return a zoo model, got {type(model).__name__}")
        model.set_params(seed=int(seed) + fold)
        cb = None
        if on_epoch is not None:

            def cb(epoch: int, tr: float, va: float, _fold: int = fold) -> None:
                on_epoch(_fold, epoch, tr, va)

        model.fit(X[train_idx], y[train_idx], epoch_callback=cb)
        maes.append(model.evaluate(X[test_idx], y[test_idx])[key])
    return np.asarray(maes, dtype=np.float64)
