"""Zoo models: fitting, scalers, early stopping, determinism, streaming and input checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from real_data import real_frames, real_windows

import zoo
from vsensor_env import datasets

torch.set_num_threads(1)

# Small but real: the forces depend on the crank's acceleration, which a model must infer from
# second differences of the 5 tracked positions.
FAST = {"max_epochs": 120, "patience": 30, "batch_size": 256, "threads": 1}
HPARAMS = {
    "mlp": {"n_layers": 2, "n_neurons": 64, "lr": 1e-2, "optimizer": "Adam"},
    "cnn1d": {"n_layers": 2, "n_neurons": 32, "lr": 1e-2, "optimizer": "Adam"},
    "gru": {"n_layers": 1, "n_neurons": 32, "lr": 2e-2, "optimizer": "Adam"},
}


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    return real_windows(2400, window=5, n_episodes=2, seed=1)


@pytest.fixture(scope="module")
def fitted(data) -> dict[str, zoo.ZooRegressor]:
    X, y = data
    return {
        name: zoo.make(name, **hp, **FAST).fit(X[:2000], y[:2000]) for name, hp in HPARAMS.items()
    }


def test_registry_lists_models() -> None:
    assert {"mlp", "cnn1d", "gru"} <= set(zoo.available())
    assert isinstance(zoo.make("MLP"), zoo.MLPRegressor)  # names are case-insensitive


@pytest.mark.parametrize("name", sorted(HPARAMS))
def test_model_fits_real_problem(name, data, fitted) -> None:
    X, y = data
    model = fitted[name]
    ev = model.evaluate(X[2000:], y[2000:])  # held-out tail of the time series
    assert ev["mae_normalised"] < 0.02, ev  # measured 0.007-0.009 on Dataset 1
    pred, yt = model.predict(X[2000:]), y[2000:]
    r2 = 1 - ((pred - yt) ** 2).sum(0) / ((yt - yt.mean(0)) ** 2).sum(0)
    assert (r2 > 0.97).all(), r2  # every force explained, measured 0.986-0.999
    assert ev["mae_newton"] == pytest.approx(
        np.mean(np.abs(model.predict(X[2000:]) - y[2000:])), rel=1e-9
    )
    assert len(ev["mae_newton_per_output"]) == 4


@pytest.mark.parametrize("name", sorted(HPARAMS))
def test_fast_single_sample_path_matches_predict(name, data, fitted) -> None:
    X, _ = data
    model = fitted[name]
    batch = model.predict(X[2000:2020])
    single = np.array([model.predict_one(w) for w in X[2000:2020]])
    np.testing.assert_allclose(single, batch, rtol=1e-4, atol=1e-4)


def test_gru_stream_step_equals_predict_on_window_after_reset(data, fitted) -> None:
    X, _ = data
    gru = fitted["gru"]
    for w in X[2000:2010]:
        gru.reset_stream()
        for frame in w:
            out = gru.stream_step(frame)
        np.testing.assert_allclose(out, gru.predict(w[None])[0], rtol=1e-4, atol=1e-4)


def test_window_stream_matches_predict_on_consecutive_frames(fitted) -> None:
    d = real_frames(60, seed=7)
    X, _ = datasets.make_windows(d["points"], d["reactions"], d["episode"], window=5)
    for model in (fitted["mlp"], fitted["gru"]):
        model.reset_stream()
        step = model.stream_step if model.name == "mlp" else model.stream_window_step
        outs = np.array([step(f) for f in d["points"]])
        assert np.isnan(outs[:4]).all()  # no full window yet
        np.testing.assert_allclose(outs[4:], model.predict(X), rtol=1e-4, atol=1e-4)


def test_scalers_fitted_on_training_part_only(data, fitted) -> None:
    X, y = data
    model = fitted["mlp"]
    n_train = 2000 - round(2000 * model.val_fraction)  # last 20 % held out for validation
    np.testing.assert_allclose(model.x_scaler_.min_, X[:n_train].min(axis=(0, 1)))
    np.testing.assert_allclose(
        model.x_scaler_.range_, X[:n_train].max(axis=(0, 1)) - X[:n_train].min(axis=(0, 1))
    )
    np.testing.assert_allclose(model.y_scaler_.min_, y[:n_train].min(axis=0))
    assert model.x_scaler_.min_.shape == (4,) and model.y_scaler_.range_.shape == (4,)


def test_constructor_args_stored_as_given() -> None:
    m = zoo.make("mlp", n_layers=3, optimizer="adam", lr=0.01)
    p = m.get_params()
    assert p["n_layers"] == 3 and p["optimizer"] == "adam" and p["lr"] == 0.01
    assert p["n_neurons"] == 88 and p["batch_size"] == 3127  # defaults: paper Table 4 Model 2
    assert not hasattr(m, "module_")


def test_early_stopping_restores_best_weights(data) -> None:
    X, y = data
    Xtr, ytr = X[:600], y[:600]
    # Validation targets mirrored around their mid-range: the better the fit, the worse the
    # validation loss, so it rises after the first epochs and early stopping must trigger.
    y_bad = ytr.min(0) + ytr.max(0) - ytr
    seen: list[float] = []
    model = zoo.make(
        "mlp",
        n_layers=2,
        n_neurons=32,
        lr=3e-3,
        batch_size=64,
        max_epochs=200,
        patience=5,
        threads=1,
    )
    model.fit(Xtr, ytr, X_val=Xtr, y_val=y_bad, epoch_callback=lambda e, tr, va: seen.append(va))
    h = model.history_
    assert h["stop_reason"] == "patience"
    assert h["n_epochs"] == h["best_epoch"] + 1 + 5 < 200
    assert seen == h["val_loss"]
    assert h["best_epoch"] == int(np.argmin(h["val_loss"]))
    assert max(h["val_loss"]) > min(h["val_loss"])
    # the restored weights reproduce the best epoch's validation loss, not the last one's
    restored = model.evaluate(Xtr, y_bad)["mae_normalised"]
    assert restored == pytest.approx(h["val_loss"][h["best_epoch"]], rel=1e-4)
    assert restored < h["val_loss"][-1]


def test_training_is_deterministic_under_a_seed(data) -> None:
    X, y = data
    kw = {"n_layers": 1, "n_neurons": 16, "batch_size": 64, "max_epochs": 3, "threads": 1}
    a = zoo.make("mlp", seed=3, **kw).fit(X[:500], y[:500]).predict(X[500:520])
    b = zoo.make("mlp", seed=3, **kw).fit(X[:500], y[:500]).predict(X[500:520])
    c = zoo.make("mlp", seed=4, **kw).fit(X[:500], y[:500]).predict(X[500:520])
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("opt", ["sgd", "ADAM", "RMSprop", "adadelta", "Adagrad"])
def test_all_paper_optimizers_case_insensitive(opt, data) -> None:
    X, y = data
    m = zoo.make("mlp", n_layers=1, n_neurons=8, optimizer=opt, lr=1e-3, max_epochs=2, threads=1)
    m.fit(X[:200], y[:200])
    assert m.history_["n_epochs"] == 2 and np.isfinite(m.history_["train_loss"]).all()


def test_threads_argument_sets_torch_threads(data) -> None:
    X, y = data
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        zoo.make("mlp", n_layers=1, n_neurons=8, max_epochs=1, threads=1).fit(X[:100], y[:100])
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_cross_validate_contiguous_folds(data) -> None:
    X, y = data
    folds = zoo.kfold_indices(10, 3)
    assert [t.tolist() for _, t in folds] == [[0, 1, 2], [3, 4, 5, 6], [7, 8, 9]]
    assert all(sorted(np.r_[tr, te].tolist()) == list(range(10)) for tr, te in folds)
    calls: list[tuple[int, int]] = []
    maes = zoo.cross_validate(
        lambda: zoo.make("mlp", n_layers=1, n_neurons=16, batch_size=64, max_epochs=3, threads=1),
        X[:600],
        y[:600],
        k=3,
        seed=0,
        on_epoch=lambda f, e, tr, va: calls.append((f, e)),
    )
    assert maes.shape == (3,) and np.isfinite(maes).all() and (maes > 0).all()
    assert calls == [(f, e) for f in range(3) for e in range(3)]


# ------------------------------------------------------------------------------ bad input
def test_bad_shapes_raise_clear_errors(data, fitted) -> None:
    X, y = data
    m = zoo.make("mlp", max_epochs=1)
    with pytest.raises(ValueError, match=r"shape \(batch, window, features\).*\(5, 4, 1, 1\)"):
        m.fit(X[0][..., None, None], y[:5])
    with pytest.raises(ValueError, match="1 rows but X has 5"):  # 2-D X: one-frame windows
        m.fit(X[0], y[:1])
    with pytest.raises(ValueError, match=r"y must have shape \(batch, 4\)"):
        m.fit(X[:10], y[:10, :3, None])
    with pytest.raises(ValueError, match="10 rows but X has 9"):
        m.fit(X[:9], y[:10])
    with pytest.raises(ValueError, match="window 4, the model was fitted with 5"):
        fitted["mlp"].predict(X[:3, :4])
    with pytest.raises(ValueError, match=r"window must have shape \(5, 4\)"):
        fitted["mlp"].predict_one(X[:2])
    with pytest.raises(ValueError, match="not fitted"):
        zoo.make("gru").predict(X[:2])


def test_nan_and_inf_inputs_raise(data) -> None:
    X, y = data
    Xn = X[:50].copy()
    Xn[7, 2, 1] = np.nan
    m = zoo.make("mlp", max_epochs=1)
    with pytest.raises(
        ValueError, match=r"X contains 1 NaN/inf value\(s\), first at index \(7, 2, 1\)"
    ):
        m.fit(Xn, y[:50])
    yi = y[:50].copy()
    yi[3, 0] = np.inf
    with pytest.raises(ValueError, match="y contains 1 NaN/inf"):
        m.fit(X[:50], yi)


def test_bad_names_and_hyperparameters_raise() -> None:
    with pytest.raises(
        ValueError, match=r"unknown model 'transformer'; available: cnn1d, gru, mlp"
    ):
        zoo.make("transformer")
    with pytest.raises(
        ValueError, match=r"unknown hyperparameter\(s\) 'n_units'.*allowed: n_layers"
    ):
        zoo.make("mlp", n_units=3)
    X = np.zeros((20, 5, 4), np.float32)
    y = np.zeros((20, 4), np.float32)
    with pytest.raises(ValueError, match=r"unknown optimizer 'lbfgs'; allowed.*SGD, Adam, RMSprop"):
        zoo.make("mlp", optimizer="lbfgs").fit(X, y)
    with pytest.raises(ValueError, match="lr=-1.0 must be a positive"):
        zoo.make("mlp", lr=-1.0).fit(X, y)
    with pytest.raises(ValueError, match="kernel_size=4 must be odd"):
        zoo.make("cnn1d", kernel_size=4).fit(X, y)
    with pytest.raises(ValueError, match=r"val_fraction=1.5 must be a number in \[0, 1\)"):
        zoo.make("gru", val_fraction=1.5).fit(X, y)


def test_corrupt_data_file_gets_the_dataset_loaders_message(tmp_path):
    from vsensor_env.datasets.windows import load_windows

    bad = tmp_path / "bad.npz"
    bad.write_text("not an archive")
    with pytest.raises(ValueError, match="truncated or corrupt"):
        load_windows(bad)
