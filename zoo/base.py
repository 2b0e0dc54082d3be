"""Common machinery of every zoo model: input checks, min-max scalers, the training loops.

Conventions (scikit-learn / skorch style, duck-typed: scikit-learn is not needed at run time,
but :func:`sklearn.base.clone` and friends work on zoo models):

* constructor arguments are keyword-only, stored unchanged as attributes and returned by
  :meth:`ZooRegressor.get_params`; they are only validated when a ``fit`` method runs;
* everything learned ends in ``_``: ``module_`` (the torch network), ``x_scaler_``,
  ``y_scaler_``, ``history_``, ``window_``, ``n_features_``, ``best_val_loss_``, ``fit_mode_``.

Shapes: ``X`` is ``(batch, window, features)`` (for this project features are the tracked
``[x1, y1, x2, y2]`` in mm), ``y`` is ``(batch, 4)``: ``[F_xA, F_yA, F_xB, F_yB]`` in N.
As for any scikit-learn regressor, a 2-D ``X`` ``(batch, features)`` is a batch of one-frame
windows, and ``y`` may be 1-D ``(batch,)`` (``predict`` then returns 1-D) or have any number of
columns; the sensors always use 3-D windows and the four reactions.
Recurrent models (:class:`RecurrentRegressor`) can also be trained on whole runs, a list of
``(points (n, features), reactions (n, 4))`` pairs (:meth:`RecurrentRegressor.fit_sequences`).

Normalisation (paper Eq. 1): inputs and outputs are min-max scaled to [0, 1] with statistics of
the *training* data. Inputs are scaled **per feature** (x1, y1, x2, y2) with the minimum and
maximum taken over all frames of all training windows, not per flattened column as in the
paper. Each flattened column of a window is the same signal shifted by one frame, so both give
practically the same statistics, and per-feature scaling is what a frame-by-frame streaming
model (GRU) needs. Outputs are scaled per column. A constant column gets a range of 1.

Losses and ``history_`` are MAE in normalised units (the paper's Table 4 figures 0.004-0.006);
:meth:`ZooRegressor.evaluate` also gives MAE in newtons.

Module graph: this module imports :mod:`zoo.checkpoint` (the file format) and nothing else of
the zoo; :mod:`zoo.models` builds on it and holds the registry and :func:`zoo.load`.
"""

from __future__ import annotations

import copy
import inspect
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from zoo.checkpoint import build_checkpoint, write_checkpoint

__all__ = [
    "DEVICES",
    "N_OUTPUTS",
    "OPTIMIZERS",
    "OPTIMIZER_NAMES",
    "EpochCallback",
    "MinMaxScaler",
    "NotFittedError",
    "RecurrentRegressor",
    "ZooRegressor",
    "check_X",
    "check_runs",
    "check_y",
    "resolve_device",
    "resolve_optimizer",
]

#: Optimizers of the paper (Table 2), lower-case name -> torch class name.
OPTIMIZERS: dict[str, str] = {
    "sgd": "SGD",
    "adam": "Adam",
    "rmsprop": "RMSprop",
    "adadelta": "Adadelta",
    "adagrad": "Adagrad",
}
OPTIMIZER_NAMES: tuple[str, ...] = tuple(OPTIMIZERS.values())

#: Number of outputs of a checkpoint that does not record it (files written before the zoo
#: learned its width from the targets: a four-bar's [F_xA, F_yA, F_xB, F_yB]). A model's own
#: width is ``n_outputs_``, learned from y in fit.
N_OUTPUTS = 4

#: Signature of the per-epoch hook: (epoch, train_loss, val_loss) in normalised MAE.
EpochCallback = Callable[[int, float, float], None]

#: Samples (windows) or frames per inference call: bounds the memory of predict.
_INFERENCE_CHUNK = 65536

#: Limits on sizes read from options and files, checked before anything is allocated: far
#: above any model of the paper (Table 2: up to 10 layers of 100 units), far below what a
#: crafted file could ask for (10^7 units is 400 TB of weights).
MAX_LAYERS = 1000
MAX_WIDTH = 100_000
MAX_WEIGHTS = 100_000_000  # 400 MB of float32
MAX_LR = 10.0


DEVICES = ("cpu", "cuda", "cuda:N", "mps", "auto")


def resolve_device(device: str | torch.device) -> torch.device:
    """The torch device for a zoo ``device`` argument (see :class:`ZooRegressor`).

    Raises:
        ValueError: an unknown name, or a device this machine does not have (with what to use).
    """
    if isinstance(device, torch.device):
        name = str(device)
    elif isinstance(device, str):
        name = device.strip().lower()
    else:
        raise ValueError(f"device={device!r} must be a string, one of {', '.join(DEVICES)}")
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        mps = getattr(torch.backends, "mps", None)
        if mps is not None and mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    kind, _, index = name.partition(":")
    if kind not in ("cpu", "cuda", "mps") or (index and (kind != "cuda" or not index.isdigit())):
        raise ValueError(f"device={device!r} is not a device; allowed: {', '.join(DEVICES)}")
    if kind == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if n == 0 or (index and int(index) >= n):
            raise ValueError(
                f"device={device!r}: this machine has {n} CUDA device(s) (torch "
                f"{torch.__version__}, CUDA build: {torch.version.cuda is not None}); use "
                "device='cpu' or 'auto', or install a CUDA build of torch"
            )
    if kind == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise ValueError(f"device={device!r}: MPS is not available here; use 'cpu' or 'auto'")
    return torch.device(name)


def resolve_optimizer(name: str) -> str:
    """Canonical torch name of an optimizer given case-insensitively ("adam" -> "Adam")."""
    if not isinstance(name, str) or name.lower() not in OPTIMIZERS:
        raise ValueError(
            f"unknown optimizer {name!r}; allowed (case-insensitive): {', '.join(OPTIMIZER_NAMES)}"
        )
    return OPTIMIZERS[name.lower()]


class NotFittedError(ValueError, AttributeError):
    """Raised by a zoo model used before ``fit``; scikit-learn's own ``NotFittedError`` when
    scikit-learn is installed (the zoo does not need it), so that its tools recognise it."""


def _not_fitted_error(message: str) -> Exception:
    try:
        from sklearn.exceptions import NotFittedError as SklearnNotFitted
    except ImportError:  # scikit-learn is optional
        return NotFittedError(message)
    return SklearnNotFitted(message)


def _as_numeric(a: Any, name: str) -> np.ndarray:
    if a is None:
        raise ValueError(f"this model requires {name} to be passed, but the target {name} is None"
                         if name.startswith("y") else f"{name} is None; give an array")  # fmt: skip
    if type(a).__module__.startswith("scipy.sparse"):
        raise TypeError(f"{name} is a scipy sparse matrix; sparse input is not supported, "
                        "give a dense array (X.toarray())")  # fmt: skip
    try:
        arr = np.asarray(a)
    except Exception as exc:  # ragged lists and the like
        raise ValueError(f"{name} cannot be read as an array: {exc}") from exc
    if arr.dtype == object:
        arr = arr.astype(np.float64)  # numbers held as objects; anything else: TypeError
    if arr.dtype.kind == "c":
        raise ValueError(f"{name}: Complex data not supported; give real numbers")
    if arr.dtype.kind not in "fiub":
        raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
    return arr


def check_X(
    X: Any, *, name: str = "X", window: int | None = None, n_features: int | None = None
) -> np.ndarray:
    """Validate windows ``(batch, window, features)`` and return them as float32; a 2-D
    ``(batch, features)`` is a batch of one-frame windows (scikit-learn's tabular input)."""
    arr = _as_numeric(X, name)
    if arr.ndim == 2:
        arr = arr[:, None, :]
    if arr.ndim != 3:
        hint = " Reshape your data: X.reshape(-1, 1) (one feature) or X.reshape(1, -1)"
        raise ValueError(
            f"{name} must have shape (batch, window, features) or (batch, features), "
            f"got shape {arr.shape}.{hint if arr.ndim == 1 else ''}"
        )
    if arr.shape[0] == 0 or arr.shape[1] == 0 or arr.shape[2] == 0:
        what = "sample" if arr.shape[0] == 0 else ("frame" if arr.shape[1] == 0 else "feature")
        raise ValueError(
            f"{name} must not be empty: 0 {what}(s) (shape={tuple(np.shape(X))}) while a "
            "minimum of 1 is required."
        )
    if window is not None and arr.shape[1] != window:
        raise ValueError(f"{name} has window {arr.shape[1]}, the model was fitted with {window}")
    return _finite_features(arr, name, n_features)


def _finite_features(arr: np.ndarray, name: str, n_features: int | None) -> np.ndarray:
    """``arr`` (features on its last axis) as float32, checked finite and, when ``n_features``
    is given, against the fitted number of features."""
    if n_features is not None and arr.shape[-1] != n_features:
        raise ValueError(
            f"{name} has {arr.shape[-1]} features, but it is expecting {n_features} features "
            "as input (the number it was fitted with)"
        )
    arr = arr.astype(np.float32, copy=False)
    _check_finite(arr, name)
    return arr


def check_y(y: Any, n: int, *, name: str = "y", n_outputs: int | None = None) -> np.ndarray:
    """Validate targets ``(n, 4)`` (or ``(n,)``, or ``(n, k)``) and return them as float64
    (newtons), 2-D; ``n_outputs`` checks the number of columns."""
    arr = _as_numeric(y, name)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] == 0 or (n_outputs is not None and arr.shape[1] != n_outputs):
        want = N_OUTPUTS if n_outputs is None else n_outputs
        raise ValueError(
            f"{name} must have shape (batch, {want}) = [F_xA, F_yA, F_xB, F_yB] (or (batch,) "
            f"for one output), got shape {arr.shape}"
        )
    if arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} rows but X has {n} windows")
    arr = arr.astype(np.float64, copy=False)
    _check_finite(arr, name)
    return arr


def _check_points(points: Any, name: str, n_features: int | None) -> np.ndarray:
    """One run's points ``(n, features)``, finite, as float32."""
    arr = _as_numeric(points, name)
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"{name} must have shape (frames, features), got shape {arr.shape}")
    return _finite_features(arr, name, n_features)


def check_runs(
    runs: Any, *, name: str = "runs", n_features: int | None = None, targets: bool = True
) -> list[tuple[np.ndarray, np.ndarray]] | list[np.ndarray]:
    """Validate whole runs for sequence training or prediction.

    With ``targets`` each run is a pair ``(points (n, features) mm, reactions (n, 4) N)``,
    returned as (float32, float64) arrays; without, each run is a points array. Runs must be
    finite: split them at lost markers (NaN points) first.
    """
    if isinstance(runs, np.ndarray) or not isinstance(runs, Sequence) or len(runs) == 0:
        what = "(points, reactions) pairs" if targets else "points arrays (frames, features)"
        raise ValueError(f"{name} must be a non-empty list of {what}, got {type(runs).__name__}")
    out: list[Any] = []
    for i, run in enumerate(runs):
        if not targets:
            out.append(_check_points(run, f"{name}[{i}]", n_features))
            continue
        if not isinstance(run, Sequence) or len(run) != 2:
            raise ValueError(f"{name}[{i}] must be a (points, reactions) pair")
        pts = _check_points(run[0], f"{name}[{i}] points", n_features)
        y = _as_numeric(run[1], f"{name}[{i}] reactions")
        # The forces' width: the first run's (a linkage's reactions), the same for every run.
        width = out[0][1].shape[1] if out else (y.shape[1] if y.ndim == 2 else N_OUTPUTS)
        if y.shape != (pts.shape[0], width) or width < 1:
            raise ValueError(
                f"{name}[{i}] reactions must have shape ({pts.shape[0]}, {width}) "
                f"= [F_xA, F_yA, F_xB, F_yB] per frame, got shape {y.shape}"
            )
        y = y.astype(np.float64, copy=False)
        _check_finite(y, f"{name}[{i}] reactions")
        out.append((pts, y))
    if n_features is None and len({r[0].shape[1] if targets else r.shape[1] for r in out}) > 1:
        raise ValueError(f"the runs of {name} have different numbers of features")
    return out


def _check_finite(arr: np.ndarray, name: str) -> None:
    finite = np.isfinite(arr)
    if not finite.all():
        bad = np.argwhere(~finite)
        first = tuple(int(i) for i in bad[0])
        raise ValueError(
            f"{name} contains {bad.shape[0]} NaN/inf value(s), first at index {first}; "
            "clean or drop those samples first"
        )


class MinMaxScaler:
    """Per-column min-max scaling to [0, 1] (paper Eq. 1), columns on the last axis.

    Learned: ``min_`` and ``range_`` (per column), set by :meth:`fit` or
    :meth:`from_state_dict`.
    """

    def fit(self, a: np.ndarray) -> MinMaxScaler:
        a = np.asarray(a, dtype=np.float64).reshape(-1, np.shape(a)[-1])
        lo, hi = a.min(axis=0), a.max(axis=0)
        rng = hi - lo
        # A constant column would divide by zero; a range of 1 maps it to 0 instead.
        rng[~(rng > 0)] = 1.0
        self.min_, self.range_ = lo, rng
        return self

    def _fitted(self) -> None:
        if not hasattr(self, "min_") or not hasattr(self, "range_"):
            raise ValueError("scaler is not fitted")

    def transform(self, a: np.ndarray) -> np.ndarray:
        self._fitted()
        return (np.asarray(a, dtype=np.float64) - self.min_) / self.range_

    def inverse_transform(self, a: np.ndarray) -> np.ndarray:
        self._fitted()
        return np.asarray(a, dtype=np.float64) * self.range_ + self.min_

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Tensors only, so that checkpoints load with ``torch.load(weights_only=True)``."""
        self._fitted()
        return {"min": torch.from_numpy(self.min_.copy()), "range": torch.from_numpy(self.range_)}

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> MinMaxScaler:
        try:
            lo = np.asarray(state["min"], dtype=np.float64)
            rng = np.asarray(state["range"], dtype=np.float64)
        except (KeyError, TypeError) as exc:
            raise ValueError(f"bad scaler state: {exc!r}") from exc
        if lo.shape != rng.shape or lo.ndim != 1 or not (rng > 0).all():
            raise ValueError(f"bad scaler state: min {lo.shape}, range {rng.shape}")
        scaler = cls()
        scaler.min_, scaler.range_ = lo, rng
        return scaler

    def __repr__(self) -> str:
        if not hasattr(self, "min_"):
            return "MinMaxScaler()"
        return f"MinMaxScaler(min_={self.min_}, range_={self.range_})"


def _require_int(name: str, value: Any, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name}={value!r} must be an integer >= {low}")
    if high is not None and value > high:
        raise ValueError(f"{name}={value!r} must be an integer between {low} and {high}")
    return int(value)


def _require_positive_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise ValueError(f"{name}={value!r} must be a positive number")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name}={value!r} must be a positive finite number")
    return value


class ZooRegressor:
    """Base class of the zoo: window regressors trained with MAE as in the paper (sec. 2.4).

    Training parameters (keyword-only, shared by all models):

    optimizer: one of SGD, Adam, RMSprop, Adadelta, Adagrad (case-insensitive).
    lr: learning rate. batch_size: samples per step (clamped to the training-set size); for
        :meth:`RecurrentRegressor.fit_sequences`, runs per step.
    max_epochs: epoch limit (paper: 1000).
    patience: early stopping; training stops after ``patience`` epochs without a new best
        validation loss and the best weights are restored (paper: 50). ``None`` disables it
        (the best weights are still restored at the end).
    val_fraction: when ``fit`` gets no validation set, the **last** ``val_fraction`` of the
        samples (in the given order, i.e. the latest part of the time series) is held out for
        validation; no shuffling, so neighbouring, nearly identical windows don't leak across
        the split. 0 monitors the training loss instead.
    seed: seeds weight initialisation and batch shuffling; same seed, data and thread count give
        the same model.
    threads: if set, ``torch.set_num_threads(threads)`` is called on purpose in ``fit`` and
        ``predict`` (process-wide). ``None`` leaves torch's setting alone.
    device: where the network trains and runs batched inference: ``"cpu"`` (the default),
        ``"cuda"``, ``"cuda:N"``, ``"mps"`` or ``"auto"`` (the first of cuda, mps, cpu that is
        available). Weights are created on the CPU under ``seed`` and then moved, so a CPU fit
        is exactly as before; checkpoints always hold CPU tensors and load on any machine.
        :meth:`predict_one` and :meth:`stream_step` always run on the CPU in numpy: one frame
        is a few microseconds there, less than one transfer to a GPU.
    verbose: 0 silent (the library default), 1 a tqdm progress bar over epochs.

    scikit-learn: ``get_params``/``set_params``, ``score`` (R²), ``n_features_in_`` and
    ``__sklearn_tags__`` (a multi-output regressor of 2-D and 3-D input), so ``clone``,
    ``Pipeline``, ``cross_val_score``, ``GridSearchCV`` and ``is_regressor`` work. All of
    scikit-learn's common checks (``check_estimator``) pass for every model with no expected
    failure declared: 2-D input ``(batch, features)`` is a batch of one-frame windows and a
    1-D ``y`` gives 1-D predictions (tests/test_zoo_sklearn.py). Its checks train with the
    model's own ``max_epochs``: give a small one (the tags declare ``poor_score``).
    """

    #: Registry name, set by subclasses.
    name: ClassVar[str] = ""
    #: scikit-learn < 1.6 reads this; newer versions read :meth:`__sklearn_tags__`.
    _estimator_type: ClassVar[str] = "regressor"

    def __init__(
        self,
        *,
        optimizer: str = "Adam",
        lr: float = 1e-3,
        batch_size: int = 256,
        max_epochs: int = 1000,
        patience: int | None = 50,
        val_fraction: float = 0.2,
        seed: int = 0,
        threads: int | None = None,
        verbose: int = 0,
        device: str = "cpu",
    ) -> None:
        self.optimizer = optimizer
        self.lr = lr
        self.batch_size = batch_size
        self.max_epochs = max_epochs
        self.patience = patience
        self.val_fraction = val_fraction
        self.seed = seed
        self.threads = threads
        self.verbose = verbose
        self.device = device

    # ------------------------------------------------------------------ parameters
    @classmethod
    def param_names(cls) -> list[str]:
        """Constructor argument names: the model's own first, then its bases' ones."""
        names: list[str] = []
        for klass in cls.__mro__:
            if not (isinstance(klass, type) and issubclass(klass, ZooRegressor)):
                continue
            if "__init__" not in vars(klass):
                continue
            for p in inspect.signature(klass.__init__).parameters.values():
                if p.name == "self" or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
                    continue
                if p.name not in names:
                    names.append(p.name)
        return names

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Constructor arguments as given (scikit-learn protocol).

        No zoo parameter is itself an estimator, so ``deep`` changes nothing; it is part of the
        protocol that :func:`sklearn.base.clone` and grid searches call.
        """
        return {k: getattr(self, k) for k in self.param_names()}

    def set_params(self, **params: Any) -> ZooRegressor:
        """Set constructor arguments (validated at the next fit); returns ``self``."""
        allowed = self.param_names()
        for k, v in params.items():
            if k not in allowed:
                raise ValueError(
                    f"unknown parameter {k!r} for {self.name!r}; allowed: {', '.join(allowed)}"
                )
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # ------------------------------------------------------------------ scikit-learn protocol
    def __sklearn_tags__(self) -> Any:
        """scikit-learn >= 1.6 estimator tags (only scikit-learn calls this, so only it imports
        scikit-learn). A regressor that takes 2-D input (one-frame windows) as well as its
        native 3-D windows, several outputs, and needs ``y``. ``poor_score``: the common checks
        train with the model's own ``max_epochs``, so give a small one there (few epochs score
        low on their toy data). ``non_deterministic`` is False: same seed, data and threads
        give the same model."""
        from sklearn.utils import InputTags, RegressorTags, Tags, TargetTags

        return Tags(
            estimator_type="regressor",
            target_tags=TargetTags(required=True, multi_output=True, single_output=True),
            regressor_tags=RegressorTags(poor_score=True),
            input_tags=InputTags(two_d_array=True, three_d_array=True),
        )

    @property
    def n_features_in_(self) -> int:
        """Features per frame seen in ``fit`` (scikit-learn's name for ``n_features_``)."""
        if not hasattr(self, "n_features_"):
            raise AttributeError(f"this {type(self).__name__} is not fitted: no n_features_in_")
        return self.n_features_

    def score(self, X: Any, y: Any, sample_weight: Any = None) -> float:
        """Coefficient of determination R² of ``predict(X)`` against ``y``, averaged uniformly
        over the outputs (scikit-learn's regressor score; a constant output column scores 1
        when predicted exactly, else 0)."""
        pred = np.asarray(self.predict(X), dtype=np.float64)
        pred = pred.reshape(pred.shape[0], -1)
        y = check_y(y, pred.shape[0], name="y", n_outputs=pred.shape[1])
        w = np.ones(y.shape[0]) if sample_weight is None else np.asarray(sample_weight, float)
        w = w[:, None]
        ss_res = (w * (y - pred) ** 2).sum(axis=0)
        ss_tot = (w * (y - np.average(y, axis=0, weights=w[:, 0])) ** 2).sum(axis=0)
        r2 = np.where(ss_tot > 0, 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, 1.0),
                      np.where(ss_res > 0, 0.0, 1.0))  # fmt: skip
        return float(r2.mean())

    def _check_params(self) -> None:
        """Validate hyperparameters (called by fit); subclasses extend it."""
        resolve_optimizer(self.optimizer)
        if _require_positive_float("lr", self.lr) > MAX_LR:
            raise ValueError(f"lr={self.lr!r} must be at most {MAX_LR:g} (a learning rate)")
        _require_int("batch_size", self.batch_size, 1)
        _require_int("max_epochs", self.max_epochs, 1)
        if self.patience is not None:
            _require_int("patience", self.patience, 1)
        vf = self.val_fraction
        if isinstance(vf, bool) or not isinstance(vf, int | float) or not 0 <= vf < 1:
            raise ValueError(f"val_fraction={vf!r} must be a number in [0, 1)")
        _require_int("seed", self.seed, 0)
        if self.threads is not None:
            _require_int("threads", self.threads, 1)
        resolve_device(self.device)

    # ------------------------------------------------------------------ subclass hooks
    def _build_module(self, window: int, n_features: int) -> nn.Module:
        """The torch network mapping scaled ``(batch, window, features)`` to ``(batch, 4)``."""
        raise NotImplementedError

    def _check_size(self, window: int, n_features: int) -> dict[str, torch.Size]:
        """The weight shapes of the network for this input, built on torch's meta device (no
        memory): refused when above :data:`MAX_WEIGHTS`, before any allocation."""
        _require_int("window", window, 1, 100_000)
        _require_int("n_features", n_features, 1, MAX_WIDTH)
        with torch.device("meta"):
            module = self._build_module(window, n_features)
        shapes = {k: v.shape for k, v in module.state_dict().items()}
        n = sum(math.prod(shape) for shape in shapes.values())
        if n > MAX_WEIGHTS:
            raise ValueError(
                f"a {self.name!r} with {self.get_params(deep=False)} on {window}-frame windows "
                f"of {n_features} features has {n:,} weights; at most {MAX_WEIGHTS:,} are "
                "allowed (use fewer layers or neurons)"
            )
        return shapes

    def _numpy_params(self) -> Any:
        """Weights as numpy arrays for the single-sample fast path (cached)."""
        raise NotImplementedError

    def _numpy_forward(self, params: Any, xs: np.ndarray) -> np.ndarray:
        """Forward pass of one scaled window ``(window, features)`` -> ``(4,)`` scaled."""
        raise NotImplementedError

    # ------------------------------------------------------------------ training
    def _set_threads(self) -> None:
        if self.threads is not None and torch.get_num_threads() != self.threads:
            torch.set_num_threads(int(self.threads))

    def fit(
        self,
        X: Any,
        y: Any,
        *,
        X_val: Any = None,
        y_val: Any = None,
        epoch_callback: EpochCallback | None = None,
    ) -> ZooRegressor:
        """Train on windows ``X`` (batch, window, features) and forces ``y`` (batch, 4) [N].

        ``X_val``/``y_val`` give the validation set for early stopping; without them the last
        ``val_fraction`` of ``X`` is used. ``epoch_callback(epoch, train_loss, val_loss)`` is
        called after every epoch (losses: normalised MAE); exceptions it raises (e.g. Optuna's
        ``TrialPruned``) propagate. Returns ``self``.
        """
        self._check_params()
        X = check_X(X, name="X")
        y = _as_numeric(y, "y")
        y_1d = y.ndim == 1  # scikit-learn style: predict gives back what fit was given
        y = check_y(y, X.shape[0], name="y")
        if (X_val is None) != (y_val is None):
            raise ValueError("give both X_val and y_val, or neither")
        if X_val is not None:
            X_val = check_X(X_val, name="X_val", window=X.shape[1], n_features=X.shape[2])
            y_val = check_y(y_val, X_val.shape[0], name="y_val", n_outputs=y.shape[1])
        elif self.val_fraction > 0:
            n_val = max(1, int(round(X.shape[0] * self.val_fraction)))
            if X.shape[0] - n_val < 1:
                raise ValueError(
                    f"{X.shape[0]} sample(s) (windows) are too few to hold out val_fraction="
                    f"{self.val_fraction}; give more data or X_val/y_val"
                )
            X, X_val = X[:-n_val], X[-n_val:]
            y, y_val = y[:-n_val], y[-n_val:]
        self._set_threads()
        _, window, n_features = X.shape
        self._start_fit(int(window), int(n_features), "windows", n_outputs=(y.shape[1], y_1d))
        self.x_scaler_ = MinMaxScaler().fit(X.reshape(-1, n_features))
        self.y_scaler_ = MinMaxScaler().fit(y)
        Xt, yt = self._to_tensors(X, y)
        Xv, yv = (None, None) if X_val is None else self._to_tensors(X_val, y_val)

        def run_epoch(opt: torch.optim.Optimizer, gen: torch.Generator) -> float:
            return self._window_epoch(Xt, yt, opt, gen)

        val = None if Xv is None else (lambda: self._eval_loss(Xv, yv))
        return self._fit_module(run_epoch, val, epoch_callback)

    def _start_fit(
        self, window: int, n_features: int, fit_mode: str, *, n_outputs: tuple[int, bool]
    ) -> None:
        """Learned shapes; ``n_outputs`` is (columns of y, whether y was 1-D)."""
        self.window_, self.n_features_, self.fit_mode_ = window, n_features, fit_mode
        self.n_outputs_, self._y_1d = int(n_outputs[0]), bool(n_outputs[1])
        self._fast = None
        self.reset_stream()

    def _fit_module(
        self,
        run_epoch: Callable[[torch.optim.Optimizer, torch.Generator], float],
        val_loss: Callable[[], float] | None,
        epoch_callback: EpochCallback | None,
    ) -> ZooRegressor:
        """Build the network and train it epoch by epoch under the model's seed."""
        # fork_rng: seed for reproducibility without disturbing the caller's global RNG.
        self._check_size(self.window_, self.n_features_)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(self.seed))
            self.module_ = self._build_module(self.window_, self.n_features_).to(self._device())
            gen = torch.Generator().manual_seed(int(self.seed))
            opt = self._make_optimizer()
            self.history_ = self._train_loop(lambda: run_epoch(opt, gen), val_loss, epoch_callback)
        return self

    def _to_tensors(self, X: np.ndarray, y: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        xs = self.x_scaler_.transform(X).astype(np.float32)
        ys = self.y_scaler_.transform(y).astype(np.float32)
        dev = self._device()
        return torch.from_numpy(xs).to(dev), torch.from_numpy(ys).to(dev)

    def _device(self) -> torch.device:
        """The resolved ``device`` (checked by ``_check_params``)."""
        return resolve_device(self.device)

    def _make_optimizer(self) -> torch.optim.Optimizer:
        cls = getattr(torch.optim, resolve_optimizer(self.optimizer))
        return cls(self.module_.parameters(), lr=float(self.lr))

    def _window_epoch(
        self, Xt: torch.Tensor, yt: torch.Tensor, opt: torch.optim.Optimizer, gen: torch.Generator
    ) -> float:
        """One shuffled pass over the training windows; returns the mean training loss."""
        module, loss_fn = self.module_, nn.L1Loss()
        module.train()
        n = Xt.shape[0]
        bs = min(int(self.batch_size), n)
        # The permutation is drawn on the CPU (the seeded generator lives there), so the batches
        # are the same on every device.
        perm = torch.randperm(n, generator=gen).to(Xt.device)
        total = 0.0
        for start in range(0, n, bs):
            idx = perm[start : start + bs]
            opt.zero_grad(set_to_none=True)
            loss = loss_fn(module(Xt[idx]), yt[idx])
            loss.backward()
            opt.step()
            total += loss.item() * idx.shape[0]
        return total / n

    def _train_loop(
        self,
        run_epoch: Callable[[], float],
        val_loss_fn: Callable[[], float] | None,
        epoch_callback: EpochCallback | None,
    ) -> dict[str, Any]:
        """Epochs with early stopping on the validation loss (or the training loss without a
        validation set); restores the best epoch's weights. Returns the history."""
        from tqdm.auto import tqdm  # lazy: only training needs it

        module = self.module_
        history: dict[str, Any] = {"train_loss": [], "val_loss": []}
        best, best_epoch, best_state, since_best = math.inf, -1, None, 0
        stop_reason = "max_epochs"
        bar = tqdm(
            range(int(self.max_epochs)), desc=self.name, unit="epoch", disable=not self.verbose
        )
        for epoch in bar:
            train_loss = run_epoch()
            val_loss = val_loss_fn() if val_loss_fn is not None else train_loss
            history["train_loss"].append(train_loss)
            history["val_loss"].append(val_loss)
            bar.set_postfix(train=f"{train_loss:.4g}", val=f"{val_loss:.4g}", refresh=False)
            if math.isfinite(val_loss) and val_loss < best:
                best, best_epoch, since_best = val_loss, epoch, 0
                best_state = copy.deepcopy(module.state_dict())
            else:
                since_best += 1
            if not math.isfinite(train_loss):
                stop_reason = "diverged"  # NaN/inf loss: the weights are gone, stop now
                break
            if epoch_callback is not None:
                epoch_callback(epoch, train_loss, val_loss)
            if self.patience is not None and since_best >= int(self.patience):
                stop_reason = "patience"
                break
        bar.close()
        if best_state is not None:
            module.load_state_dict(best_state)  # restore the best epoch's weights
        module.eval()
        self.best_val_loss_ = best
        history.update(best_epoch=best_epoch, n_epochs=len(history["train_loss"]))
        history["stop_reason"] = stop_reason
        return history

    @torch.inference_mode()
    def _eval_loss(self, Xv: torch.Tensor, yv: torch.Tensor) -> float:
        self.module_.eval()
        total = 0.0
        for start in range(0, Xv.shape[0], _INFERENCE_CHUNK):
            pred = self.module_(Xv[start : start + _INFERENCE_CHUNK])
            total += (pred - yv[start : start + _INFERENCE_CHUNK]).abs().sum().item()
        return total / (Xv.shape[0] * self.n_outputs_)

    # ------------------------------------------------------------------ inference
    def _check_fitted(self) -> None:
        if not hasattr(self, "module_"):
            raise _not_fitted_error(
                f"this {type(self).__name__} is not fitted; call fit() or zoo.load()"
            )

    def predict(self, X: Any) -> np.ndarray:
        """Forces ``(batch, 4)`` [N] for windows ``X`` (batch, window, features)."""
        self._check_fitted()
        X = check_X(X, name="X", window=self.window_, n_features=self.n_features_)
        self._set_threads()
        dev = next(self.module_.parameters()).device
        xs = torch.from_numpy(self.x_scaler_.transform(X).astype(np.float32)).to(dev)
        self.module_.eval()
        out = np.empty((X.shape[0], self.n_outputs_), dtype=np.float32)
        with torch.inference_mode():
            for start in range(0, X.shape[0], _INFERENCE_CHUNK):
                chunk = xs[start : start + _INFERENCE_CHUNK]
                out[start : start + _INFERENCE_CHUNK] = self.module_(chunk).cpu().numpy()
        pred = self.y_scaler_.inverse_transform(out)
        return pred[:, 0] if getattr(self, "_y_1d", False) else pred

    def _fast_state(self) -> dict[str, Any]:
        if getattr(self, "_fast", None) is None:
            self._check_fitted()
            self._fast = {
                "x_min": self.x_scaler_.min_.astype(np.float32),
                "x_inv": (1.0 / self.x_scaler_.range_).astype(np.float32),
                "y_min": self.y_scaler_.min_,
                "y_range": self.y_scaler_.range_,
                "params": self._numpy_params(),
            }
        return self._fast

    def predict_one(self, window: Any) -> np.ndarray:
        """Forces ``(4,)`` [N] for ONE window ``(window, features)``: the real-time path.

        A plain-numpy forward pass over cached float32 weights: no autograd, no torch dispatch,
        a few microseconds per layer. Equal to ``predict(window[None])[0]`` up to float32
        rounding. Weights are cached on first use; call :meth:`refresh_fast_path` if you
        change ``module_`` by hand.
        """
        self._check_fitted()
        x = np.asarray(window, dtype=np.float32)
        if x.shape != (self.window_, self.n_features_):
            raise ValueError(
                f"window must have shape ({self.window_}, {self.n_features_}), got {x.shape}"
            )
        if not np.isfinite(x).all():
            raise ValueError("window contains NaN/inf values")
        return self._forward_one(x)

    def _forward_one(self, x: np.ndarray) -> np.ndarray:
        """:meth:`predict_one` on a float32 window already checked (shape, finite)."""
        fast = self._fast_state()
        xs = (x - fast["x_min"]) * fast["x_inv"]
        return self._numpy_forward(fast["params"], xs) * fast["y_range"] + fast["y_min"]

    def refresh_fast_path(self) -> None:
        """Drop the cached numpy weights (after editing ``module_`` in place)."""
        self._fast = None

    def reset_stream(self) -> None:
        """Forget the frames given to :meth:`stream_step`."""
        self._stream_buf: np.ndarray | None = None
        self._stream_count = 0

    def _stream_frame(self, frame: Any) -> np.ndarray:
        f = np.asarray(frame, dtype=np.float32)
        if f.shape != (self.n_features_,):
            raise ValueError(f"frame must have shape ({self.n_features_},), got {f.shape}")
        if not np.isfinite(f).all():
            raise ValueError("frame contains NaN/inf values")
        return f

    def stream_step(self, frame: Any) -> np.ndarray:
        """Feed ONE frame ``(features,)`` and get the forces ``(4,)`` [N] at that frame.

        Window models keep the last ``window_`` frames in a ring buffer and run
        :meth:`predict_one` on it, so the result equals ``predict`` on the window ending at this
        frame. Until ``window_`` frames have arrived since :meth:`reset_stream` the result is
        all-NaN (no full window yet). Recurrent models carry a state instead.
        """
        self._check_fitted()
        f = self._stream_frame(frame)
        buf = getattr(self, "_stream_buf", None)
        if buf is None:
            buf = self._stream_buf = np.zeros((self.window_, self.n_features_), np.float32)
            self._stream_count = 0
        buf[:-1] = buf[1:]
        buf[-1] = f
        self._stream_count += 1
        if self._stream_count < self.window_:
            return np.full(self.n_outputs_, np.nan)
        return self._forward_one(buf)  # the frames were checked as they came

    def evaluate(self, X: Any, y: Any) -> dict[str, Any]:
        """MAE of the predictions: normalised (paper units, with the model's output scaler),
        in newtons overall and per output ``[F_xA, F_yA, F_xB, F_yB]``."""
        pred = self.predict(X)
        y = check_y(y, pred.shape[0], name="y")
        err_n = np.abs(pred - y)
        err_norm = err_n / self.y_scaler_.range_
        return {
            "mae_normalised": float(err_norm.mean()),
            "mae_newton": float(err_n.mean()),
            "mae_newton_per_output": [float(v) for v in err_n.mean(axis=0)],
            "n_samples": int(pred.shape[0]),
        }

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike) -> Path:
        """Write ONE file with architecture, hyperparameters, weights, scalers and versions
        (format: :mod:`zoo.checkpoint`; read back with :func:`zoo.load`). Returns the path."""
        return write_checkpoint(path, self._checkpoint_entries())

    def to_checkpoint(self) -> dict[str, Any]:
        """The complete checkpoint dict (what :meth:`save` writes), for embedding in another
        file; :func:`zoo.models.from_checkpoint` rebuilds the model from it."""
        return build_checkpoint(self._checkpoint_entries(), source=f"this {self.name!r} model")

    def _checkpoint_entries(self) -> dict[str, Any]:
        self._check_fitted()
        return dict(
            {
                "model": self.name,
                "params": self.get_params(deep=False),
                "fit_mode": self.fit_mode_,
                "window": int(self.window_),
                "n_features": int(self.n_features_),
                "state_dict": {
                    k: v.detach().cpu().clone() for k, v in self.module_.state_dict().items()
                },
                "x_scaler": self.x_scaler_.state_dict(),
                "y_scaler": self.y_scaler_.state_dict(),
                "history": getattr(self, "history_", {}),
                "best_val_loss": float(getattr(self, "best_val_loss_", math.nan)),
            },
            # only for scikit-learn-style targets: the reactions' files stay as they were
            **({} if (self.n_outputs_, self._y_1d) == (N_OUTPUTS, False)
               else {"n_outputs": self.n_outputs_, "y_1d": self._y_1d}),
        )  # fmt: skip

    def _load_state(self, payload: dict[str, Any], source: str) -> ZooRegressor:
        """Set the learned state from a checkpoint dict checked by
        :func:`zoo.checkpoint.validate_checkpoint` (``source`` names the file in errors)."""
        self._check_params()
        fit_mode = payload["fit_mode"]  # one of FIT_MODES: validate_checkpoint checked it
        if fit_mode == "sequences" and not isinstance(self, RecurrentRegressor):
            raise ValueError(f"{source}: a {self.name!r} model cannot be sequence-trained")
        outputs = (int(payload.get("n_outputs", N_OUTPUTS)), bool(payload.get("y_1d", False)))
        self._start_fit(int(payload["window"]), int(payload["n_features"]), fit_mode,
                        n_outputs=outputs)  # fmt: skip
        self.x_scaler_ = MinMaxScaler.from_state_dict(payload["x_scaler"])
        self.y_scaler_ = MinMaxScaler.from_state_dict(payload["y_scaler"])
        # Shapes compared before the network is allocated: a file's n_neurons=10^7 is refused
        # here, not after asking for 400 TB.
        shapes = self._check_size(self.window_, self.n_features_)
        stored = payload["state_dict"]
        if not isinstance(stored, dict):
            raise ValueError(f"{source}: its state_dict is not a dict of weights")
        wrong = [
            f"{k} {tuple(getattr(stored.get(k), 'shape', ()))} (expected {tuple(v)})"
            for k, v in shapes.items()
            if getattr(stored.get(k), "shape", None) != v
        ]
        if wrong or set(stored) != set(shapes):
            extra = sorted(set(stored) - set(shapes))
            raise ValueError(
                f"{source}: weights do not fit a {self.name!r} with {payload['params']}: "
                + "; ".join(wrong[:3] + ([f"unexpected {extra[:3]}"] if extra else []))
            )
        self.module_ = self._build_module(self.window_, self.n_features_)
        try:
            self.module_.load_state_dict(payload["state_dict"], strict=True)
        except (RuntimeError, TypeError, AttributeError) as exc:
            raise ValueError(
                f"{source}: weights do not fit a {self.name!r} with {payload['params']}: "
                f"{str(exc).splitlines()[0]}"
            ) from exc
        self.module_.to(self._device()).eval()
        self.history_ = dict(payload.get("history", {}))
        self.best_val_loss_ = float(payload.get("best_val_loss", math.nan))
        self.versions_ = dict(payload.get("versions", {}))
        return self


# ====================================================================== recurrent models
def _pad(arrays: Sequence[np.ndarray], length: int) -> torch.Tensor:
    """Stack ``(n_i, c)`` arrays into ``(len(arrays), length, c)`` float32, zero-padded at
    the end."""
    out = np.zeros((len(arrays), length, arrays[0].shape[1]), np.float32)
    for i, a in enumerate(arrays):
        out[i, : a.shape[0]] = a
    return torch.from_numpy(out)


def _split_tail(
    runs: list[tuple[np.ndarray, np.ndarray]], fraction: float
) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[tuple[np.ndarray, np.ndarray]]]:
    """Hold out the last ``fraction`` of all frames (in the given order) for validation.

    The run the cut falls in is split in two; its tail starts a validation run of its own.
    """
    total = sum(p.shape[0] for p, _ in runs)
    cut = total - max(1, int(round(total * fraction)))
    train: list[tuple[np.ndarray, np.ndarray]] = []
    val: list[tuple[np.ndarray, np.ndarray]] = []
    start = 0
    for p, y in runs:
        end = start + p.shape[0]
        if end <= cut:
            train.append((p, y))
        elif start >= cut:
            val.append((p, y))
        else:
            k = cut - start
            train.append((p[:k], y[:k]))
            val.append((p[k:], y[k:]))
        start = end
    return train, val


class RecurrentRegressor(ZooRegressor):
    """A zoo model with a recurrent state: trainable on windows (:meth:`fit`) or on whole runs
    with truncated backpropagation through time (:meth:`fit_sequences`), and streamed one frame
    at a time with a carried state (:meth:`stream_step`).

    burn_in: for :meth:`fit_sequences` only: the frames a run must have seen before the first
        estimate, which becomes ``window_``. The state starts from zero at every run start;
        the outputs at the first ``burn_in - 1`` frames of a run are left out of the loss and
        are NaN in :meth:`predict_sequences` and :meth:`stream_step`, so the first estimate is
        at frame ``burn_in - 1``, as for a window model with ``window_ = burn_in``.
        (:meth:`fit` takes ``window_`` from ``X`` and ignores it.)
    tbptt_steps: for :meth:`fit_sequences` only: frames per truncated-BPTT chunk. Each run is
        walked in chunks of this length; the state is carried from chunk to chunk (detached,
        so gradients flow back at most ``tbptt_steps`` frames) and the optimizer steps once
        per chunk. A run shorter than a chunk is one (partial) chunk. The default, 30 frames
        (0.5 s at 60 fps), is the history the 30-frame window GRU sees: a longer horizon (60)
        fitted Dataset 2 better but did worse on Dataset 3, whose speed law differs.

    Subclass contract: ``_build_module`` returns a network with ``forward(x)`` ->
    ``(batch, 4)`` (output at the last frame, zero initial state) and
    ``forward_sequence(x, h)`` -> ``(outputs (batch, frames, 4), state)`` (``h=None``: zero
    state); ``_numpy_zero_state``, ``_numpy_advance`` and ``_numpy_readout`` are the same
    network one frame at a time in plain numpy (the real-time path).
    """

    def __init__(self, *, burn_in: int = 30, tbptt_steps: int = 30, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.burn_in = burn_in
        self.tbptt_steps = tbptt_steps

    def _check_params(self) -> None:
        super()._check_params()
        _require_int("burn_in", self.burn_in, 1)
        _require_int("tbptt_steps", self.tbptt_steps, 1)

    # ------------------------------------------------------------------ subclass hooks
    def _numpy_zero_state(self, params: Any) -> Any:
        """The state at a run start."""
        raise NotImplementedError

    def _numpy_advance(self, params: Any, xs: np.ndarray, state: Any) -> Any:
        """The state after one scaled frame ``(features,)``."""
        raise NotImplementedError

    def _numpy_readout(self, params: Any, state: Any) -> np.ndarray:
        """Scaled forces ``(4,)`` from a state."""
        raise NotImplementedError

    def _numpy_forward(self, params: Any, xs: np.ndarray) -> np.ndarray:
        state = self._numpy_zero_state(params)
        for t in range(xs.shape[0]):
            state = self._numpy_advance(params, xs[t], state)
        return self._numpy_readout(params, state)

    # ------------------------------------------------------------------ sequence training
    def fit_sequences(
        self,
        runs: Sequence[tuple[Any, Any]],
        *,
        val_runs: Sequence[tuple[Any, Any]] | None = None,
        epoch_callback: EpochCallback | None = None,
    ) -> RecurrentRegressor:
        """Train on whole runs with truncated backpropagation through time.

        runs: ``(points (n, features) mm, reactions (n, 4) N)`` per run, frames in time order,
            no NaN (split runs at lost markers). Runs are independent: the state starts from
            zero at each run's first frame, exactly as :meth:`stream_step` after
            :meth:`reset_stream` and :meth:`predict_sequences` do at inference.
        val_runs: validation runs for early stopping; without them the last ``val_fraction``
            of all frames (in the given order; the run the cut falls in is split) is held out.
            ``val_fraction=0`` monitors the training loss.
        epoch_callback: as in :meth:`fit`.

        Each epoch visits every training run once: runs are shuffled (under ``seed``), grouped
        ``batch_size`` runs at a time (similar lengths together, shorter ones zero-padded and
        masked) and walked in chunks of ``tbptt_steps`` frames, one optimizer step per chunk.
        Loss: MAE in normalised units over the frames from ``burn_in - 1`` on. Scalers: inputs
        per feature over all training frames, outputs over the trained frames. Runs with fewer
        than ``burn_in`` frames have no trained frame and are skipped. Sets ``window_ =
        burn_in`` and ``fit_mode_ = "sequences"``. Returns ``self``.
        """
        self._check_params()
        runs = check_runs(runs, name="runs")
        n_features = runs[0][0].shape[1]
        if val_runs is not None:
            val = check_runs(val_runs, name="val_runs", n_features=n_features)
        elif self.val_fraction > 0:
            runs, val = _split_tail(runs, float(self.val_fraction))
        else:
            val = None
        w = int(self.burn_in)
        train = [r for r in runs if r[0].shape[0] >= w]
        if not train:
            raise ValueError(
                f"no training run has at least burn_in={w} frames (longest: "
                f"{max(r[0].shape[0] for r in runs)}); give longer runs or a smaller burn_in"
            )
        if val is not None:
            val = [r for r in val if r[0].shape[0] >= w]
            if not val:
                raise ValueError(
                    f"no validation run has at least burn_in={w} frames; give longer runs, "
                    "val_runs, or another val_fraction"
                )
        self._set_threads()
        outputs = int(runs[0][1].shape[1])  # the linkage's reactions (4 for a four-bar)
        if val is not None and val and val[0][1].shape[1] != outputs:
            raise ValueError(
                f"val_runs have {val[0][1].shape[1]} forces per frame, the runs {outputs}"
            )
        self._start_fit(w, int(n_features), "sequences", n_outputs=(outputs, False))
        self.x_scaler_ = MinMaxScaler().fit(np.concatenate([p for p, _ in train]))
        self.y_scaler_ = MinMaxScaler().fit(np.concatenate([y[w - 1 :] for _, y in train]))
        xs = [self.x_scaler_.transform(p).astype(np.float32) for p, _ in train]
        ys = [self.y_scaler_.transform(y).astype(np.float32) for _, y in train]

        def run_epoch(opt: torch.optim.Optimizer, gen: torch.Generator) -> float:
            return self._sequence_epoch(xs, ys, opt, gen)

        val_loss = None
        if val is not None:
            vx = [self.x_scaler_.transform(p).astype(np.float32) for p, _ in val]
            vy = [self.y_scaler_.transform(y) for _, y in val]

            def val_loss() -> float:
                return self._sequence_loss(vx, vy)

        return self._fit_module(run_epoch, val_loss, epoch_callback)

    def _sequence_epoch(
        self,
        xs: list[np.ndarray],
        ys: list[np.ndarray],
        opt: torch.optim.Optimizer,
        gen: torch.Generator,
    ) -> float:
        """One TBPTT pass over the scaled training runs; returns the mean training loss."""
        module = self.module_
        module.train()
        lengths = np.array([x.shape[0] for x in xs])
        perm = torch.randperm(len(xs), generator=gen).numpy()
        # Similar lengths in one group keep the padding small; the shuffle breaks ties.
        order = perm[np.argsort(-lengths[perm], kind="stable")]
        bs = min(int(self.batch_size), len(xs))
        groups = [order[i : i + bs] for i in range(0, len(order), bs)]
        chunk, skip = int(self.tbptt_steps), int(self.window_) - 1
        total, count = 0.0, 0.0
        for g in torch.randperm(len(groups), generator=gen).tolist():
            idx = groups[g]
            n_frames = int(lengths[idx].max())
            dev = next(module.parameters()).device
            x = _pad([xs[i] for i in idx], n_frames).to(dev)
            y = _pad([ys[i] for i in idx], n_frames).to(dev)
            t = torch.arange(n_frames)
            mask = ((t >= skip) & (t < torch.from_numpy(lengths[idx])[:, None])).float().to(dev)
            h = None
            for t0 in range(0, n_frames, chunk):
                m = mask[:, t0 : t0 + chunk]
                k = float(m.sum())
                if k == 0:  # the whole chunk is burn-in (or padding): just advance the state
                    with torch.no_grad():
                        _, h = module.forward_sequence(x[:, t0 : t0 + chunk], h)
                    continue
                out, h = module.forward_sequence(x[:, t0 : t0 + chunk], h)
                err = ((out - y[:, t0 : t0 + chunk]).abs().sum(-1) * m).sum()
                opt.zero_grad(set_to_none=True)
                (err / (k * self.n_outputs_)).backward()
                opt.step()
                h = h.detach()  # truncation: no gradient into earlier chunks
                total += err.item()
                count += k
        return total / (count * self.n_outputs_)

    @torch.inference_mode()
    def _sequence_outputs(self, xs: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Scaled outputs ``(n_i, 4)`` of every frame of the scaled runs, zero state at each
        run start (the batch twin of :meth:`stream_step`)."""
        module = self.module_
        module.eval()
        lengths = np.array([x.shape[0] for x in xs])
        outs: list[np.ndarray] = [np.empty(0)] * len(xs)
        order = np.argsort(-lengths, kind="stable")
        lanes = 64
        step = max(1, _INFERENCE_CHUNK // lanes)  # frames per lane and call: bounded memory
        for i in range(0, len(order), lanes):
            idx = order[i : i + lanes]
            n_frames = int(lengths[idx].max())
            dev = next(module.parameters()).device
            x = _pad([xs[j] for j in idx], n_frames).to(dev)
            out = torch.empty(len(idx), n_frames, self.n_outputs_, device=dev)
            h = None
            for t0 in range(0, n_frames, step):
                out[:, t0 : t0 + step], h = module.forward_sequence(x[:, t0 : t0 + step], h)
            for lane, j in enumerate(idx):
                outs[j] = out[lane, : lengths[j]].cpu().numpy()
        return outs

    def _sequence_loss(self, xs: list[np.ndarray], ys: list[np.ndarray]) -> float:
        """MAE (normalised) over the frames from ``window_ - 1`` on of scaled runs."""
        skip = int(self.window_) - 1
        outs = self._sequence_outputs(xs)
        err = sum(float(np.abs(o[skip:] - y[skip:]).sum()) for o, y in zip(outs, ys))
        count = sum(max(0, y.shape[0] - skip) for y in ys)
        return err / (count * self.n_outputs_)

    def predict_sequences(self, runs: Sequence[Any]) -> list[np.ndarray]:
        """Forces ``(n, 4)`` [N] at every frame of each run of points ``(n, features)`` mm.

        The state starts from zero at each run's first frame and is carried through the run,
        so the result equals :meth:`stream_step` after :meth:`reset_stream` frame by frame (up
        to float32 rounding): NaN for the first ``window_ - 1`` frames, then an estimate per
        frame. Works for models fitted either way.
        """
        self._check_fitted()
        pts = check_runs(runs, name="runs", n_features=self.n_features_, targets=False)
        self._set_threads()
        outs = self._sequence_outputs([self.x_scaler_.transform(p).astype(np.float32) for p in pts])
        forces = [self.y_scaler_.inverse_transform(o) for o in outs]
        for f in forces:
            f[: int(self.window_) - 1] = np.nan
        return forces

    # ------------------------------------------------------------------ streaming
    def reset_stream(self) -> None:
        """Zero the carried state (and the window buffer of stream_window_step)."""
        super().reset_stream()
        self._stream_state: Any = None
        self._stream_frames = 0

    def stream_step(self, frame: Any) -> np.ndarray:
        """Advance the carried state by ONE frame ``(features,)`` [mm]; forces ``(4,)`` [N].

        One recurrent step in plain numpy. After :meth:`reset_stream` the state starts from
        zero, and the result is NaN until ``window_`` frames have arrived (as for window
        models); then:

        * the output at the ``window_``-th frame equals ``predict`` on those frames (the
          training windows also start from a zero state);
        * later outputs summarise the whole history since the reset. That is what a model
          trained with :meth:`fit_sequences` was trained for (and equals
          :meth:`predict_sequences`); a window-trained model never saw histories longer than
          its window: use :meth:`stream_window_step` (``window_`` steps per frame) for its
          exact windowed prediction at every frame.
        """
        fast = self._fast_state()
        f = self._stream_frame(frame)
        params = fast["params"]
        state = getattr(self, "_stream_state", None)
        if state is None:
            state = self._numpy_zero_state(params)
            self._stream_frames = 0
        self._stream_state = state = self._numpy_advance(
            params, (f - fast["x_min"]) * fast["x_inv"], state
        )
        self._stream_frames += 1
        if self._stream_frames < self.window_:
            return np.full(self.n_outputs_, np.nan)
        return self._numpy_readout(params, state) * fast["y_range"] + fast["y_min"]

    def stream_window_step(self, frame: Any) -> np.ndarray:
        """Exact windowed streaming: equals ``predict`` on the window ending at this frame
        (NaN until ``window_`` frames arrived). This is the base class's ring buffer."""
        return ZooRegressor.stream_step(self, frame)
