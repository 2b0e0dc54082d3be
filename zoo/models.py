"""The zoo's models and their registry: ``make("mlp", **hparams)``, ``available()``.

All models take windows ``(batch, window, features)`` and predict the four ground reactions;
``n_layers`` and ``n_neurons`` mean the same kind of thing everywhere (depth and width), so one
search space (paper Table 2) serves every model.

* ``mlp``: the paper's network (sec. 2.4): the window flattened to ``window*features`` inputs,
  ``n_layers`` hidden layers of ``n_neurons`` ReLU units, a linear output layer of 4.
  Defaults are the paper's Table 4 Model 2.
* ``cnn1d``: ``n_layers`` temporal convolutions (``n_neurons`` channels, odd ``kernel_size``,
  zero "same" padding, ReLU) over the window, flattened into a linear output layer.
* ``gru``: ``n_layers`` stacked GRU layers of ``n_neurons`` units run over the window from a
  zero state; a linear layer maps the last step's hidden state to the forces. It can stream
  one frame at a time with a carried state (:meth:`GRURegressor.stream_step`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from zoo.base import N_OUTPUTS, ZooRegressor, _require_int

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


def make(name: str, **hparams: Any) -> ZooRegressor:
    """A new, unfitted model ``name`` with the given hyperparameters.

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


# ---------------------------------------------------------------------------------- MLP
class _MLP(nn.Module):
    def __init__(self, n_in: int, n_layers: int, n_neurons: int) -> None:
        super().__init__()
        layers: list[nn.Module] = [nn.Flatten()]
        width = n_in
        for _ in range(n_layers):
            layers += [nn.Linear(width, n_neurons), nn.ReLU()]
            width = n_neurons
        layers.append(nn.Linear(width, N_OUTPUTS))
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
        n_layers: int = 10,
        n_neurons: int = 88,
        *,
        optimizer: str = "Adam",
        lr: float = 0.00032,
        batch_size: int = 3127,
        **kwargs: Any,
    ) -> None:
        super().__init__(optimizer=optimizer, lr=lr, batch_size=batch_size, **kwargs)
        self.n_layers = n_layers
        self.n_neurons = n_neurons

    def _check_params(self) -> None:
        super()._check_params()
        _require_int("n_layers", self.n_layers, 1)
        _require_int("n_neurons", self.n_neurons, 1)

    def _build_module(self, window: int, n_features: int) -> nn.Module:
        return _MLP(window * n_features, int(self.n_layers), int(self.n_neurons))

    def _numpy_params(self) -> list[tuple[np.ndarray, np.ndarray]]:
        lins = [m for m in self.module_.net if isinstance(m, nn.Linear)]
        # W transposed and contiguous so that the forward is `h @ W + b` on a row vector.
        return [
            (
                np.ascontiguousarray(m.weight.detach().numpy().T, dtype=np.float32),
                m.bias.detach().numpy().astype(np.float32),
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
        self, window: int, n_features: int, n_layers: int, channels: int, kernel_size: int
    ) -> None:
        super().__init__()
        convs: list[nn.Module] = []
        c_in = n_features
        for _ in range(n_layers):
            convs += [nn.Conv1d(c_in, channels, kernel_size, padding=kernel_size // 2), nn.ReLU()]
            c_in = channels
        self.convs = nn.Sequential(*convs)
        self.head = nn.Linear(channels * window, N_OUTPUTS)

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
        self, n_layers: int = 2, n_neurons: int = 32, kernel_size: int = 3, **kwargs: Any
    ) -> None:
        super().__init__(**kwargs)
        self.n_layers = n_layers
        self.n_neurons = n_neurons
        self.kernel_size = kernel_size

    def _check_params(self) -> None:
        super()._check_params()
        _require_int("n_layers", self.n_layers, 1)
        _require_int("n_neurons", self.n_neurons, 1)
        k = _require_int("kernel_size", self.kernel_size, 1)
        if k % 2 == 0:
            raise ValueError(f"kernel_size={k} must be odd (same-length padding)")

    def _build_module(self, window: int, n_features: int) -> nn.Module:
        return _CNN1D(
            window, n_features, int(self.n_layers), int(self.n_neurons), int(self.kernel_size)
        )

    def _numpy_params(self) -> dict[str, Any]:
        convs = [m for m in self.module_.convs if isinstance(m, nn.Conv1d)]
        return {
            # per layer: the kernel split by tap, each (c_out, c_in), and the bias (c_out, 1)
            "convs": [
                (
                    [
                        np.ascontiguousarray(c.weight.detach().numpy()[:, :, k])
                        for k in range(c.kernel_size[0])
                    ],
                    c.bias.detach().numpy()[:, None].copy(),
                )
                for c in convs
            ],
            "pad": int(self.kernel_size) // 2,
            "head_w": np.ascontiguousarray(self.module_.head.weight.detach().numpy().T),
            "head_b": self.module_.head.bias.detach().numpy().copy(),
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
    def __init__(self, n_features: int, n_layers: int, hidden: int) -> None:
        super().__init__()
        self.gru = nn.GRU(n_features, hidden, num_layers=n_layers, batch_first=True)
        self.head = nn.Linear(hidden, N_OUTPUTS)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.gru(x)  # zero initial state at the start of every window
        return self.head(out[:, -1])


def _sigmoid(a: np.ndarray) -> np.ndarray:
    # tanh form: no overflow warnings for large |a|, same values as 1/(1+exp(-a)).
    return 0.5 * (np.tanh(0.5 * a) + 1.0)


@register
class GRURegressor(ZooRegressor):
    """Recurrent model over the window that can also stream frame by frame.

    n_layers: stacked GRU layers. n_neurons: hidden units per layer.

    Streaming semantics: :meth:`stream_step` advances a carried hidden state by ONE frame (one
    GRU step per layer, plain numpy) and returns the head's output. After
    :meth:`reset_stream`, the prediction after feeding frames ``f_0 .. f_{w-1}`` equals
    ``predict`` on the window ``[f_0 .. f_{w-1}]`` (the training windows also start from a zero
    state). If you keep streaming past the training window length the state summarises the
    whole history since the last reset, which the model never saw in training; for the exact
    windowed prediction at every frame use :meth:`stream_window_step` (costs ``window_`` GRU
    steps per frame) or call :meth:`reset_stream` every ``window_`` frames.
    """

    name = "gru"

    def __init__(self, n_layers: int = 1, n_neurons: int = 32, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.n_layers = n_layers
        self.n_neurons = n_neurons

    def _check_params(self) -> None:
        super()._check_params()
        _require_int("n_layers", self.n_layers, 1)
        _require_int("n_neurons", self.n_neurons, 1)

    def _build_module(self, window: int, n_features: int) -> nn.Module:
        return _GRU(n_features, int(self.n_layers), int(self.n_neurons))

    def _numpy_params(self) -> dict[str, Any]:
        g = self.module_.gru
        layers = []
        for k in range(g.num_layers):
            w_ih = getattr(g, f"weight_ih_l{k}").detach().numpy()
            w_hh = getattr(g, f"weight_hh_l{k}").detach().numpy()
            b_ih = getattr(g, f"bias_ih_l{k}").detach().numpy()
            b_hh = getattr(g, f"bias_hh_l{k}").detach().numpy()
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
            "head_w": np.ascontiguousarray(self.module_.head.weight.detach().numpy().T),
            "head_b": self.module_.head.bias.detach().numpy().copy(),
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

    def _numpy_forward(self, params: Any, xs: np.ndarray) -> np.ndarray:
        hs = [np.zeros(params["hidden"], np.float32) for _ in params["layers"]]
        for t in range(xs.shape[0]):
            inp = xs[t]
            for k, layer in enumerate(params["layers"]):
                hs[k] = inp = self._cell(layer, inp, hs[k])
        return hs[-1] @ params["head_w"] + params["head_b"]

    def reset_stream(self) -> None:
        """Zero the carried hidden state (and the window buffer of stream_window_step)."""
        super().reset_stream()
        self._stream_h: list[np.ndarray] | None = None

    def stream_step(self, frame: Any) -> np.ndarray:
        """Advance the carried state by ONE frame ``(features,)`` [mm]; forces ``(4,)`` [N].

        See the class docstring for the exact semantics versus :meth:`predict`.
        """
        fast = self._fast_state()
        f = np.asarray(frame, dtype=np.float32)
        if f.shape != (self.n_features_,):
            raise ValueError(f"frame must have shape ({self.n_features_},), got {f.shape}")
        if not np.isfinite(f).all():
            raise ValueError("frame contains NaN/inf values")
        params = fast["params"]
        hs = getattr(self, "_stream_h", None)
        if hs is None:
            hs = self._stream_h = [np.zeros(params["hidden"], np.float32) for _ in params["layers"]]
        inp = (f - fast["x_min"]) * fast["x_inv"]
        for k, layer in enumerate(params["layers"]):
            hs[k] = inp = self._cell(layer, inp, hs[k])
        out = hs[-1] @ params["head_w"] + params["head_b"]
        return out * fast["y_range"] + fast["y_min"]

    def stream_window_step(self, frame: Any) -> np.ndarray:
        """Exact windowed streaming: equals ``predict`` on the window ending at this frame
        (NaN until ``window_`` frames arrived). This is the base class's ring buffer."""
        return ZooRegressor.stream_step(self, frame)
