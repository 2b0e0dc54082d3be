"""Accuracy metrics for force estimators and the report tables (paper Table 6 and beyond).

Every metric is computed per force, in the order ``[F_xA, F_yA, F_xB, F_yB]`` [N]:

* ``rmse`` [N]: root mean squared error, the paper's Table 6 figure;
* ``nrmse_pct`` [%]: RMSE as a percentage of the force's peak-to-peak range in the reference,
  which makes mechanisms of different size (ours and the paper's) comparable;
* ``r2`` [-]: coefficient of determination ``1 - SS_res / SS_tot`` (paper Figure 10);
* ``mae`` [N]: mean absolute error.

For sensors that also give a 1-sigma standard deviation (``supports_std``),
:func:`calibration_metrics` says whether it can be trusted, per force:

* ``coverage_1sigma``, ``coverage_2sigma`` [-]: fraction of frames whose true force lies
  within ``estimate +- 1 std`` (``+- 2 std``); a calibrated Gaussian gives 0.683 and 0.954;
* ``width_1sigma``, ``width_2sigma`` [N]: mean width of those intervals (2 and 4 std);
* ``nll`` [nats]: mean Gaussian negative log-likelihood of the true force,
  ``0.5 log(2 pi std^2) + 0.5 (error / std)^2`` (lower is better; it punishes both
  over- and under-confidence);

and :func:`reliability_curve` gives the observed coverage over a range of nominal levels (the
reliability diagram of :func:`vsensor_env.evaluation.plots.plot_reliability`).

Results are plain dicts so that they go straight into JSON reports.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env._files import path_inside, replace_on_success
from vsensor_env.physics.mechanism import FourBarMechanism

__all__ = [
    "CALIBRATION_NAMES",
    "FORCE_NAMES",
    "METRIC_NAMES",
    "METRIC_UNITS",
    "PAPER_TABLE6_RMSE",
    "RELIABILITY_LEVELS",
    "calibration_metrics",
    "calibration_table",
    "common_finite_mask",
    "force_metrics",
    "gaussian_coverage",
    "metrics_table",
    "paper_ratio",
    "ratio_rows",
    "reliability_curve",
    "score_estimates",
    "scored_frames_text",
    "write_metrics",
]

#: Force names of the default linkage (the four-bar), in the column order of its ``reactions``
#: arrays; a linkage names its own (:attr:`~vsensor_env.physics.linkage.Linkage.reaction_names`).
FORCE_NAMES: tuple[str, ...] = FourBarMechanism.reaction_names
#: Metric names that :func:`force_metrics` reports for each force.
METRIC_NAMES: tuple[str, ...] = ("rmse", "nrmse_pct", "r2", "mae")
#: Units of each metric, for table headers.
METRIC_UNITS: dict[str, str] = {"rmse": "N", "nrmse_pct": "%", "r2": "-", "mae": "N"}

#: Metric names that :func:`calibration_metrics` reports for each force.
CALIBRATION_NAMES: tuple[str, ...] = (
    "coverage_1sigma",
    "coverage_2sigma",
    "width_1sigma",
    "width_2sigma",
    "nll",
)
#: Nominal central-interval levels of :func:`reliability_curve` by default.
RELIABILITY_LEVELS: tuple[float, ...] = tuple(round(0.05 * k, 2) for k in range(1, 20)) + (0.99,)

#: The paper's Table 6: RMSE [N] on Dataset 3 for F_xA, F_yA, F_xB, F_yB.
PAPER_TABLE6_RMSE: dict[str, tuple[float, float, float, float]] = {
    "Model 1": (3.109, 4.321, 0.620, 0.850),
    "Model 2": (2.384, 1.404, 0.534, 0.533),
}


def _forces_of(metrics: Mapping[str, Any]) -> tuple[str, ...]:
    """The force names of a :func:`force_metrics` / :func:`calibration_metrics` result, in
    order (every key but ``"mean"``)."""
    return tuple(k for k in metrics if k != "mean")


def _as_forces(name: str, array: Any, names: Sequence[str] = FORCE_NAMES) -> np.ndarray:
    arr = np.asarray(array, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != len(names):
        raise ValueError(
            f"{name} must have shape (n, {len(names)}) with columns {tuple(names)}, got {arr.shape}"
        )
    return arr


def force_metrics(
    y_true: Any, y_pred: Any, *, names: Sequence[str] = FORCE_NAMES
) -> dict[str, dict[str, float]]:
    """Per-force RMSE [N], NRMSE [% of the reference peak-to-peak], R^2 and MAE [N].

    Arguments:
        y_true: reference reactions (n, 4) [N].
        y_pred: estimated reactions (n, 4) [N], same frames.
        names: the forces' names, one per column (default the four-bar's; a linkage's own
            ``reaction_names`` for another mechanism).

    Returns:
        ``{"F_xA": {"rmse", "nrmse_pct", "r2", "mae"}, ..., "mean": {...}}``; ``"mean"`` averages
        each metric over the forces.

    Raises:
        ValueError: for mismatched shapes, fewer than 2 frames, non-finite values, or a
            reference force that is constant (NRMSE and R^2 would be undefined).
    """
    t = _as_forces("y_true", y_true, names)
    p = _as_forces("y_pred", y_pred, names)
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
        flat_names = [names[i] for i in np.flatnonzero(flat)]
        raise ValueError(f"reference forces {flat_names} are constant: NRMSE and R^2 are undefined")
    r2 = 1.0 - np.sum(err**2, axis=0) / ss_tot
    out: dict[str, dict[str, float]] = {}
    for i, name in enumerate(names):
        out[name] = {
            "rmse": float(rmse[i]),
            "nrmse_pct": float(100.0 * rmse[i] / ptp[i]),
            "r2": float(r2[i]),
            "mae": float(mae[i]),
        }
    out["mean"] = {m: float(np.mean([out[f][m] for f in names])) for m in METRIC_NAMES}
    return out


def _check_std_inputs(
    y_true: Any, y_pred: Any, y_std: Any, names: Sequence[str] = FORCE_NAMES
) -> tuple[np.ndarray, ...]:
    t, p, s = (_as_forces(n, a, names) for n, a in (("y_true", y_true), ("y_pred", y_pred),
                                                    ("y_std", y_std)))  # fmt: skip
    if not (t.shape == p.shape == s.shape):
        raise ValueError(
            f"y_true {t.shape}, y_pred {p.shape} and y_std {s.shape} must have the same shape"
        )
    if t.shape[0] < 1:
        raise ValueError("need at least 1 frame to compute calibration metrics")
    for name, arr in (("y_true", t), ("y_pred", p), ("y_std", s)):
        bad = ~np.isfinite(arr)
        if bad.any():
            raise ValueError(
                f"{name} has {int(bad.sum())} non-finite values; select finite frames first "
                "(see common_finite_mask)"
            )
    if np.any(s <= 0):
        raise ValueError(f"y_std has {int(np.sum(s <= 0))} values <= 0; a std must be positive")
    return t, p, s


def calibration_metrics(
    y_true: Any, y_pred: Any, y_std: Any, *, names: Sequence[str] = FORCE_NAMES
) -> dict[str, dict[str, float]]:
    """Per-force coverage of the 1- and 2-sigma intervals, their mean widths [N] and the mean
    Gaussian NLL [nats] (module docstring).

    Arguments:
        y_true: reference reactions (n, 4) [N].
        y_pred: estimated reactions (n, 4) [N].
        y_std: their 1-sigma standard deviations (n, 4) [N], positive.
        names: the forces' names (as :func:`force_metrics`).

    Returns:
        ``{"F_xA": {name: value for name in CALIBRATION_NAMES}, ..., "mean": {...}}``.
    """
    t, p, s = _check_std_inputs(y_true, y_pred, y_std, names)
    z = np.abs(p - t) / s
    nll = 0.5 * np.log(2.0 * np.pi * s * s) + 0.5 * z * z
    out: dict[str, dict[str, float]] = {}
    for i, name in enumerate(names):
        out[name] = {
            "coverage_1sigma": float(np.mean(z[:, i] <= 1.0)),
            "coverage_2sigma": float(np.mean(z[:, i] <= 2.0)),
            "width_1sigma": float(2.0 * np.mean(s[:, i])),
            "width_2sigma": float(4.0 * np.mean(s[:, i])),
            "nll": float(np.mean(nll[:, i])),
        }
    out["mean"] = {m: float(np.mean([out[f][m] for f in names])) for m in CALIBRATION_NAMES}
    return out


def reliability_curve(
    y_true: Any,
    y_pred: Any,
    y_std: Any,
    *,
    levels: Sequence[float] = RELIABILITY_LEVELS,
    names: Sequence[str] = FORCE_NAMES,
) -> dict[str, Any]:
    """Observed against nominal coverage of central Gaussian intervals, per force.

    For each nominal level ``p`` the interval is ``estimate +- z_p std`` with
    ``z_p = Phi^-1((1 + p) / 2)`` (``p = 0.683`` gives 1 std); the observed coverage is the
    fraction of frames whose true force lies inside. A calibrated sensor lies on the diagonal,
    an overconfident one below it.

    Returns:
        ``{"levels": [...], "F_xA": [...], ..., "mean": [...]}`` (fractions).
    """
    from statistics import NormalDist

    t, p, s = _check_std_inputs(y_true, y_pred, y_std, names)
    lv = [float(v) for v in levels]
    if not lv or not all(0.0 < v < 1.0 for v in lv):
        raise ValueError(f"levels={levels!r} must be nominal coverages in (0, 1)")
    z = np.abs(p - t) / s
    zq = np.array([NormalDist().inv_cdf((1.0 + v) / 2.0) for v in lv])
    observed = np.mean(z[None, :, :] <= zq[:, None, None], axis=1)  # (levels, 4)
    out: dict[str, Any] = {"levels": lv}
    for i, name in enumerate(names):
        out[name] = [float(v) for v in observed[:, i]]
    out["mean"] = [float(v) for v in observed.mean(axis=1)]
    return out


def calibration_table(metrics: Mapping[str, Mapping[str, float]]) -> str:
    """Markdown table of one sensor's :func:`calibration_metrics`: a row per force and the
    mean, a column per metric (coverages in %)."""
    head = {
        "coverage_1sigma": "1σ coverage [%]",
        "coverage_2sigma": "2σ coverage [%]",
        "width_1sigma": "1σ width [N]",
        "width_2sigma": "2σ width [N]",
        "nll": "NLL [nats]",
    }
    lines = [
        "| calibration | " + " | ".join(head[n] for n in CALIBRATION_NAMES) + " |",
        "|---|" + "---:|" * len(CALIBRATION_NAMES),
    ]
    for force in (*_forces_of(metrics), "mean"):
        cells = [
            f"{100 * metrics[force][n]:.1f}"
            if n.startswith("coverage")
            else f"{metrics[force][n]:.3f}"
            for n in CALIBRATION_NAMES
        ]
        lines.append(f"| {force} | " + " | ".join(cells) + " |")
    lines += ["", "A calibrated Gaussian std covers 68.3 % (1σ) and 95.4 % (2σ)."]
    return "\n".join(lines)


def gaussian_coverage(k_sigma: float) -> float:
    """Coverage of ``+- k_sigma`` std for a Gaussian: 0.6827 for 1, 0.9545 for 2."""
    return math.erf(float(k_sigma) / math.sqrt(2.0))


def score_estimates(
    y_true: Any,
    y_pred: Any,
    y_std: Any = None,
    *,
    run_frame: Any = None,
    warmup_frames: int = 0,
    names: Sequence[str] = FORCE_NAMES,
) -> dict[str, Any]:
    """A sensor's estimates scored the one way the benchmark, ``vsensor evaluate`` and
    ``vsensor track --truth`` score them.

    The frames scored are those at least ``warmup_frames`` from the start of their run
    (``run_frame`` (n,): each frame's index in its run; None: one run from frame 0) where the
    estimate is finite (and, with ``y_std``, its std finite and positive). NRMSE is in % of
    each force's peak-to-peak over those frames (:func:`force_metrics`); "worst" is the
    largest of them. ``names`` names the forces (default the four-bar's four).

    Returns:
        ``{"warmup_frames", "first_frame", "candidate_frames", "scored_frames",
        "estimate_fraction", "mask"}`` (``mask`` (n,): the frames scored; the fraction is of
        the frames past the warm-up that have an estimate) and, when at least 2 frames are
        scored, ``"metrics"`` (:func:`force_metrics`), ``"worst_force"``,
        ``"worst_nrmse_pct"`` and, with a std, ``"calibration"``
        (:func:`calibration_metrics`).
    """
    t = _as_forces("y_true", y_true, names)
    p = _as_forces("y_pred", y_pred, names)
    if t.shape != p.shape:
        raise ValueError(f"y_true {t.shape} and y_pred {p.shape} must have the same shape")
    if isinstance(warmup_frames, bool) or int(warmup_frames) != warmup_frames or warmup_frames < 0:
        raise ValueError(f"warmup_frames={warmup_frames!r} must be a whole number >= 0")
    n = t.shape[0]
    index = np.arange(n) if run_frame is None else np.asarray(run_frame)
    if index.shape != (n,):
        raise ValueError(f"run_frame must have shape ({n},), got {index.shape}")
    candidate = (index >= warmup_frames) & np.all(np.isfinite(t), axis=1)
    mask = candidate & np.all(np.isfinite(p), axis=1)
    s = None
    if y_std is not None:
        s = _as_forces("y_std", y_std, names)
        with np.errstate(invalid="ignore"):
            mask &= np.all(np.isfinite(s) & (s > 0), axis=1)
    out: dict[str, Any] = {
        "warmup_frames": int(warmup_frames),
        "first_frame": int(np.argmax(mask)) if mask.any() else None,
        "candidate_frames": int(candidate.sum()),
        "scored_frames": int(mask.sum()),
        "estimate_fraction": float(mask.sum() / max(1, candidate.sum())),
        "mask": mask,
    }
    if mask.sum() < 2:
        return out
    m = force_metrics(t[mask], p[mask], names=names)
    worst = max(names, key=lambda f: m[f]["nrmse_pct"])
    out.update(metrics=m, worst_force=worst, worst_nrmse_pct=m[worst]["nrmse_pct"])
    if s is not None:
        out["calibration"] = calibration_metrics(t[mask], p[mask], s[mask], names=names)
    return out


def scored_frames_text(score: Mapping[str, Any]) -> str:
    """Which frames a :func:`score_estimates` result scored, in words (for messages)."""
    start = (
        "from frame 0"
        if score["warmup_frames"] == 0
        else f"after a warm-up of {score['warmup_frames']} frames"
    )
    first = score["first_frame"]
    return (
        f"{score['scored_frames']} frames {start}"
        + (f" (the first estimate at frame {first})" if first else "")
        + (
            f", {100 * score['estimate_fraction']:.1f} % of them with an estimate"
            if score["estimate_fraction"] < 0.9995
            else ""
        )
    )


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
    forces = _forces_of(next(iter(results.values()))) if results else FORCE_NAMES
    header = f"| {label} | " + " | ".join(f"{f} [{unit}]" for f in forces) + " |"
    lines = [header, "|---|" + "---:|" * len(forces)]
    for name, res in results.items():
        cells = [f"{res[f][metric]:.{digits}f}" for f in forces]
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
        results[numerator][f][metric] / results[denominator][f][metric]
        for f in _forces_of(results[numerator])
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
    appendix: str = "",
    figures: Sequence[tuple[str, Callable[[Path], Any]]] = (),
    overwrite: bool = True,
) -> tuple[Path, Path]:
    """Write ``<stem>.md`` (RMSE, NRMSE, R^2, MAE tables, then ``appendix``), ``<stem>.json``
    and ``figures`` (``(file name, draw(path))``) under ``out_dir``, all whole or none;
    ``overwrite=False``: metrics files another run wrote meanwhile are never replaced.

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
    figure_paths = [path_inside(out, name) for name, _ in figures]
    # All whole, or none (a full disk or a file-size limit leaves no truncated figure).
    keep = [overwrite, overwrite] + [True] * len(figure_paths)
    files = replace_on_success(md_path, json_path, *figure_paths, overwrite=keep)
    with files as (md_tmp, json_tmp, *tmps):
        md_tmp.write_text("\n".join(parts) + appendix)
        json_tmp.write_text(text)
        for (_, draw), tmp in zip(figures, tmps):
            draw(tmp)
    return md_path, json_path


def _json_default(value: Any) -> Any:
    """numpy scalars, arrays and paths as JSON; anything else is a bug, not a string."""
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot serialise {type(value).__name__} to JSON")
