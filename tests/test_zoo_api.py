"""The zoo's public API: an acyclic leaf package, keyword-only options, ``__all__``, and the
scikit-learn estimator protocol (``get_params``/``set_params``/``clone``)."""

from __future__ import annotations

import ast
import importlib
import inspect
from pathlib import Path

import numpy as np
import pytest
import torch
from real_data import real_windows

import zoo

torch.set_num_threads(1)

ZOO_DIR = Path(zoo.__file__).parent
PUBLIC_MODULES = ["zoo.base", "zoo.checkpoint", "zoo.models", "zoo.presets", "zoo.validation"]


def _imports(path: Path) -> set[str]:
    """Every module a file imports, at top level or inside functions."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names}
    return found


def test_zoo_modules_import_no_circle_and_nothing_from_vsensor_env() -> None:
    modules = {f"zoo.{p.stem}": p for p in ZOO_DIR.glob("*.py") if p.stem != "__init__"}
    graph = {m: {i for i in _imports(p) if i in modules and i != m} for m, p in modules.items()}
    assert graph["zoo._files"] == set()
    assert graph["zoo.checkpoint"] == {"zoo._files"}
    assert graph["zoo.base"] == {"zoo.checkpoint"}
    assert graph["zoo.models"] == {"zoo.base", "zoo.checkpoint"}

    def visit(m: str, path: tuple[str, ...]) -> None:
        assert m not in path, f"import circle: {' -> '.join((*path, m))}"
        for n in graph[m]:
            visit(n, (*path, m))

    for m in graph:
        visit(m, ())
    for m, p in modules.items():
        leaks = {i for i in _imports(p) if i.split(".")[0] == "vsensor_env"}
        assert not leaks, f"{m} imports {leaks}"


@pytest.mark.parametrize("module", PUBLIC_MODULES)
def test_public_modules_declare_all(module) -> None:
    mod = importlib.import_module(module)
    assert mod.__all__ and len(set(mod.__all__)) == len(mod.__all__)
    missing = [n for n in mod.__all__ if not hasattr(mod, n)]
    assert not missing, missing
    defined_here = {
        n
        for n, v in vars(mod).items()
        if not n.startswith("_")
        and (inspect.isfunction(v) or inspect.isclass(v))
        and v.__module__ == module
    }
    assert defined_here <= set(mod.__all__), defined_here - set(mod.__all__)


def test_package_exports_resolve() -> None:
    for name in zoo.__all__:
        assert getattr(zoo, name) is not None
    assert zoo.load is importlib.import_module("zoo.models").load


def _callables() -> list[tuple[str, object]]:
    from zoo import base, models, presets, validation

    out: list[tuple[str, object]] = []
    for cls in (zoo.MLPRegressor, zoo.CNN1DRegressor, zoo.GRURegressor, base.ZooRegressor):
        out.append((f"{cls.__name__}.__init__", cls.__init__))
        for meth in ("fit", "predict", "evaluate", "save"):
            out.append((f"{cls.__name__}.{meth}", getattr(cls, meth)))
    out.append(("GRURegressor.fit_sequences", zoo.GRURegressor.fit_sequences))
    out.append(("GRURegressor.predict_sequences", zoo.GRURegressor.predict_sequences))
    for fn in (models.make, models.load, models.save, presets.preset, validation.cross_validate):
        out.append((fn.__name__, fn))
    for fn in (base.check_X, base.check_y, base.check_runs):
        out.append((fn.__name__, fn))
    return out


@pytest.mark.parametrize("name, fn", _callables(), ids=[n for n, _ in _callables()])
def test_optional_arguments_are_keyword_only(name, fn) -> None:
    for p in inspect.signature(fn).parameters.values():
        if p.default is not inspect.Parameter.empty:
            assert p.kind is p.KEYWORD_ONLY, f"{name}: {p.name} can be given positionally"


def test_kfold_indices_keeps_k_as_its_primary_parameter() -> None:
    # The one documented exception: the number of folds, like KFold(n_splits, *, ...).
    assert [p.name for p in inspect.signature(zoo.kfold_indices).parameters.values()] == ["n", "k"]
    assert [t.tolist() for _, t in zoo.kfold_indices(4, k=2)] == [[0, 1], [2, 3]]


def test_positional_options_are_refused() -> None:
    with pytest.raises(TypeError):
        zoo.MLPRegressor(2, 16)
    X, y = real_windows(200, window=5, seed=2)
    with pytest.raises(TypeError):
        zoo.make("mlp", max_epochs=1).fit(X, y, X, y)
    with pytest.raises(TypeError):
        zoo.cross_validate(lambda: zoo.make("mlp"), X, y, 3)


# ------------------------------------------------------------------------------ scikit-learn
@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    return real_windows(900, window=5, seed=2)


@pytest.mark.parametrize(
    "name, hp",
    [
        ("mlp", {"n_layers": 2, "n_neurons": 16}),
        ("cnn1d", {"n_layers": 1, "n_neurons": 8}),
        ("gru", {"n_neurons": 8, "burn_in": 7, "tbptt_steps": 33}),
    ],
)
def test_sklearn_clone_of_a_fitted_model_is_unfitted_and_refits_the_same(name, hp, data) -> None:
    from sklearn.base import clone

    X, y = data
    model = zoo.make(name, **hp, lr=np.float64(3e-3), batch_size=64, max_epochs=3, threads=1)
    model.fit(X, y)
    twin = clone(model)
    assert type(twin) is type(model) and twin is not model
    assert twin.get_params() == model.get_params()
    assert not any(k.endswith("_") and not k.startswith("_") for k in vars(twin)), vars(twin)
    with pytest.raises(ValueError, match="not fitted"):
        twin.predict(X[:2])
    twin.fit(X, y)  # same parameters, seed and data: the same model
    np.testing.assert_array_equal(twin.predict(X[:50]), model.predict(X[:50]))


def test_get_params_and_set_params_follow_the_sklearn_protocol() -> None:
    m = zoo.make("gru", n_neurons=12, seed=5)
    assert m.get_params(deep=True) == m.get_params(deep=False) == m.get_params()
    p = m.get_params()
    assert list(p)[:2] == ["n_layers", "n_neurons"]  # the model's own arguments first
    assert {"burn_in", "tbptt_steps", "lr", "seed", "threads"} <= set(p)
    assert p["n_neurons"] == 12 and p["burn_in"] == 30 and p["tbptt_steps"] == 30
    assert m.set_params(lr=0.5, burn_in=4) is m
    assert m.lr == 0.5 and m.burn_in == 4
    assert type(m)(**m.get_params()).get_params() == m.get_params()
    with pytest.raises(
        ValueError, match=r"unknown parameter 'hidden' for 'gru'; allowed: n_layers"
    ):
        m.set_params(hidden=3)
