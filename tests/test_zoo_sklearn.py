"""The zoo regressors against scikit-learn's own tools (>= 1.6, the tags protocol).

scikit-learn's common checks (``parametrize_with_checks``) run on the installed version with a
small ``max_epochs`` to stay fast; none is declared as an expected failure: 2-D input is a
batch of one-frame windows, so every check applies. Sensors use 3-D windows of the four
reactions, checked in test_zoo_models.py.
"""

from __future__ import annotations

import numpy as np
import pytest

sklearn = pytest.importorskip("sklearn")
from sklearn.base import is_regressor  # noqa: E402
from sklearn.model_selection import GridSearchCV, KFold, cross_val_score  # noqa: E402
from sklearn.pipeline import make_pipeline  # noqa: E402
from sklearn.preprocessing import FunctionTransformer, StandardScaler  # noqa: E402
from sklearn.utils import get_tags  # noqa: E402
from sklearn.utils.estimator_checks import parametrize_with_checks  # noqa: E402

import zoo  # noqa: E402

TINY = {
    "mlp": dict(n_layers=1, n_neurons=8),
    "cnn1d": dict(n_layers=1, n_neurons=4),
    "gru": dict(n_neurons=4),
}


def _tiny(name: str, **kw):
    return zoo.make(name, **{"max_epochs": 3, "batch_size": 64, "threads": 1, **TINY[name], **kw})


@parametrize_with_checks([_tiny(name) for name in TINY])
def test_sklearn_common_checks(estimator, check) -> None:
    check(estimator)


@pytest.fixture(scope="module")
def windows():
    """A learnable toy: 3-frame windows of 4 signals, 4 outputs linear in the last frame."""
    rng = np.random.default_rng(0)
    X = rng.normal(size=(240, 3, 4))
    y = X[:, -1, :] @ rng.normal(size=(4, 4)) * 100.0 + 50.0
    return X, y


@pytest.mark.parametrize("name", sorted(TINY))
def test_tags_say_a_multi_output_regressor_of_2d_and_3d_input(name) -> None:
    est = _tiny(name)
    tags = get_tags(est)
    assert is_regressor(est) and tags.estimator_type == "regressor"
    assert tags.input_tags.two_d_array and tags.input_tags.three_d_array
    assert tags.target_tags.multi_output and tags.target_tags.required


def test_pipeline_with_a_sklearn_step_in_front_cross_validates(windows) -> None:
    X, y = windows
    flat = X.reshape(len(X), -1)
    scores = cross_val_score(make_pipeline(StandardScaler(), _tiny("mlp")), flat, y, cv=KFold(3))
    assert scores.shape == (3,) and np.isfinite(scores).all()
    pipe = make_pipeline(StandardScaler(), _tiny("mlp", lr=1e-2, max_epochs=40, n_neurons=32))
    assert pipe.fit(flat, y).score(flat, y) > 0.5  # R² of a linear map learned in 40 epochs
    # 3-D windows through a step that keeps their shape
    keep = make_pipeline(FunctionTransformer(lambda a: a / 100.0), _tiny("cnn1d")).fit(X, y)
    assert keep.predict(X).shape == (len(X), 4)


def test_grid_search_over_zoo_hyperparameters(windows) -> None:
    X, y = windows
    search = GridSearchCV(_tiny("mlp"), {"n_neurons": [4, 8]}, cv=KFold(2)).fit(X, y)
    assert search.best_params_["n_neurons"] in (4, 8)
    assert search.best_estimator_.predict(X[:5]).shape == (5, 4)


def test_score_is_sklearn_r2(windows) -> None:
    from sklearn.metrics import r2_score

    X, y = windows
    est = _tiny("gru").fit(X, y)
    assert est.score(X, y) == pytest.approx(r2_score(y, est.predict(X)), rel=1e-9, abs=1e-12)
    est1 = _tiny("mlp").fit(X, y[:, 0])  # 1-D y: 1-D predictions, as scikit-learn does
    assert est1.predict(X).shape == (len(X),)
    assert est1.score(X, y[:, 0]) == pytest.approx(r2_score(y[:, 0], est1.predict(X)))
