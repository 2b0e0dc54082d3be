"""Scoring estimated forces: per-force metrics and tables (:mod:`~vsensor_env.evaluation.metrics`)
and the paper's figures (:mod:`~vsensor_env.evaluation.plots`, imports matplotlib)."""

from __future__ import annotations

from vsensor_env.evaluation.metrics import (
    FORCE_NAMES,
    METRIC_NAMES,
    METRIC_UNITS,
    PAPER_TABLE6_RMSE,
    common_finite_mask,
    force_metrics,
    metrics_table,
    paper_ratio,
    ratio_rows,
    write_metrics,
)

__all__ = [
    "FORCE_NAMES",
    "METRIC_NAMES",
    "METRIC_UNITS",
    "PAPER_TABLE6_RMSE",
    "common_finite_mask",
    "force_metrics",
    "metrics_table",
    "paper_ratio",
    "ratio_rows",
    "write_metrics",
]
