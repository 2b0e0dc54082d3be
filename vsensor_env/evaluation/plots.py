"""The paper's figures as PNG files (matplotlib, Agg backend, no display needed).

* :func:`plot_motion_law`: a crank-speed law and its FFT (Figures 6 and 7);
* :func:`plot_force_predictions`: estimated against reference reactions, with each force's
  RMSE in its subplot title (Figures 8 and 9);
* :func:`plot_r2_comparison`: R^2 per force for several estimators, as bars (Figure 10);
* :func:`plot_reliability`: observed against nominal coverage of a sensor's std intervals
  (reliability diagram, from :func:`vsensor_env.evaluation.metrics.reliability_curve`).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

__all__ = [
    "plot_force_predictions",
    "plot_motion_law",
    "plot_r2_comparison",
    "plot_reliability",
]

matplotlib.use("Agg")  # files only: CI and servers have no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from vsensor_env.evaluation.metrics import (  # noqa: E402
    FORCE_NAMES,
    common_finite_mask,
    force_metrics,
)
from vsensor_env.physics.motion import REV_PER_S, spectrum  # noqa: E402


def _label(name: str) -> str:
    """A force's name as mathtext: ``F_xA`` -> ``$F_{xA}$``."""
    head, _, tail = name.partition("_")
    return f"${head}_{{{tail}}}$" if tail else name


def _save(fig: Any, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` whole or not at all (a full disk or a file-size limit leaves
    no truncated PNG; an existing one is only replaced by a complete one)."""
    from vsensor_env._files import replace_on_success

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        with replace_on_success(out) as (tmp,):
            fig.savefig(tmp, dpi=110, bbox_inches="tight", format=out.suffix[1:] or "png")
    finally:
        plt.close(fig)
    return out


def plot_motion_law(
    time_s: Any,
    speed_rad_s: Any,
    path: str | Path,
    *,
    title: str = "",
    max_frequency_hz: float | None = 2.0,
) -> Path:
    """Crank speed against time and its amplitude spectrum, side by side (paper Figs. 6-7).

    Speeds are shown in rev/s; the spectrum has the mean removed (see
    :func:`vsensor_env.physics.motion.spectrum`). ``max_frequency_hz`` crops the frequency axis.
    """
    t = np.asarray(time_s, dtype=float)
    w = np.asarray(speed_rad_s, dtype=float)
    if t.ndim != 1 or t.shape != w.shape or t.size < 2:
        raise ValueError(f"time_s {t.shape} and speed_rad_s {w.shape} must be equal 1-D arrays")
    dt = float(np.median(np.diff(t)))
    freq, amp = spectrum(w / REV_PER_S, dt)
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 3.4))
    a0.plot(t, w / REV_PER_S, lw=0.8)
    a0.set_xlabel("time [s]")
    a0.set_ylabel("crank speed [rev/s]")
    a0.grid(alpha=0.3)
    a1.plot(freq, amp, lw=0.8)
    a1.set_xlabel("frequency [Hz]")
    a1.set_ylabel("amplitude [rev/s]")
    if max_frequency_hz is not None:
        a1.set_xlim(0, max_frequency_hz)
    a1.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_force_predictions(
    time_s: Any,
    y_true: Any,
    y_pred: Any,
    path: str | Path,
    *,
    label: str = "estimate",
    title: str = "",
    y_std: Any = None,
    names: Any = None,
) -> Path:
    """The reactions [N]: reference against an estimate, RMSE in each title (Figs. 8-9);
    ``names`` names the columns (default the four-bar's four).

    Frames where the estimate is NaN (no estimate: a warm-up, a lost marker) are gaps in its
    line, and the RMSE is over the other frames. ``y_std`` (n, 4) [N], the estimate's 1-sigma
    std, is drawn as a ±2-sigma band."""
    t = np.asarray(time_s, dtype=float)
    ref = np.asarray(y_true, dtype=float)
    est = np.asarray(y_pred, dtype=float)
    if names is None:
        names = FORCE_NAMES if ref.ndim == 2 and ref.shape[1] == 4 else None
    width = len(names) if names is not None else -1
    if ref.shape != est.shape or ref.shape != (t.size, width):
        raise ValueError(
            f"y_true {ref.shape} and y_pred {est.shape} must both be ({t.size}, {width}) for "
            f"{t.size} times (names: one per force)"
        )
    std = None if y_std is None else np.asarray(y_std, dtype=float)
    if std is not None and std.shape != est.shape:
        raise ValueError(f"y_std {std.shape} must have the shape of y_pred {est.shape}")
    ok = common_finite_mask(est)
    if ok.sum() < 2:
        raise ValueError("y_pred has fewer than 2 frames with an estimate to plot")
    m = force_metrics(ref[ok], est[ok], names=names)
    fig, axes = plt.subplots(2, (len(names) + 1) // 2, figsize=(11, 6), sharex=True)
    for ax in axes.ravel()[len(names) :]:
        ax.set_visible(False)
    for i, (ax, name) in enumerate(zip(axes.ravel(), names)):
        ax.plot(t, ref[:, i], lw=1.2, color="k", label="reference")
        ax.plot(t, est[:, i], lw=0.8, color="tab:red", label=label)
        if std is not None:
            lo, hi = est[:, i] - 2.0 * std[:, i], est[:, i] + 2.0 * std[:, i]
            ax.fill_between(t, lo, hi, color="tab:red", alpha=0.25, lw=0, label="±2σ")
        ax.set_title(f"{_label(name)}: RMSE = {m[name]['rmse']:.3f} N")
        ax.set_ylabel("force [N]")
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_r2_comparison(
    results: Mapping[str, Mapping[str, Mapping[str, float]]],
    path: str | Path,
    *,
    title: str = "R² on the test dataset",
    floor: float | None = None,
) -> Path:
    """Grouped bars of R^2 per force, one colour per estimator (paper Figure 10).

    ``results`` maps estimator names to :func:`vsensor_env.evaluation.force_metrics` outputs.
    The y axis starts at ``floor`` (default: a little below the lowest R^2, at most 0.9) so that
    differences near 1 stay visible.
    """
    if not results:
        raise ValueError("results must name at least one estimator")
    names = list(results)
    forces = [f for f in results[names[0]] if f != "mean"]
    r2 = np.array([[results[n][f]["r2"] for f in forces] for n in names])
    lo = float(min(0.9, r2.min() - 0.02)) if floor is None else float(floor)
    x = np.arange(len(forces))
    width = 0.8 / len(names)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(names) + 5), 3.8))
    for k, name in enumerate(names):
        bars = ax.bar(x + (k - (len(names) - 1) / 2) * width, r2[k], width, label=name)
        for b, v in zip(bars, r2[k], strict=True):
            ax.text(
                b.get_x() + b.get_width() / 2,
                max(v, lo),
                f"{v:.3f}",
                ha="center",
                va="bottom",
                fontsize=7,
                rotation=90,
            )
    ax.set_xticks(x, [_label(f) for f in forces])
    ax.set_ylim(lo, 1.0 + 0.25 * (1.0 - lo))
    ax.set_ylabel("R² [-]")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    # beside the axes, not on them: inside, it covered the F_yB bars
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)
    return _save(fig, path)


def plot_reliability(
    curves: Mapping[str, Mapping[str, Any]],
    path: str | Path,
    *,
    title: str = "Reliability of the reported std",
) -> Path:
    """Observed against nominal coverage, one panel per force, one line per curve.

    ``curves`` maps a label (a sensor, a scenario) to a
    :func:`~vsensor_env.evaluation.metrics.reliability_curve` result. The diagonal is a
    calibrated std; below it the sensor is overconfident.
    """
    if not curves:
        raise ValueError("curves must hold at least one reliability curve")
    forces = [k for k in next(iter(curves.values())) if k not in ("levels", "mean")]
    fig, axes = plt.subplots(1, len(forces), figsize=(13, 3.6), sharey=True)
    for ax, name in zip(axes, forces, strict=True):
        ax.plot([0, 1], [0, 1], color="k", lw=0.8, ls="--", label="calibrated")
        for label, curve in curves.items():
            ax.plot(curve["levels"], curve[name], marker=".", lw=1.0, label=label)
        ax.set_title(_label(name))
        ax.set_xlabel("nominal coverage")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("observed coverage")
    axes[0].legend(loc="upper left", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
