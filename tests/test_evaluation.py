"""Metrics against hand-computed values, and the report tables."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from vsensor_env.evaluation.metrics import (
    FORCE_NAMES,
    PAPER_TABLE6_RMSE,
    common_finite_mask,
    force_metrics,
    metrics_table,
    paper_ratio,
    ratio_rows,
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
