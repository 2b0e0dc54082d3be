"""FourBarVision model zoo: virtual-sensor regressors from tracked joint windows to the four
ground reactions ``[F_xA, F_yA, F_xB, F_yB]`` [N].

>>> import zoo
>>> model = zoo.make("mlp", n_layers=10, n_neurons=88)   # the paper's Table 4 Model 2
>>> model.fit(X, y).predict(X_new)                        # X: (batch, window, 4) mm
>>> model.save("model2.pt"); same = zoo.load("model2.pt")
>>> gru = zoo.make("gru", n_neurons=64, burn_in=30).fit_sequences(runs)  # whole runs, TBPTT
>>> gru.predict_sequences([points])[0]                     # (n, 4) N, NaN for 29 frames

The zoo is a leaf library: it imports nothing from ``vsensor_env``. Its modules form a chain
without cycles: ``checkpoint`` (file format) <- ``base`` (machinery) <- ``models`` (models,
registry, ``load``); ``validation`` uses ``base``; ``presets`` is plain data. Optional
arguments are keyword-only throughout. Attributes are imported lazily (PEP 562) so that
importing ``zoo`` for its presets does not pay for importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any

#: public name -> module defining it
_EXPORTS: dict[str, str] = {
    "make": "zoo.models",
    "available": "zoo.models",
    "register": "zoo.models",
    "model_class": "zoo.models",
    "MLPRegressor": "zoo.models",
    "CNN1DRegressor": "zoo.models",
    "GRURegressor": "zoo.models",
    "ZooRegressor": "zoo.base",
    "RecurrentRegressor": "zoo.base",
    "MinMaxScaler": "zoo.base",
    "OPTIMIZER_NAMES": "zoo.base",
    "save": "zoo.models",
    "load": "zoo.models",
    "from_checkpoint": "zoo.models",
    "cross_validate": "zoo.validation",
    "kfold_indices": "zoo.validation",
    "PAPER_TABLE4": "zoo.presets",
    "preset": "zoo.presets",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        try:
            module = importlib.import_module(_EXPORTS[name])
        except ModuleNotFoundError as exc:
            if exc.name != "torch":
                raise
            raise ModuleNotFoundError(
                f"zoo.{name} needs torch, which is not installed: "
                "pip install 'fourbarvision[learned]'",
                name="torch",
            ) from None
        value = getattr(module, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'zoo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
