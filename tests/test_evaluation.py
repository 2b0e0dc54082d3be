"""Metrics against hand-computed values, and the report tables."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vsensor_env.evaluation.metrics import (
    FORCE_NAMES,
    PAPER_TABLE6_RMSE,
    calibration_metrics,
    calibration_table,
    common_finite_mask,
    force_metrics,
    gaussian_coverage,
    metrics_table,
    paper_ratio,
    ratio_rows,
    reliability_curve,
    write_metrics,
)


def _two_column_case():
    # Column 0: reference [0, 1, 2, 3], prediction off by [+1, -1, +1, -1].
    # Column 1: reference [0, 2, 4, 6] (ptp 6), prediction [0, 2, 4, 8]: a single error of 2.
    t = np.array([[0.0, 0.0], [1.0, 2.0], [2.0, 4.0], [3.0, 6.0]])
    p = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 4.0], [2.0, 8.0]])
    # Forces 2 and 3 are copies of 0 and 1 scaled by 10 (every metric but R^2 scales).
    return np.hstack([t, 10 * t]), np.hstack([p, 10 * p])


def test_force_metrics_match_hand_computed_values():
    t, p = _two_column_case()
    m = force_metrics(t, p)
    # Column 0: squared errors all 1 -> RMSE 1, MAE 1, ptp 3, SS_tot = 2.25+.25+.25+2.25 = 5.
    assert m["F_xA"]["rmse"] == pytest.approx(1.0)
    assert m["F_xA"]["mae"] == pytest.approx(1.0)
    assert m["F_xA"]["nrmse_pct"] == pytest.approx(100.0 / 3.0)
    assert m["F_xA"]["r2"] == pytest.approx(1.0 - 4.0 / 5.0)
    # Column 1: squared errors [0, 0, 0, 4] -> RMSE 1, MAE 0.5, ptp 6, SS_tot = 9+1+1+9 = 20.
    assert m["F_yA"]["rmse"] == pytest.approx(1.0)
    assert m["F_yA"]["mae"] == pytest.approx(0.5)
    assert m["F_yA"]["nrmse_pct"] == pytest.approx(100.0 / 6.0)
    assert m["F_yA"]["r2"] == pytest.approx(1.0 - 4.0 / 20.0)
    # Scaled copies: RMSE and MAE scale by 10, NRMSE and R^2 do not change.
    assert m["F_xB"]["rmse"] == pytest.approx(10.0)
    assert m["F_yB"]["mae"] == pytest.approx(5.0)
    assert m["F_xB"]["nrmse_pct"] == pytest.approx(m["F_xA"]["nrmse_pct"])
    assert m["F_yB"]["r2"] == pytest.approx(m["F_yA"]["r2"])
    assert m["mean"]["rmse"] == pytest.approx((1 + 1 + 10 + 10) / 4)


def test_perfect_prediction_and_mean_predictor():
    rng = np.random.default_rng(0)
    t = rng.normal(size=(50, 4))
    m = force_metrics(t, t)
    for f in FORCE_NAMES:
        assert m[f]["rmse"] == 0.0 and m[f]["r2"] == pytest.approx(1.0)
    # Predicting the mean gives R^2 = 0 and RMSE = population std.
    m = force_metrics(t, np.broadcast_to(t.mean(axis=0), t.shape))
    for i, f in enumerate(FORCE_NAMES):
        assert m[f]["r2"] == pytest.approx(0.0, abs=1e-12)
        assert m[f]["rmse"] == pytest.approx(t[:, i].std())


@pytest.mark.parametrize(
    "y_true, y_pred, match",
    [
        (np.zeros((5, 3)), np.zeros((5, 3)), "shape"),
        (np.ones((5, 4)), np.ones((6, 4)), "same shape"),
        (np.ones((1, 4)), np.ones((1, 4)), "at least 2"),
        (np.arange(20.0).reshape(5, 4), np.full((5, 4), np.nan), "non-finite"),
        (np.ones((5, 4)), np.ones((5, 4)), "constant"),
    ],
)
def test_force_metrics_rejects_bad_input(y_true, y_pred, match):
    with pytest.raises(ValueError, match=match):
        force_metrics(y_true, y_pred)


def test_common_finite_mask():
    a = np.ones((4, 4))
    b = np.ones((4, 4))
    a[0, 1] = np.nan
    b[2, 3] = np.inf
    assert common_finite_mask(a, b).tolist() == [False, True, False, True]
    with pytest.raises(ValueError, match="frames"):
        common_finite_mask(a, np.ones((3, 4)))


def test_tables_ratios_and_files(tmp_path):
    t, p = _two_column_case()
    res = {"A": force_metrics(t, p), "B": force_metrics(t, 0.5 * (t + p))}
    table = metrics_table(res, "rmse", reference=PAPER_TABLE6_RMSE)
    lines = table.splitlines()
    assert lines[0].startswith("| RMSE | F_xA [N]")
    assert lines[2] == "| A | 1.000 | 1.000 | 10.000 | 10.000 |"
    assert lines[-1] == "| Model 2 (paper) | 2.384 | 1.404 | 0.534 | 0.533 |"
    assert ratio_rows(res, "B", "A") == pytest.approx((0.5, 0.5, 0.5, 0.5))
    assert paper_ratio()[0] == pytest.approx(2.384 / 3.109)
    with pytest.raises(ValueError, match="metric"):
        metrics_table(res, "mse")
    md, js = write_metrics(tmp_path, res, meta={"data": "x.npz"})
    assert "NRMSE" in md.read_text() and "R²" in md.read_text()
    loaded = json.loads(js.read_text())
    assert math.isclose(loaded["results"]["A"]["F_xA"]["rmse"], 1.0)
    assert loaded["meta"]["data"] == "x.npz"


# ----------------------------------------------------------------------------- calibration
def _gaussian_case(n=200_000, scale=1.0, seed=0):
    """Errors drawn with std (0.5, 1, 2, 4) N, reported std ``scale`` times the true one."""
    rng = np.random.default_rng(seed)
    std = np.array([0.5, 1.0, 2.0, 4.0])
    y_true = rng.normal(0.0, 10.0, (n, 4))
    y_pred = y_true + rng.standard_normal((n, 4)) * std
    return y_true, y_pred, np.broadcast_to(scale * std, (n, 4))


def test_calibrated_gaussian_covers_683_and_954_percent():
    m = calibration_metrics(*_gaussian_case())
    assert gaussian_coverage(1) == pytest.approx(0.682689, abs=1e-6)
    assert gaussian_coverage(2) == pytest.approx(0.954500, abs=1e-6)
    for i, f in enumerate(FORCE_NAMES):
        std = (0.5, 1.0, 2.0, 4.0)[i]
        assert m[f]["coverage_1sigma"] == pytest.approx(0.6827, abs=0.003)
        assert m[f]["coverage_2sigma"] == pytest.approx(0.9545, abs=0.002)
        assert m[f]["width_1sigma"] == pytest.approx(2 * std)
        assert m[f]["width_2sigma"] == pytest.approx(4 * std)
        # E[NLL] = 0.5 log(2 pi s^2) + 0.5 for a calibrated Gaussian.
        assert m[f]["nll"] == pytest.approx(0.5 * math.log(2 * math.pi * std**2) + 0.5, abs=0.01)
    assert m["mean"]["coverage_1sigma"] == pytest.approx(0.6827, abs=0.003)


def test_overconfidence_lowers_coverage_and_raises_nll():
    good = calibration_metrics(*_gaussian_case())
    over = calibration_metrics(*_gaussian_case(scale=0.5))  # std reported half the true one
    under = calibration_metrics(*_gaussian_case(scale=2.0))
    # Half the std: the 1-sigma interval is the true 0.5-sigma one, 38.3 % coverage.
    assert over["F_xA"]["coverage_1sigma"] == pytest.approx(gaussian_coverage(0.5), abs=0.004)
    assert under["F_xA"]["coverage_1sigma"] == pytest.approx(gaussian_coverage(2.0), abs=0.003)
    for f in FORCE_NAMES:
        assert over[f]["nll"] > good[f]["nll"] and under[f]["nll"] > good[f]["nll"]
    table = calibration_table(over)
    assert "| F_xA | 38." in table and "68.3 %" in table


def test_reliability_curve_is_the_diagonal_when_calibrated():
    curve = reliability_curve(*_gaussian_case(), levels=(0.1, 0.5, 0.9, 0.99))
    assert curve["levels"] == [0.1, 0.5, 0.9, 0.99]
    np.testing.assert_allclose(curve["mean"], curve["levels"], atol=0.003)
    over = reliability_curve(*_gaussian_case(scale=0.5), levels=(0.5, 0.9))
    assert all(o < lv - 0.1 for o, lv in zip(over["F_yB"], (0.5, 0.9)))


def test_calibration_rejects_bad_input():
    t, p, s = (a[:10] for a in _gaussian_case(n=10))
    with pytest.raises(ValueError, match="positive"):
        calibration_metrics(t, p, np.zeros_like(s))
    with pytest.raises(ValueError, match="non-finite"):
        calibration_metrics(t, np.full_like(p, np.nan), s)
    with pytest.raises(ValueError, match="same shape"):
        calibration_metrics(t, p[:5], s)
    with pytest.raises(ValueError, match="levels"):
        reliability_curve(t, p, s, levels=(0.5, 1.0))


def test_evaluate_reports_calibration_for_sensors_with_std(tmp_path):
    from vsensor_env import datasets
    from vsensor_env.cli import main

    datasets.save(tmp_path / "d3.npz", datasets.generate(3, seconds=5.0, progress=False))
    assert main(["evaluate", "--sensor", "kalman", "--data", str(tmp_path / "d3.npz"),
                 "--out", str(tmp_path / "ev")]) == 0  # fmt: skip
    res = json.loads((tmp_path / "ev" / "metrics.json").read_text())["results"]["kalman"]
    for f in (*FORCE_NAMES, "mean"):
        assert 0.3 < res[f]["coverage_1sigma"] <= res[f]["coverage_2sigma"] <= 1.0
        assert res[f]["width_2sigma"] == pytest.approx(2 * res[f]["width_1sigma"])
    assert (tmp_path / "ev" / "reliability.png").stat().st_size > 10_000
    assert "2σ coverage" in (tmp_path / "ev" / "metrics.md").read_text()
    # A sensor without std gets none of it.
    assert main(["evaluate", "--sensor", "oracle", "--data", str(tmp_path / "d3.npz"),
                 "--out", str(tmp_path / "mb")]) == 0  # fmt: skip
    res = json.loads((tmp_path / "mb" / "metrics.json").read_text())["results"]["oracle"]
    assert (
        "coverage_1sigma" not in res["F_xA"] and not (tmp_path / "mb" / "reliability.png").exists()
    )


def test_force_plot_draws_the_two_sigma_band(tmp_path):
    from vsensor_env.evaluation.plots import plot_force_predictions

    rng = np.random.default_rng(0)
    t = np.arange(200) / 60.0
    ref = np.sin(t[:, None] * np.arange(1, 5))
    est = ref + rng.normal(0, 0.05, ref.shape)
    plain = plot_force_predictions(t, ref, est, tmp_path / "plain.png")
    band = plot_force_predictions(t, ref, est, tmp_path / "band.png", y_std=np.full_like(est, 0.05))
    assert band.stat().st_size > plain.stat().st_size  # the band adds filled areas
    with pytest.raises(ValueError, match="y_std"):
        plot_force_predictions(t, ref, est, tmp_path / "bad.png", y_std=np.ones((3, 4)))
