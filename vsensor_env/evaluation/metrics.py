"""Accuracy metrics for force estimators and the report tables (paper Table 6 and beyond).

Every metric is computed per force, in the order ``[F_xA, F_yA, F_xB, F_yB]`` [N]:

* ``rmse`` [N]: root mean squared error, the paper's Table 6 figure;
* ``nrmse_pct`` [%]: RMSE as a percentage of the force's peak-to-peak range in the reference,
  which makes mechanisms of different size (ours and the paper's) comparable;
* ``r2`` [-]: coefficient of determination ``1 - SS_res / SS_tot`` (paper Figure 10);
* ``mae`` [N]: mean absolute error.

Results are plain dicts so that they go straight into JSON reports.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env._files import replace_on_success

#: Force names, in the column order of ``reactions`` arrays.
FORCE_NAMES: tuple[str, ...] = ("F_xA", "F_yA", "F_xB", "F_yB")
#: Metric names that :func:`force_metrics` reports for each force.
METRIC_NAMES: tuple[str, ...] = ("rmse", "nrmse_pct", "r2", "mae")
#: Units of each metric, for table headers.
METRIC_UNITS: dict[str, str] = {"rmse": "N", "nrmse_pct": "%", "r2": "-", "mae": "N"}

#: The paper's Table 6: RMSE [N] on Dataset 3 for F_xA, F_yA, F_xB, F_yB.
PAPER_TABLE6_RMSE: dict[str, tuple[float, float, float, float]] = {
    "Model 1": (3.109, 4.321, 0.620, 0.850),
    "Model 2": (2.384, 1.404, 0.534, 0.533),
}


def _as_forces(name: str, array: Any) -> np.ndarray:
    arr = np.asarray(array, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != len(FORCE_NAMES):
        raise ValueError(
            f"{name} must have shape (n, {len(FORCE_NAMES)}) with columns {FORCE_NAMES}, "
            f"got {arr.shape}"
        )
    return arr


def force_metrics(y_true: Any, y_pred: Any) -> dict[str, dict[str, float]]:
    """Per-force RMSE [N], NRMSE [% of the reference peak-to-peak], R^2 and MAE [N].

    Arguments:
        y_true: reference reactions (n, 4) [N].
        y_pred: estimated reactions (n, 4) [N], same frames.

    Returns:
        ``{"F_xA": {"rmse", "nrmse_pct", "r2", "mae"}, ..., "mean": {...}}``; ``"mean"`` averages
        each metric over the four forces.

    Raises:
        ValueError: for mismatched shapes, fewer than 2 frames, non-finite values, or a
            reference force that is constant (NRMSE and R^2 would be undefined).
    """
    t = _as_forces("y_true", y_true)
    p = _as_forces("y_pred", y_pred)
    if t.shape != p.shape:
        raise ValueError(f"y_true {t.shape} and y_pred {p.shape} must have the same shape")
    if t.shape[0] < 2:
        raise ValueError(f"need at least 2 frames to compute metrics, got {t.shape[0]}")
    for name, arr in (("y_true", t), ("y_pred", p)):
        bad = ~np.isfinite(arr)
        if bad.any():
            raise ValueError(
                f"{name} has {int(bad.sum())} non-finite values; select finite frames first "
                "(see common_finite_mask)"
            )
    err = p - t
    rmse = np.sqrt(np.mean(err**2, axis=0))
    mae = np.mean(np.abs(err), axis=0)
    ptp = np.ptp(t, axis=0)
    ss_tot = np.sum((t - t.mean(axis=0)) ** 2, axis=0)
    flat = (ptp <= 0) | (ss_tot <= 0)
    if flat.any():
        names = [FORCE_NAMES[i] for i in np.flatnonzero(flat)]
        raise ValueError(f"reference forces {names} are constant: NRMSE and R^2 are undefined")
    r2 = 1.0 - np.sum(err**2, axis=0) / ss_tot
    out: dict[str, dict[str, float]] = {}
    for i, name in enumerate(FORCE_NAMES):
        out[name] = {
            "rmse": float(rmse[i]),
            "nrmse_pct": float(100.0 * rmse[i] / ptp[i]),
            "r2": float(r2[i]),
            "mae": float(mae[i]),
        }
    out["mean"] = {m: float(np.mean([out[f][m] for f in FORCE_NAMES])) for m in METRIC_NAMES}
    return out


def common_finite_mask(*arrays: Any) -> np.ndarray:
    """Frames (boolean (n,)) where every given (n, k) array is finite in all columns.

    Estimators that need a history (a 5-frame MLP, a 30-frame GRU) leave their first frames as
    NaN; comparing them on the same frames keeps the comparison fair.
    """
    if not arrays:
        raise ValueError("common_finite_mask needs at least one array")
    n = np.asarray(arrays[0]).shape[0]
    mask = np.ones(n, dtype=bool)
    for i, arr in enumerate(arrays):
        a = np.asarray(arr, dtype=float)
        if a.shape[0] != n:
            raise ValueError(f"array {i} has {a.shape[0]} frames, expected {n}")
        mask &= np.all(np.isfinite(a.reshape(n, -1)), axis=1)
    return mask


def metrics_table(
    results: Mapping[str, Mapping[str, Mapping[str, float]]],
    metric: str = "rmse",
    *,
    digits: int | None = None,
    reference: Mapping[str, Sequence[float]] | None = None,
    reference_label: str = "paper",
) -> str:
    """A markdown table in the layout of the paper's Table 6: one row per estimator.

    Arguments:
        results: ``{estimator: force_metrics(...)}``.
        metric: one of :data:`METRIC_NAMES`.
        digits: decimals; by default 3 for N, 2 for %, 4 for R^2.
        reference: optional extra rows ``{label: (F_xA, F_yA, F_xB, F_yB)}`` (e.g. the paper's
            Table 6), appended with ``(reference_label)`` after their label.
    """
    if metric not in METRIC_NAMES:
        raise ValueError(f"metric={metric!r} must be one of {METRIC_NAMES}")
    if digits is None:
        digits = {"rmse": 3, "nrmse_pct": 2, "r2": 4, "mae": 3}[metric]
    unit = METRIC_UNITS[metric]
    label = {"rmse": "RMSE", "nrmse_pct": "NRMSE", "r2": "R²", "mae": "MAE"}[metric]
    header = f"| {label} | " + " | ".join(f"{f} [{unit}]" for f in FORCE_NAMES) + " |"
    lines = [header, "|---|" + "---:|" * len(FORCE_NAMES)]
    for name, res in results.items():
        cells = [f"{res[f][metric]:.{digits}f}" for f in FORCE_NAMES]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for name, values in (reference or {}).items():
        cells = [f"{v:.{digits}f}" for v in values]
        lines.append(f"| {name} ({reference_label}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ratio_rows(
    results: Mapping[str, Mapping[str, Mapping[str, float]]],
    numerator: str,
    denominator: str,
    metric: str = "rmse",
) -> tuple[float, ...]:
    """Per-force ``metric(numerator) / metric(denominator)``, e.g. Model 2 RMSE / Model 1 RMSE."""
    for name in (numerator, denominator):
        if name not in results:
            raise ValueError(f"estimator {name!r} is not in the results ({list(results)})")
    return tuple(
        results[numerator][f][metric] / results[denominator][f][metric] for f in FORCE_NAMES
    )


def paper_ratio(numerator: str = "Model 2", denominator: str = "Model 1") -> tuple[float, ...]:
    """The same ratio from the paper's Table 6 RMSE."""
    return tuple(
        a / b
        for a, b in zip(PAPER_TABLE6_RMSE[numerator], PAPER_TABLE6_RMSE[denominator], strict=True)
    )


def write_metrics(
    out_dir: str | Path,
    results: Mapping[str, Mapping[str, Mapping[str, float]]],
    *,
    title: str = "Force estimation accuracy",
    meta: Mapping[str, Any] | None = None,
    stem: str = "metrics",
) -> tuple[Path, Path]:
    """Write ``<stem>.md`` (RMSE, NRMSE, R^2, MAE tables) and ``<stem>.json`` under ``out_dir``.

    Returns the two paths.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    parts = [f"# {title}", ""]
    if meta:
        for key, value in meta.items():
            parts.append(f"- **{key}**: {value}")
        parts.append("")
    for metric in METRIC_NAMES:
        parts += [metrics_table(results, metric), ""]
    md_path = out / f"{stem}.md"
    json_path = out / f"{stem}.json"
    record = {"meta": dict(meta or {}), "results": results}
    text = json.dumps(record, indent=2, default=_json_default)
    with replace_on_success(md_path, json_path) as (md_tmp, json_tmp):  # both whole, or neither
        md_tmp.write_text("\n".join(parts))
        json_tmp.write_text(text)
    return md_path, json_path


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot serialise {type(value).__name__} to JSON")
