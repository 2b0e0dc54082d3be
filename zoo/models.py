"""The zoo's models, their registry and checkpoint loading: ``make("mlp", **hparams)``,
``available()``, ``load(path)``.

All models take windows ``(batch, window, features)`` and predict the four ground reactions;
``n_layers`` and ``n_neurons`` mean the same kind of thing everywhere (depth and width), so one
search space (paper Table 2) serves every model. Every constructor argument is keyword-only.

* ``mlp``: the paper's network (sec. 2.4): the window flattened to ``window*features`` inputs,
  ``n_layers`` hidden layers of ``n_neurons`` ReLU units, a linear output layer of 4.
  Defaults are the paper's Table 4 Model 2.
* ``cnn1d``: ``n_layers`` temporal convolutions (``n_neurons`` channels, odd ``kernel_size``,
  zero "same" padding, ReLU) over the window, flattened into a linear output layer.
* ``gru``: ``n_layers`` stacked GRU layers of ``n_neurons`` units and a linear head. Trained on
  windows (:meth:`~zoo.base.ZooRegressor.fit`: the state starts from zero at every window, the
  last frame's output is the estimate) or on whole runs with truncated backpropagation through
  time (:meth:`~zoo.base.RecurrentRegressor.fit_sequences`: one estimate per frame, the state
  carried through the run, as at inference); it streams one frame at a time with a carried
  state (:meth:`~zoo.base.RecurrentRegressor.stream_step`).

Module graph: ``zoo.checkpoint`` (format) <- ``zoo.base`` (machinery) <- ``zoo.models``
(models, registry, :func:`load`); nothing here is imported by the modules below it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from zoo.base import (
    MAX_LAYERS,
    MAX_WIDTH,
    RecurrentRegressor,
    ZooRegressor,
    _require_int,
)
from zoo.checkpoint import read_checkpoint, validate_checkpoint

__all__ = [
    "CNN1DRegressor",
    "from_checkpoint",
    "GRURegressor",
    "MLPRegressor",
    "available",
    "load",
    "make",
    "model_class",
    "register",
    "save",
]

_REGISTRY: dict[str, type[ZooRegressor]] = {}


def register(cls: type[ZooRegressor]) -> type[ZooRegressor]:
    """Class decorator adding a model to the registry under ``cls.name``."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} needs a non-empty `name`")
    _REGISTRY[cls.name] = cls
    return cls


def available() -> list[str]:
    """Names accepted by :func:`make`."""
    return sorted(_REGISTRY)


def model_class(name: str) -> type[ZooRegressor]:
    """The class registered as ``name`` (case-insensitive)."""
    key = name.lower() if isinstance(name, str) else name
    if key not in _REGISTRY:
        raise ValueError(f"unknown model {name!r}; available: {', '.join(available())}")
    return _REGISTRY[key]


def make(name: str, /, **hparams: Any) -> ZooRegressor:
    """A new, unfitted model ``name`` with the given (keyword) hyperparameters.

    Unknown hyperparameter names raise ``ValueError`` listing the allowed ones.
    """
    cls = model_class(name)
    allowed = cls.param_names()
    unknown = sorted(set(hparams) - set(allowed))
    if unknown:
        raise ValueError(
            f"unknown hyperparameter(s) {', '.join(map(repr, unknown))} for model {cls.name!r}; "
            f"allowed: {', '.join(allowed)}"
        )
    return cls(**hparams)


def save(model: ZooRegressor, path: str | os.PathLike) -> Path:
    """Write a fitted ``model`` to ONE file (same as ``model.save(path)``); returns the path."""
    if not isinstance(model, ZooRegressor):
        raise ValueError(f"expected a zoo model, got {type(model).__name__}")
    return model.save(path)


def load(path: str | os.PathLike, *, device: str = "cpu") -> ZooRegressor:
    """The fitted model saved in ``path``, on ``device`` (default the CPU, whatever device it
    was trained on: checkpoints hold CPU tensors).

    Safe: the file is read with ``torch.load(weights_only=True)`` and checked (format, version,
    finite weights and scalers) by :func:`zoo.checkpoint.read_checkpoint`, which also upgrades
    older format versions. Errors are one line naming the file.
    """
    return _from_valid_checkpoint(read_checkpoint(path), repr(str(path)), device)


def from_checkpoint(
    payload: dict[str, Any], *, source: str = "the checkpoint", device: str = "cpu"
) -> ZooRegressor:
    """The fitted model of a checkpoint dict (:meth:`ZooRegressor.to_checkpoint`, or one read
    from a file), checked and upgraded first, on ``device``; ``source`` names it in errors."""
    return _from_valid_checkpoint(validate_checkpoint(payload, source=source), source, device)


def _from_valid_checkpoint(payload: dict[str, Any], source: str, device: str) -> ZooRegressor:
    """The model of a payload that :func:`zoo.checkpoint.validate_checkpoint` already checked.

    The stored ``device`` is where it was trained; the model is rebuilt on ``device`` so that a
    file saved on a GPU loads on a CPU-only machine."""
    params = payload["params"]
    if not isinstance(params, dict):
        raise ValueError(f"{source}: 'params' must be a dict, got {type(params).__name__}")
    params = {**params, "device": device}
    try:
        model = make(payload["model"], **params)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{source}: {exc}") from exc
    return model._load_state(payload, source)


# ---------------------------------------------------------------------------------- MLP
class _MLP(nn.Module):
    def __init__(self, n_in: int, n_layers: int, n_neurons: int, n_out: int) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.Flatten()]
        width = n_in
        for _ in range(n_layers):
            layers += [nn.Linear(width, n_neurons), nn.ReLU()]
            width = n_neurons
        layers.append(nn.Linear(width, n_out))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


@register
class MLPRegressor(ZooRegressor):
    """The paper's MLP over the flattened window (defaults: Table 4 Model 2).

    n_layers: hidden layers ("nl" in the paper). n_neurons: units per hidden layer ("nn").
    Other arguments: see :class:`zoo.base.ZooRegressor`.
    """

    name = "mlp"

    def __init__(
        self,
        *,
        n_layers: int = 10,
        n_neurons: int = 88,
        optimizer: str = "Adam",
        lr: float = 0.00032,
        batch_size: int = 3127,
        max_epochs: int = 1000,
        patience: int | None = 50,
        val_fraction: float = 0.2,
        seed: int = 0,
        threads: int | None = None,
        verbose: int = 0,
        device: str = "cpu",
    ) -> None:
        # every argument spelled out (no **kwargs): scikit-learn reads the signature
        super().__init__(
            optimizer=optimizer,
            lr=lr,
            batch_size=batch_size,
            max_epochs=max_epochs,
            patience=patience,
            val_fraction=val_fraction,
            seed=seed,
            threads=threads,
            verbose=verbose,
            device=device,
        )
        self.n_layers = n_layers
        self.n_neurons = n_neurons

    def _check_params(self) -> None:
        super()._check_params()
        _require_int("n_layers", self.n_layers, 1, MAX_LAYERS)
        _require_int("n_neurons", self.n_neurons, 1, MAX_WIDTH)

    def _build_module(self, window: int, n_features: int) -> nn.Module:
        return _MLP(window * n_features, int(self.n_layers), int(self.n_neurons), self.n_outputs_)

    def _numpy_params(self) -> list[tuple[np.ndarray, np.ndarray]]:
        lins = [m for m in self.module_.net if isinstance(m, nn.Linear)]
        # W transposed and contiguous so that the forward is `h @ W + b` on a row vector.
        return [
            (
                np.ascontiguousarray(m.weight.detach().cpu().numpy().T, dtype=np.float32),
                m.bias.detach().cpu().numpy().astype(np.float32),
            )
            for m in lins
        ]

    def _numpy_forward(self, params: Any, xs: np.ndarray) -> np.ndarray:
        h = xs.reshape(-1)
        last = len(params) - 1
        for i, (w, b) in enumerate(params):
            h = h @ w
            h += b
            if i != last:
                np.maximum(h, 0.0, out=h)
        return h


# ---------------------------------------------------------------------------------- CNN
class _CNN1D(nn.Module):
    def __init__(
        self,
        window: int,
        n_features: int,
        n_layers: int,
        channels: int,
        kernel_size: int,
        n_out: int,
    ) -> None:
        super().__init__()
        convs: list[nn.Module] = []
        c_in = n_features
        for _ in range(n_layers):
            convs += [nn.Conv1d(c_in, channels, kernel_size, padding=kernel_size // 2), nn.ReLU()]
            c_in = channels
        self.convs = nn.Sequential(*convs)
        self.head = nn.Linear(channels * window, n_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.convs(x.transpose(1, 2))  # (batch, features, window): time on the last axis
        return self.head(h.flatten(1))


@register
class CNN1DRegressor(ZooRegressor):
    """Temporal convolutions over the window.

    n_layers: convolution layers. n_neurons: channels per layer. kernel_size: odd, in frames.
    """

    name = "cnn1d"

    def __init__(
        self,
        *,
        n_layers: int = 2,
        n_neurons: int = 32,
        kernel_size: int = 3,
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
        super().__init__(
            optimizer=optimizer,
            lr=lr,
            batch_size=batch_size,
            max_epochs=max_epochs,
            patience=patience,
            val_fraction=val_fraction,
            seed=seed,
            threads=threads,
            verbose=verbose,
            device=device,
        )
        self.n_layers = n_layers
        self.n_neurons = n_neurons
        self.kernel_size = kernel_size

    def _check_params(self) -> None:
        super()._check_params()
        _require_int("n_layers", self.n_layers, 1, MAX_LAYERS)
        _require_int("n_neurons", self.n_neurons, 1, MAX_WIDTH)
        k = _require_int("kernel_size", self.kernel_size, 1, 1001)
        if k % 2 == 0:
            raise ValueError(f"kernel_size={k} must be odd (same-length padding)")

    def _build_module(self, window: int, n_features: int) -> nn.Module:
        return _CNN1D(
            window,
            n_features,
            int(self.n_layers),
            int(self.n_neurons),
            int(self.kernel_size),
            self.n_outputs_,
        )

    def _numpy_params(self) -> dict[str, Any]:
        convs = [m for m in self.module_.convs if isinstance(m, nn.Conv1d)]
        return {
            # per layer: the kernel split by tap, each (c_out, c_in), and the bias (c_out, 1)
            "convs": [
                (
                    [
                        np.ascontiguousarray(c.weight.detach().cpu().numpy()[:, :, k])
                        for k in range(c.kernel_size[0])
                    ],
                    c.bias.detach().cpu().numpy()[:, None].copy(),
                )
                for c in convs
            ],
            "pad": int(self.kernel_size) // 2,
            "head_w": np.ascontiguousarray(self.module_.head.weight.detach().cpu().numpy().T),
            "head_b": self.module_.head.bias.detach().cpu().numpy().copy(),
        }

    def _numpy_forward(self, params: Any, xs: np.ndarray) -> np.ndarray:
        pad, window = params["pad"], xs.shape[0]
        h = xs.T  # (channels, window)
        for taps, b in params["convs"]:
            hp = np.pad(h, ((0, 0), (pad, pad))) if pad else h
            out = b + taps[0] @ hp[:, 0:window]
            for k in range(1, len(taps)):
                out += taps[k] @ hp[:, k : k + window]
            h = np.maximum(out, 0.0, out=out)
        return h.reshape(-1) @ params["head_w"] + params["head_b"]


# ---------------------------------------------------------------------------------- GRU
class _GRU(nn.Module):
    def __init__(self, n_features: int, n_layers: int, hidden: int, n_out: int) -> None:
        super().__init__()
        self.gru = nn.GRU(n_features, hidden, num_layers=n_layers, batch_first=True)
        self.head = nn.Linear(hidden, n_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.gru(x)  # zero initial state at the start of every window
        return self.head(out[:, -1])

    def forward_sequence(
        self, x: torch.Tensor, h: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Outputs at every frame ``(batch, frames, 4)`` and the final state, from ``h``
        (``None``: zero)."""
        out, h = self.gru(x, h)
        return self.head(out), h


def _sigmoid(a: np.ndarray) -> np.ndarray:
    # tanh form: no overflow warnings for large |a|, same values as 1/(1+exp(-a)).
    return 0.5 * (np.tanh(0.5 * a) + 1.0)


@register
class GRURegressor(RecurrentRegressor):
    """Recurrent model trainable on windows or whole runs, streaming frame by frame.

    n_layers: stacked GRU layers. n_neurons: hidden units per layer. burn_in, tbptt_steps:
    sequence training (:meth:`fit_sequences`), see :class:`zoo.base.RecurrentRegressor`.

    Two ways to train, one inference path:

    * ``fit(X, y)`` on windows: every window starts from a zero state, the estimate is the
      output at its last frame. Each frame is read once per overlapping window.
    * ``fit_sequences(runs)`` on whole runs (truncated BPTT): the state is carried through each
      run and every frame from ``burn_in - 1`` on is an estimate; each frame is read once per
      epoch, and training matches streaming inference exactly.

    :meth:`stream_step` advances a carried hidden state by ONE frame (one GRU step per layer,
    plain numpy): NaN until ``window_`` frames since :meth:`reset_stream`, then the estimate.
    """

    name = "gru"

    def __init__(
        self,
        *,
        n_layers: int = 1,
        n_neurons: int = 32,
        burn_in: int = 30,
        tbptt_steps: int = 30,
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
        super().__init__(
            burn_in=burn_in,
            tbptt_steps=tbptt_steps,
            optimizer=optimizer,
            lr=lr,
            batch_size=batch_size,
            max_epochs=max_epochs,
            patience=patience,
            val_fraction=val_fraction,
            seed=seed,
            threads=threads,
            verbose=verbose,
            device=device,
        )
        self.n_layers = n_layers
        self.n_neurons = n_neurons

    def _check_params(self) -> None:
        super()._check_params()
        _require_int("n_layers", self.n_layers, 1, MAX_LAYERS)
        _require_int("n_neurons", self.n_neurons, 1, MAX_WIDTH)

    def _build_module(self, window: int, n_features: int) -> nn.Module:
        return _GRU(n_features, int(self.n_layers), int(self.n_neurons), self.n_outputs_)

    def _numpy_params(self) -> dict[str, Any]:
        g = self.module_.gru
        layers = []
        for k in range(g.num_layers):
            w_ih = getattr(g, f"weight_ih_l{k}").detach().cpu().numpy()
            w_hh = getattr(g, f"weight_hh_l{k}").detach().cpu().numpy()
            b_ih = getattr(g, f"bias_ih_l{k}").detach().cpu().numpy()
            b_hh = getattr(g, f"bias_hh_l{k}").detach().cpu().numpy()
            layers.append(
                (
                    np.ascontiguousarray(w_ih.T),
                    np.ascontiguousarray(w_hh.T),
                    b_ih.copy(),
                    b_hh.copy(),
                )
            )
        return {
            "layers": layers,
            "hidden": g.hidden_size,
            "head_w": np.ascontiguousarray(self.module_.head.weight.detach().cpu().numpy().T),
            "head_b": self.module_.head.bias.detach().cpu().numpy().copy(),
        }

    @staticmethod
    def _cell(layer: tuple, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        """One torch-GRU step (gate order r, z, n as in torch.nn.GRU)."""
        w_ih, w_hh, b_ih, b_hh = layer
        n_h = h.shape[0]
        gi = x @ w_ih + b_ih
        gh = h @ w_hh + b_hh
        r = _sigmoid(gi[:n_h] + gh[:n_h])
        z = _sigmoid(gi[n_h : 2 * n_h] + gh[n_h : 2 * n_h])
        n = np.tanh(gi[2 * n_h :] + r * gh[2 * n_h :])
        return n + z * (h - n)  # == (1 - z) * n + z * h

    def _numpy_zero_state(self, params: Any) -> list[np.ndarray]:
        return [np.zeros(params["hidden"], np.float32) for _ in params["layers"]]

    def _numpy_advance(self, params: Any, xs: np.ndarray, state: Any) -> list[np.ndarray]:
        inp, new = xs, []
        for layer, h in zip(params["layers"], state):
            inp = self._cell(layer, inp, h)
            new.append(inp)
        return new

    def _numpy_readout(self, params: Any, state: Any) -> np.ndarray:
        return state[-1] @ params["head_w"] + params["head_b"]
