"""Common machinery of every zoo model: input checks, min-max scalers, the training loop.

Conventions (skorch / scikit-learn style):

* constructor arguments are stored unchanged as attributes and returned by :meth:`get_params`;
  they are only validated when :meth:`ZooRegressor.fit` runs;
* everything learned ends in ``_``: ``module_`` (the torch network), ``x_scaler_``,
  ``y_scaler_``, ``history_``, ``window_``, ``n_features_``, ``best_val_loss_``.

Shapes: ``X`` is ``(batch, window, features)`` (for this project features are the tracked
``[x1, y1, x2, y2]`` in mm), ``y`` is ``(batch, 4)``: ``[F_xA, F_yA, F_xB, F_yB]`` in N.

Normalisation (paper Eq. 1): inputs and outputs are min-max scaled to [0, 1] with statistics of
the *training* data. Inputs are scaled **per feature** (x1, y1, x2, y2) with the minimum and
maximum taken over all frames of all training windows, not per flattened column as in the
paper. Each flattened column of a window is the same signal shifted by one frame, so both give
practically the same statistics, and per-feature scaling is what a frame-by-frame streaming
model (GRU) needs. Outputs are scaled per column. A constant column gets a range of 1.

Losses and ``history_`` are MAE in normalised units (the paper's Table 4 figures 0.004-0.006);
:meth:`ZooRegressor.evaluate` also gives MAE in newtons.
"""

from __future__ import annotations

import copy
import inspect
import math
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

#: Optimizers of the paper (Table 2), lower-case name -> torch class name.
OPTIMIZERS: dict[str, str] = {
    "sgd": "SGD",
    "adam": "Adam",
    "rmsprop": "RMSprop",
    "adadelta": "Adadelta",
    "adagrad": "Adagrad",
}
OPTIMIZER_NAMES: tuple[str, ...] = tuple(OPTIMIZERS.values())

#: Number of outputs: [F_xA, F_yA, F_xB, F_yB].
N_OUTPUTS = 4

#: Signature of the per-epoch hook: (epoch, train_loss, val_loss) in normalised MAE.
EpochCallback = Callable[[int, float, float], None]


def resolve_optimizer(name: str) -> str:
    """Canonical torch name of an optimizer given case-insensitively ("adam" -> "Adam")."""
    if not isinstance(name, str) or name.lower() not in OPTIMIZERS:
        raise ValueError(
            f"unknown optimizer {name!r}; allowed (case-insensitive): {', '.join(OPTIMIZER_NAMES)}"
        )
    return OPTIMIZERS[name.lower()]


def check_X(
    X: Any, name: str = "X", window: int | None = None, n_features: int | None = None
) -> np.ndarray:
    """Validate windows ``(batch, window, features)`` and return them as float32."""
    try:
        arr = np.asarray(X)
    except Exception as exc:  # ragged lists and the like
        raise ValueError(f"{name} cannot be read as an array: {exc}") from exc
    if arr.dtype.kind not in "fiub":
        raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
    if arr.ndim != 3:
        hint = " (one window? use X[None])" if arr.ndim == 2 else ""
        raise ValueError(
            f"{name} must have shape (batch, window, features), got shape {arr.shape}{hint}"
        )
    if arr.shape[0] == 0 or arr.shape[1] == 0 or arr.shape[2] == 0:
        raise ValueError(f"{name} must not be empty, got shape {arr.shape}")
    if window is not None and arr.shape[1] != window:
        raise ValueError(f"{name} has window {arr.shape[1]}, the model was fitted with {window}")
    if n_features is not None and arr.shape[2] != n_features:
        raise ValueError(
            f"{name} has {arr.shape[2]} features, the model was fitted with {n_features}"
        )
    arr = arr.astype(np.float32, copy=False)
    _check_finite(arr, name)
    return arr


def check_y(y: Any, n: int, name: str = "y") -> np.ndarray:
    """Validate targets ``(n, 4)`` and return them as float64 (newtons)."""
    arr = np.asarray(y)
    if arr.dtype.kind not in "fiub":
        raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != N_OUTPUTS:
        raise ValueError(
            f"{name} must have shape (batch, {N_OUTPUTS}) = [F_xA, F_yA, F_xB, F_yB], "
            f"got shape {arr.shape}"
        )
    if arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} rows but X has {n} windows")
    arr = arr.astype(np.float64, copy=False)
    _check_finite(arr, name)
    return arr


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
    """Per-column min-max scaling to [0, 1] (paper Eq. 1), columns on the last axis."""

    def __init__(self, min_: np.ndarray | None = None, range_: np.ndarray | None = None) -> None:
        self.min_ = None if min_ is None else np.asarray(min_, dtype=np.float64)
        self.range_ = None if range_ is None else np.asarray(range_, dtype=np.float64)

    def fit(self, a: np.ndarray) -> MinMaxScaler:
        a = np.asarray(a, dtype=np.float64).reshape(-1, np.shape(a)[-1])
        lo, hi = a.min(axis=0), a.max(axis=0)
        rng = hi - lo
        # A constant column would divide by zero; a range of 1 maps it to 0 instead.
        rng[~(rng > 0)] = 1.0
        self.min_, self.range_ = lo, rng
        return self

    def _fitted(self) -> None:
        if self.min_ is None or self.range_ is None:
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
        return cls(lo, rng)

    def __repr__(self) -> str:
        return f"MinMaxScaler(min_={self.min_}, range_={self.range_})"


def _require_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name}={value!r} must be an integer >= {low}")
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

    Training parameters (shared by all models):

    optimizer: one of SGD, Adam, RMSprop, Adadelta, Adagrad (case-insensitive).
    lr: learning rate. batch_size: samples per step (clamped to the training-set size).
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
    verbose: 0 silent (the library default), 1 a tqdm progress bar over epochs.
    """

    #: Registry name, set by subclasses.
    name: ClassVar[str] = ""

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

    # ------------------------------------------------------------------ parameters
    @classmethod
    def param_names(cls) -> list[str]:
        """Constructor argument names: the model's own first, then the training ones."""
        names: list[str] = []
        for klass in (cls, ZooRegressor):
            for p in inspect.signature(klass.__init__).parameters.values():
                if p.name == "self" or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
                    continue
                if p.name not in names:
                    names.append(p.name)
        return names

    def get_params(self) -> dict[str, Any]:
        """Constructor arguments as given (scikit-learn style)."""
        return {k: getattr(self, k) for k in self.param_names()}

    def set_params(self, **params: Any) -> ZooRegressor:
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

    def _check_params(self) -> None:
        """Validate hyperparameters (called by fit); subclasses extend it."""
        resolve_optimizer(self.optimizer)
        _require_positive_float("lr", self.lr)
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

    # ------------------------------------------------------------------ subclass hooks
    def _build_module(self, window: int, n_features: int) -> nn.Module:
        """The torch network mapping scaled ``(batch, window, features)`` to ``(batch, 4)``."""
        raise NotImplementedError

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
        X_val: Any = None,
        y_val: Any = None,
        *,
        epoch_callback: EpochCallback | None = None,
    ) -> ZooRegressor:
        """Train on windows ``X`` (batch, window, features) and forces ``y`` (batch, 4) [N].

        ``X_val``/``y_val`` give the validation set for early stopping; without them the last
        ``val_fraction`` of ``X`` is used. ``epoch_callback(epoch, train_loss, val_loss)`` is
        called after every epoch (losses: normalised MAE); exceptions it raises (e.g. Optuna's
        ``TrialPruned``) propagate. Returns ``self``.
        """
        self._check_params()
        X = check_X(X, "X")
        y = check_y(y, X.shape[0], "y")
        if (X_val is None) != (y_val is None):
            raise ValueError("give both X_val and y_val, or neither")
        if X_val is not None:
            X_val = check_X(X_val, "X_val", window=X.shape[1], n_features=X.shape[2])
            y_val = check_y(y_val, X_val.shape[0], "y_val")
        elif self.val_fraction > 0:
            n_val = max(1, int(round(X.shape[0] * self.val_fraction)))
            if X.shape[0] - n_val < 1:
                raise ValueError(
                    f"{X.shape[0]} window(s) are too few to hold out val_fraction="
                    f"{self.val_fraction}; give more data or X_val/y_val"
                )
            X, X_val = X[:-n_val], X[-n_val:]
            y, y_val = y[:-n_val], y[-n_val:]
        self._set_threads()
        _, window, n_features = X.shape
        self.window_, self.n_features_ = int(window), int(n_features)
        self.x_scaler_ = MinMaxScaler().fit(X.reshape(-1, n_features))
        self.y_scaler_ = MinMaxScaler().fit(y)
        self._fast = None
        Xt, yt = self._to_tensors(X, y)
        Xv, yv = (None, None) if X_val is None else self._to_tensors(X_val, y_val)

        # fork_rng: seed for reproducibility without disturbing the caller's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(self.seed))
            self.module_ = self._build_module(self.window_, self.n_features_)
            gen = torch.Generator().manual_seed(int(self.seed))
            self.history_ = self._train_loop(Xt, yt, Xv, yv, gen, epoch_callback)
        return self

    def _to_tensors(self, X: np.ndarray, y: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        xs = self.x_scaler_.transform(X).astype(np.float32)
        ys = self.y_scaler_.transform(y).astype(np.float32)
        return torch.from_numpy(xs), torch.from_numpy(ys)

    def _make_optimizer(self) -> torch.optim.Optimizer:
        cls = getattr(torch.optim, resolve_optimizer(self.optimizer))
        return cls(self.module_.parameters(), lr=float(self.lr))

    def _train_loop(
        self,
        Xt: torch.Tensor,
        yt: torch.Tensor,
        Xv: torch.Tensor | None,
        yv: torch.Tensor | None,
        gen: torch.Generator,
        epoch_callback: EpochCallback | None,
    ) -> dict[str, Any]:
        from tqdm.auto import tqdm  # lazy: only training needs it

        module, opt, loss_fn = self.module_, self._make_optimizer(), nn.L1Loss()
        n = Xt.shape[0]
        bs = min(int(self.batch_size), n)
        history: dict[str, Any] = {"train_loss": [], "val_loss": []}
        best, best_epoch, best_state, since_best = math.inf, -1, None, 0
        stop_reason = "max_epochs"
        bar = tqdm(
            range(int(self.max_epochs)), desc=self.name, unit="epoch", disable=not self.verbose
        )
        for epoch in bar:
            module.train()
            perm = torch.randperm(n, generator=gen)
            total = 0.0
            for start in range(0, n, bs):
                idx = perm[start : start + bs]
                opt.zero_grad(set_to_none=True)
                loss = loss_fn(module(Xt[idx]), yt[idx])
                loss.backward()
                opt.step()
                total += loss.item() * idx.shape[0]
            train_loss = total / n
            val_loss = self._eval_loss(Xv, yv) if Xv is not None else train_loss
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
        for start in range(0, Xv.shape[0], 65536):
            pred = self.module_(Xv[start : start + 65536])
            total += (pred - yv[start : start + 65536]).abs().sum().item()
        return total / (Xv.shape[0] * N_OUTPUTS)

    # ------------------------------------------------------------------ inference
    def _check_fitted(self) -> None:
        if not hasattr(self, "module_"):
            raise ValueError(f"this {type(self).__name__} is not fitted; call fit() or zoo.load()")

    def predict(self, X: Any) -> np.ndarray:
        """Forces ``(batch, 4)`` [N] for windows ``X`` (batch, window, features)."""
        self._check_fitted()
        X = check_X(X, "X", window=self.window_, n_features=self.n_features_)
        self._set_threads()
        xs = torch.from_numpy(self.x_scaler_.transform(X).astype(np.float32))
        self.module_.eval()
        out = np.empty((X.shape[0], N_OUTPUTS), dtype=np.float32)
        with torch.inference_mode():
            for start in range(0, X.shape[0], 65536):
                out[start : start + 65536] = self.module_(xs[start : start + 65536]).numpy()
        return self.y_scaler_.inverse_transform(out)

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
        fast = self._fast_state()
        x = np.asarray(window, dtype=np.float32)
        if x.shape != (self.window_, self.n_features_):
            raise ValueError(
                f"window must have shape ({self.window_}, {self.n_features_}), got {x.shape}"
            )
        if not np.isfinite(x).all():
            raise ValueError("window contains NaN/inf values")
        xs = (x - fast["x_min"]) * fast["x_inv"]
        return self._numpy_forward(fast["params"], xs) * fast["y_range"] + fast["y_min"]

    def refresh_fast_path(self) -> None:
        """Drop the cached numpy weights (after editing ``module_`` in place)."""
        self._fast = None

    def reset_stream(self) -> None:
        """Forget the frames given to :meth:`stream_step`."""
        self._stream_buf = None
        self._stream_count = 0

    def stream_step(self, frame: Any) -> np.ndarray:
        """Feed ONE frame ``(features,)`` and get the forces ``(4,)`` [N] at that frame.

        Window models keep the last ``window_`` frames in a ring buffer and run
        :meth:`predict_one` on it, so the result equals ``predict`` on the window ending at this
        frame. Until ``window_`` frames have arrived since :meth:`reset_stream` the result is
        all-NaN (no full window yet). The GRU overrides this with a carried recurrent state.
        """
        self._check_fitted()
        f = np.asarray(frame, dtype=np.float32)
        if f.shape != (self.n_features_,):
            raise ValueError(f"frame must have shape ({self.n_features_},), got {f.shape}")
        buf = getattr(self, "_stream_buf", None)
        if buf is None:
            buf = self._stream_buf = np.zeros((self.window_, self.n_features_), np.float32)
            self._stream_count = 0
        buf[:-1] = buf[1:]
        buf[-1] = f
        self._stream_count += 1
        if self._stream_count < self.window_:
            return np.full(N_OUTPUTS, np.nan)
        return self.predict_one(buf)

    def evaluate(self, X: Any, y: Any) -> dict[str, Any]:
        """MAE of the predictions: normalised (paper units, with the model's output scaler),
        in newtons overall and per output ``[F_xA, F_yA, F_xB, F_yB]``."""
        pred = self.predict(X)
        y = check_y(y, pred.shape[0], "y")
        err_n = np.abs(pred - y)
        err_norm = err_n / self.y_scaler_.range_
        return {
            "mae_normalised": float(err_norm.mean()),
            "mae_newton": float(err_n.mean()),
            "mae_newton_per_output": [float(v) for v in err_n.mean(axis=0)],
            "n_samples": int(pred.shape[0]),
        }

    # ------------------------------------------------------------------ persistence
    def save(self, path: Any) -> None:
        """Write ONE file with architecture, hyperparameters, weights, scalers and versions."""
        from zoo.checkpoint import save

        save(self, path)
