"""Sequence training of recurrent zoo models: whole runs, truncated BPTT, streaming inference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from real_data import real_frames

import zoo

torch.set_num_threads(1)

BURN_IN = 10
FAST = {
    "n_layers": 1,
    "n_neurons": 32,
    "lr": 1e-2,
    "burn_in": BURN_IN,
    "tbptt_steps": 40,
    "max_epochs": 80,
    "patience": 30,
    "threads": 1,
}


def _runs(d: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """Episodes of a dataset as (points, reactions) runs."""
    ep = d["episode"]
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    ends = np.r_[starts[1:], ep.size]
    return [(d["points"][s:e], d["reactions"][s:e]) for s, e in zip(starts, ends, strict=True)]


@pytest.fixture(scope="module")
def runs() -> list[tuple[np.ndarray, np.ndarray]]:
    return _runs(real_frames(2400, n_episodes=4, seed=1))  # 4 runs of 600 frames


@pytest.fixture(scope="module")
def fitted(runs) -> zoo.GRURegressor:
    # train on runs 0-1, stop early on run 2, test on run 3
    return zoo.make("gru", **FAST).fit_sequences(runs[:2], val_runs=runs[2:3])


def _scaled_mae(model: zoo.ZooRegressor, pred: np.ndarray, true: np.ndarray) -> float:
    return float(np.mean(np.abs(pred - true) / model.y_scaler_.range_))


def test_sequence_model_learns_and_keeps_its_best_epoch(runs, fitted) -> None:
    pts, true = runs[3]
    pred = fitted.predict_sequences([pts])[0]
    assert pred.shape == (600, 4)
    assert np.isnan(pred[: BURN_IN - 1]).all() and np.isfinite(pred[BURN_IN - 1 :]).all()
    p, t = pred[BURN_IN - 1 :], true[BURN_IN - 1 :]
    r2 = 1 - ((p - t) ** 2).sum(0) / ((t - t.mean(0)) ** 2).sum(0)
    assert (r2 > 0.97).all(), r2  # every force explained on an unseen run (measured > 0.98)
    assert fitted.window_ == BURN_IN and fitted.fit_mode_ == "sequences"
    # the restored weights reproduce the best validation loss (normalised MAE on run 2)
    h = fitted.history_
    val_pred = fitted.predict_sequences([runs[2][0]])[0][BURN_IN - 1 :]
    val_true = runs[2][1][BURN_IN - 1 :]
    assert _scaled_mae(fitted, val_pred, val_true) == pytest.approx(
        h["val_loss"][h["best_epoch"]], rel=1e-4
    )
    assert fitted.best_val_loss_ == min(h["val_loss"])


def test_stream_step_equals_batch_forward_on_a_run(runs, fitted) -> None:
    from vsensor_env.sensors.learned import ZooEstimator

    pts = runs[3][0][:300]
    batch = fitted.predict_sequences([pts])[0]
    fitted.reset_stream()
    streamed = np.array([fitted.stream_step(f) for f in pts])
    assert np.isnan(streamed[: BURN_IN - 1]).all()
    np.testing.assert_allclose(streamed[BURN_IN - 1 :], batch[BURN_IN - 1 :], atol=1e-3, rtol=1e-4)
    # the sensor's carried-state estimator gives the same estimates, NaN included
    est = ZooEstimator(fitted, mode="carry")
    online = np.array([est.update(f) for f in pts])
    np.testing.assert_array_equal(online, est.predict_run(pts))
    np.testing.assert_array_equal(np.isnan(online), np.isnan(batch))
    np.testing.assert_allclose(online[BURN_IN - 1 :], batch[BURN_IN - 1 :], atol=1e-3, rtol=1e-4)
    # the first estimate is the window prediction of the first window_ frames (zero state)
    np.testing.assert_allclose(
        batch[BURN_IN - 1], fitted.predict(pts[None, :BURN_IN])[0], atol=1e-3, rtol=1e-4
    )


@pytest.mark.parametrize("tbptt_steps", [1, 4, 17, 500])
def test_tbptt_chunks_carry_the_state_exactly(tbptt_steps) -> None:
    """With a vanishing learning rate the weights stay put, so the first epoch's training
    loss is the full-run loss, whatever the chunking: runs shorter than a chunk, padding of
    shorter runs in a group, burn-in and state carried over chunk boundaries all included."""
    d = real_frames(400, seed=3)
    lengths = [3, 11, 40, 64, 97, 185]  # 3 < burn_in: no trained frame, skipped
    cuts = np.cumsum([0, *lengths])
    runs = [(d["points"][a:b], d["reactions"][a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    model = zoo.make(
        "gru",
        n_layers=2,
        n_neurons=8,
        optimizer="SGD",
        lr=1e-30,
        batch_size=2,  # three groups of runs of different lengths
        burn_in=5,
        tbptt_steps=tbptt_steps,
        max_epochs=1,
        val_fraction=0,
        threads=1,
    )
    model.fit_sequences(runs)
    preds = model.predict_sequences([p for p, _ in runs[1:]])
    err = np.concatenate([np.abs(p[4:] - y[4:]) for p, (_, y) in zip(preds, runs[1:])])
    expected = float(np.mean(err / model.y_scaler_.range_))
    assert model.history_["train_loss"][0] == pytest.approx(expected, rel=1e-5)


def test_validation_tail_and_scalers_use_the_training_frames_only() -> None:
    d = real_frames(300, seed=4)
    runs = [(d["points"][a : a + 100], d["reactions"][a : a + 100]) for a in (0, 100, 200)]
    model = zoo.make("gru", n_neurons=4, burn_in=5, max_epochs=1, val_fraction=0.25, threads=1)
    model.fit_sequences(runs)
    # the last 75 frames are held out: run 2 is cut after its 25th frame
    train_pts = d["points"][:225]
    np.testing.assert_allclose(model.x_scaler_.min_, train_pts.min(0))
    np.testing.assert_allclose(model.x_scaler_.range_, np.ptp(train_pts, axis=0))
    # output scaler: the trained frames, from burn_in - 1 on in each training run
    trained = np.concatenate(
        [d["reactions"][a + 4 : b] for a, b in ((0, 100), (100, 200), (200, 225))]
    )
    np.testing.assert_allclose(model.y_scaler_.min_, trained.min(0))
    np.testing.assert_allclose(model.y_scaler_.range_, np.ptp(trained, axis=0))


def test_sequence_training_is_deterministic_under_a_seed(runs) -> None:
    kw = {**FAST, "max_epochs": 2, "tbptt_steps": 50}
    pts = runs[3][0][:200]
    a = zoo.make("gru", seed=3, **kw).fit_sequences(runs[:2]).predict_sequences([pts])[0]
    b = zoo.make("gru", seed=3, **kw).fit_sequences(runs[:2]).predict_sequences([pts])[0]
    c = zoo.make("gru", seed=4, **kw).fit_sequences(runs[:2]).predict_sequences([pts])[0]
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[BURN_IN:], c[BURN_IN:])


def test_sequence_model_checkpoint_round_trip(runs, fitted, tmp_path: Path) -> None:
    path = fitted.save(tmp_path / "gru_seq.pt")
    same = zoo.load(path)
    assert same.get_params() == fitted.get_params()
    assert same.fit_mode_ == "sequences" and same.window_ == BURN_IN
    pts = runs[3][0][:120]
    np.testing.assert_array_equal(
        same.predict_sequences([pts])[0], fitted.predict_sequences([pts])[0]
    )
    same.reset_stream()
    fitted.reset_stream()
    for f in pts[:20]:
        np.testing.assert_array_equal(same.stream_step(f), fitted.stream_step(f))
    assert torch.load(path, weights_only=True)["fit_mode"] == "sequences"


def test_window_trained_gru_also_predicts_sequences() -> None:
    from vsensor_env import datasets

    d = real_frames(600, seed=5)
    X, y = datasets.make_windows(d["points"], d["reactions"], d["episode"], window=6)
    model = zoo.make("gru", n_neurons=8, max_epochs=2, threads=1).fit(X, y)
    assert model.fit_mode_ == "windows" and model.window_ == 6
    seq = model.predict_sequences([d["points"][:50]])[0]
    assert np.isnan(seq[:5]).all()
    np.testing.assert_allclose(seq[5], model.predict(X[:1])[0], atol=1e-4, rtol=1e-4)


def test_bad_runs_raise_clear_errors(runs) -> None:
    pts, y = runs[0]
    m = zoo.make("gru", burn_in=30, max_epochs=1)
    with pytest.raises(ValueError, match="runs must be a non-empty list of"):
        m.fit_sequences(pts)
    with pytest.raises(ValueError, match="runs must be a non-empty list of"):
        m.fit_sequences([])
    bad = pts.copy()
    bad[17, 2] = np.nan
    with pytest.raises(ValueError, match=r"runs\[1\] points contains 1 NaN/inf.*\(17, 2\)"):
        m.fit_sequences([(pts, y), (bad, y)])
    with pytest.raises(ValueError, match=r"runs\[0\] reactions must have shape \(600, 4\)"):
        m.fit_sequences([(pts, y[:-1])])
    with pytest.raises(ValueError, match="no training run has at least burn_in=30 frames"):
        m.fit_sequences([(pts[:20], y[:20])], val_runs=[(pts, y)])
    with pytest.raises(ValueError, match="burn_in=0 must be an integer >= 1"):
        zoo.make("gru", burn_in=0).fit_sequences(runs[:2])
    with pytest.raises(ValueError, match="not fitted"):
        zoo.make("gru").predict_sequences([pts])
