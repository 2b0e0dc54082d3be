"""Hyperparameter presets, including the paper's Table 4 (window of 5 frames, MAE in
normalised units)."""

from __future__ import annotations

from typing import Any

__all__ = ["DEFAULT_PRUNER", "PAPER_TABLE4", "PRUNERS", "preset"]

#: Optuna pruners of :mod:`zoo.tuning` (see its docstring); here, without torch, so that the
#: CLI can list them at start-up.
PRUNERS: tuple[str, ...] = ("sha", "median", "none")
#: ``"sha"`` halves the CPU per trial (BENCHMARKS.md), but it writes the journal every epoch of
#: fold 0, so a worker SIGKILLed mid-run is likely to hold its lock (30 s grace period).
DEFAULT_PRUNER = "median"

#: Paper Table 4: the hyperparameters selected by the Bayesian search, and the MAE reached.
#: Model 1 was trained on the ideal simulation data (Dataset 1), Model 2 on the data with
#: camera uncertainties (Dataset 2). "nl" = n_layers, "nn" = n_neurons.
PAPER_TABLE4: dict[str, dict[str, Any]] = {
    "paper-model1": {
        "model": "mlp",
        "window": 5,
        "params": {
            "optimizer": "Adadelta",
            "batch_size": 134,
            "lr": 0.0541,
            "n_layers": 5,
            "n_neurons": 116,
        },
        "paper_mae_normalised": 0.00386,
    },
    "paper-model2": {
        "model": "mlp",
        "window": 5,
        "params": {
            "optimizer": "Adam",
            "batch_size": 3127,
            "lr": 0.00032,
            "n_layers": 10,
            "n_neurons": 88,
        },
        "paper_mae_normalised": 0.00554,
    },
}


def preset(name: str) -> dict[str, Any]:
    """A copy of preset ``name`` ("paper-model1", "paper-model2")."""
    if name not in PAPER_TABLE4:
        raise ValueError(f"unknown preset {name!r}; available: {', '.join(PAPER_TABLE4)}")
    entry = PAPER_TABLE4[name]
    return {**entry, "params": dict(entry["params"])}
