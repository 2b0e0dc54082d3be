"""Learned estimators: a zoo regressor inside a sensor pipeline (:class:`ZooEstimator`).

The regressor maps a window of the last ``window`` frames of (preprocessed) points to the
forces at the window's last frame. Around it this adapter does what a sensor needs:

* **windows and lost markers**: the estimate at frame k comes from the window ending at k; a
  window holding a lost marker (NaN) gives no estimate (NaN), and the first ``window - 1``
  frames of a run have none;
* **one numeric path**: batch (:meth:`ZooEstimator.predict_run`) and streaming
  (:meth:`ZooEstimator.update`) both run the regressor's single-window numpy path
  (``predict_one``) on the same float32 window, so they agree exactly;
* ``mode="carry"``: a recurrent regressor instead carries its hidden state from frame to
  frame (``stream_step``), restarting from zero after a lost marker;
* **training** (:meth:`ZooEstimator.fit_runs`): windows cut from the pipeline's training runs,
  so the preprocessing at training time is the one at inference time.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.pipeline import N_FORCES, Estimator, _as_points, _as_row, _nan_forces

__all__ = ["MODES", "ZooEstimator"]

#: How a regressor runs frame by frame.
MODES = ("window", "carry")


def window_ends(n: int, window: int) -> np.ndarray:
    """Frame index of the last frame of every full window of one run of n frames."""
    return np.arange(window - 1, n)


class ZooEstimator(Estimator):
    """A zoo regressor as a sensor's estimator (module docstring).

    Arguments:
        regressor: a zoo model (``zoo.make(...)``, fitted or not).
        window: frames per window; default the fitted regressor's ``window_`` (required for
            an unfitted window model). In ``carry`` mode: the frames before the first estimate,
            the regressor's ``burn_in`` (its default).
        mode: ``"window"`` (the exact window prediction at every frame, trained on windows) or
            ``"carry"`` (a recurrent model's carried state, trained on whole runs).
    """

    type_name: ClassVar[str] = "zoo"
    kind: ClassVar[str] = "learned"

    def __init__(self, regressor: Any, *, window: int | None = None, mode: str = "window") -> None:
        if mode not in MODES:
            raise ValueError(f"mode={mode!r} must be one of {MODES}")
        if mode == "carry" and not hasattr(regressor, "fit_sequences"):
            raise ValueError(f"mode='carry' needs a recurrent regressor, got {regressor.name!r}")
        if getattr(regressor, "fit_mode_", "windows") == "sequences" and mode != "carry":
            raise ValueError(
                f"this {regressor.name!r} was trained on whole runs: it runs with mode='carry'"
            )
        fitted = getattr(regressor, "window_", None)
        if window is None and fitted is None and mode == "carry":
            window = regressor.burn_in
        if window is None and fitted is None:
            raise ValueError("give window= for an unfitted regressor (frames per window)")
        w = int(fitted if window is None else window)
        if fitted is not None and int(fitted) != w:
            raise ValueError(f"window={window} but the regressor was fitted on {fitted} frames")
        if w < 1:
            raise ValueError(f"window={window!r} must be at least 1 frame")
        self.regressor = regressor
        self.window = w
        self.mode = mode
        self._buf = np.zeros((2 * w, 4), np.float32)
        self.reset()

    def _nan(self, n: int | None = None) -> np.ndarray:
        """NaN forces, as many as the regressor estimates (fitted; a four-bar's before)."""
        return _nan_forces(n, int(getattr(self.regressor, "n_outputs_", N_FORCES)))

    def __repr__(self) -> str:
        return f"ZooEstimator({self.regressor.name}, window={self.window}, mode={self.mode!r})"

    # ------------------------------------------------------------------ batch
    def predict_run(self, points: Any, *, return_std: bool = False, **inputs: Any) -> np.ndarray:
        pts = _as_points(points)
        n, w = pts.shape[0], self.window
        out = self._nan(n)
        if self.mode == "carry":
            self.reset()
            for k, row in enumerate(pts):
                out[k] = self.update(row)
            self.reset()
            return out
        if n < w:
            return out
        pts32 = pts.astype(np.float32)
        finite = np.isfinite(pts32).all(axis=1)
        # A window is usable when its w frames are all finite: a run-length test.
        run = np.convolve(finite.astype(np.int64), np.ones(w, np.int64), mode="valid")
        ends = window_ends(n, w)[run == w]
        if self._on_accelerator() and ends.size:
            # One batched call on the device; equal to the numpy path to float32 rounding.
            windows = np.lib.stride_tricks.sliding_window_view(pts32, w, axis=0)
            out[ends] = self.regressor.predict(windows[ends - w + 1].transpose(0, 2, 1))
            return out
        for k in ends:
            out[k] = self.regressor.predict_one(pts32[k - w + 1 : k + 1])
        return out

    def to(self, device: str) -> ZooEstimator:
        """Batch prediction (:meth:`predict_run`, window mode) on ``device``; see
        :meth:`Estimator.to`."""
        from zoo.base import resolve_device

        resolve_device(device)
        self.regressor.set_params(device=device)
        if hasattr(self.regressor, "module_"):
            self.regressor.module_.to(resolve_device(device))
        return self

    def _on_accelerator(self) -> bool:
        device = getattr(self.regressor, "device", "cpu")
        if device == "cpu":
            return False
        from zoo.base import resolve_device

        return resolve_device(device).type != "cpu"

    # ------------------------------------------------------------------ streaming
    def reset(self) -> None:
        self._index = -1
        self._run = 0  # consecutive finite frames, up to window
        if self.mode == "carry" and hasattr(self.regressor, "reset_stream"):
            self.regressor.reset_stream()

    def update(self, row: Any, *, return_std: bool = False, **inputs: Any) -> np.ndarray:
        r = _as_row(row)
        w = self.window
        if self.mode == "carry":
            if not np.isfinite(r).all():
                self.reset()  # a NaN would poison the hidden state for good
                return self._nan()
            out = np.asarray(self.regressor.stream_step(r), dtype=np.float64)
            self._run = min(self._run + 1, w)
            return out if self._run >= w else self._nan()
        # Doubled ring buffer: frame k at slots k mod w and k mod w + w, so the ordered window
        # is the contiguous view buf[i + 1 : i + 1 + w] and no frame is copied again.
        self._index = i = (self._index + 1) % w
        self._buf[i] = r
        self._buf[i + w] = r
        if not np.isfinite(r).all():
            self._run = 0
            return self._nan()
        self._run = min(self._run + 1, w)
        if self._run < w:
            return self._nan()
        return np.asarray(self.regressor.predict_one(self._buf[i + 1 : i + 1 + w]), np.float64)

    def restart(self, history: np.ndarray, *, return_std: bool = False, **inputs: Any):
        """A window model only remembers its last ``window`` frames: refill those."""
        if self.mode == "carry":
            return super().restart(history)
        self.reset()
        out = self._nan()
        for row in history[-self.window :]:
            out = self.update(row)
        return out

    # ------------------------------------------------------------------ training
    def training_windows(
        self, runs: Sequence[tuple[np.ndarray, np.ndarray, int]]
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(X (m, window, 4), y (m, 4))`` from training runs ``[(points, reactions, k0)]``:
        the windows ending at frames ``k0..`` of each, in order, without lost markers."""
        w = self.window
        xs, ys = [], []
        for points, reactions, k0 in runs:
            n = points.shape[0]
            ends = window_ends(n, w)
            ends = ends[ends >= k0]
            if ends.size == 0:
                continue
            idx = ends[:, None] + np.arange(1 - w, 1)
            xs.append(points[idx].astype(np.float32))
            ys.append(reactions[ends].astype(np.float32))
        if not xs:
            raise ValueError(f"no run has {w} frames: nothing to train a {w}-frame window on")
        X, y = np.concatenate(xs), np.concatenate(ys)
        ok = np.isfinite(X).all(axis=(1, 2)) & np.isfinite(y).all(axis=1)
        if not ok.any():
            raise ValueError("every training window holds a lost marker (NaN)")
        return X[ok], y[ok]

    @staticmethod
    def training_sequences(
        runs: Sequence[tuple[np.ndarray, np.ndarray, int]],
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Whole runs for sequence training: the last segment of each run of the pipeline's
        training runs (the whole run under its final step maps, what a carried state sees
        after the steps' last refit), split at lost markers."""
        out = []
        for i, (points, reactions, _) in enumerate(runs):
            if i + 1 < len(runs) and runs[i + 1][2] != 0:
                continue  # a later segment of the same run follows: it holds this one
            finite = np.isfinite(points).all(axis=1) & np.isfinite(reactions).all(axis=1)
            edges = np.flatnonzero(np.diff(np.r_[0, finite.astype(np.int8), 0]))
            out += [(points[a:b], reactions[a:b]) for a, b in zip(edges[::2], edges[1::2])]
        if not out:
            raise ValueError("no training run without lost markers: nothing to train on")
        return out

    def fit_runs(
        self,
        runs: Sequence[tuple[np.ndarray, np.ndarray, int]],
        *,
        epoch_callback: Callable[[int, float, float], None] | None = None,
    ) -> ZooEstimator:
        """Train the regressor on the pipeline's training runs: on windows (``mode="window"``)
        or, for ``mode="carry"``, on whole runs with truncated backpropagation through time
        (``fit_sequences``), which is what a carried state sees at inference."""
        if self.mode == "carry":
            seqs = self.training_sequences(runs)
            self.regressor.fit_sequences(seqs, epoch_callback=epoch_callback)
        else:
            X, y = self.training_windows(runs)
            self.regressor.fit(X, y, epoch_callback=epoch_callback)
        self.window = int(self.regressor.window_)
        self._buf = np.zeros((2 * self.window, 4), np.float32)
        self.reset()
        return self

    # ------------------------------------------------------------------ persistence
    def config(self) -> dict[str, Any]:
        reg = self.regressor
        # verbose and device say how this process trains, not what the sensor is.
        params = {k: v for k, v in reg.get_params().items() if k not in ("verbose", "device")}
        return {"mode": self.mode, "window": self.window, "model": reg.name, "params": params}

    def state(self) -> dict[str, Any]:
        return {"checkpoint": self.regressor.to_checkpoint()}

    @classmethod
    def from_config(
        cls,
        config: Mapping[str, Any],
        *,
        mechanism: FourBarMechanism,
        frame_rate: float,
        state: Mapping[str, Any] | None = None,
    ) -> ZooEstimator:
        from zoo.models import from_checkpoint

        if not state or "checkpoint" not in state:
            raise ValueError("a learned sensor file must hold its regressor's checkpoint")
        regressor = from_checkpoint(state["checkpoint"], source="the sensor's regressor")
        return cls(regressor, window=config.get("window"), mode=config.get("mode", "window"))
