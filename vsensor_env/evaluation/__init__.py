"""Scoring estimated forces: per-force metrics and tables (:mod:`~vsensor_env.evaluation.metrics`)
and the paper's figures (:mod:`~vsensor_env.evaluation.plots`, imports matplotlib)."""

from __future__ import annotations

from vsensor_env.evaluation.metrics import (
    CALIBRATION_NAMES,
    FORCE_NAMES,
    METRIC_NAMES,
    METRIC_UNITS,
    PAPER_TABLE6_RMSE,
    calibration_metrics,
    common_finite_mask,
    force_metrics,
    gaussian_coverage,
    metrics_table,
    paper_ratio,
    ratio_rows,
    reliability_curve,
    write_metrics,
)

__all__ = [
    "CALIBRATION_NAMES",
    "FORCE_NAMES",
    "METRIC_NAMES",
    "METRIC_UNITS",
    "PAPER_TABLE6_RMSE",
    "calibration_metrics",
    "common_finite_mask",
    "force_metrics",
    "gaussian_coverage",
    "metrics_table",
    "paper_ratio",
    "ratio_rows",
    "reliability_curve",
    "write_metrics",
]
