"""Train a zoo virtual-sensor model end to end, in one readable file (CleanRL style).

    python examples/train_zoo_model.py --smoke                  # seconds, a short Dataset 2
    python examples/train_zoo_model.py --data ds2.npz --model mlp --n-layers 10 --n-neurons 88

Steps: load (or generate) joint tracks -> cut windows of 5 frames -> split the time series
(train | validation tail | test tail, no shuffling across time) -> fit with MAE loss and early
stopping -> report MAE in normalised units (paper Table 4) and in newtons -> save one model
file -> reload it and stream frames through it as a real-time sensor would.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import torch

import zoo
from vsensor_env import datasets
from vsensor_env.datasets.windows import load_windows


@dataclass
class Args:
    data: str = ""
    """dataset .npz from vsensor generate (or X/y windows); empty: generate Dataset 2 here"""
    model: str = "mlp"
    """zoo model: mlp, cnn1d or gru"""
    window: int = 5
    """frames per window (paper: 5)"""
    n_layers: int = 10
    """hidden layers (paper Table 4 Model 2: 10)"""
    n_neurons: int = 88
    """neurons per layer (paper Table 4 Model 2: 88)"""
    optimizer: str = "Adam"
    """SGD, Adam, RMSprop, Adadelta or Adagrad"""
    lr: float = 0.00032
    """learning rate (Model 2: 0.00032)"""
    batch_size: int = 3127
    """batch size (Model 2: 3127)"""
    max_epochs: int = 1000
    """epoch limit (paper: 1000)"""
    patience: int = 50
    """early-stopping patience on the validation loss (paper: 50)"""
    test_fraction: float = 0.1
    """tail of the windows held out for the final test"""
    seed: int = 0
    """seeds initialisation and shuffling"""
    threads: int = 1
    """torch threads"""
    out: str = "runs/zoo_model.pt"
    """where to save the model file"""
    smoke: bool = False
    """tiny run on 50 s of Dataset 2 that finishes in seconds (CI)"""


def parse_args() -> Args:
    # argparse from the dataclass fields, so the dataclass stays the single source of truth
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    docs = {f.name: "" for f in dataclasses.fields(Args)}
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        if f.type in ("bool", bool):
            parser.add_argument(flag, action="store_true", help=docs[f.name])
        else:
            cast = {"int": int, "float": float, "str": str}[str(f.type)]
            parser.add_argument(flag, type=cast, default=f.default, help=f"default: {f.default}")
    args = Args(**vars(parser.parse_args()))
    if args.smoke:  # small enough for CI: a few seconds on one core
        args = dataclasses.replace(
            args, data="", n_layers=2, n_neurons=32, batch_size=128, lr=5e-3, max_epochs=30,
            patience=10,
        )  # fmt: skip
    return args


def main() -> None:
    args = parse_args()
    torch.set_num_threads(args.threads)

    # 1. data: windows (m, window, 4) of tracked [x1, y1, x2, y2] mm, forces (m, 4) N
    if args.data:
        X, y, meta = load_windows(args.data, window=args.window)
        print(f"{len(X)} windows from {args.data} ({meta.get('dropped_windows', 0)} dropped)")
    else:
        seconds = 50.0 if args.smoke else 500.0
        d = datasets.generate(2, seed=args.seed, seconds=seconds, progress=False)
        X, y = datasets.make_windows(d["points"], d["reactions"], d["episode"], window=args.window)
        print(f"{len(X)} windows of a {seconds:g} s Dataset 2 (Table 3 uncertainty)")

    # 2. split in time: the test tail is never seen; fit() holds out the validation tail
    n_test = int(round(len(X) * args.test_fraction))
    X_fit, y_fit, X_test, y_test = X[:-n_test], y[:-n_test], X[-n_test:], y[-n_test:]

    # 3. model and training (MAE loss, early stopping restoring the best weights)
    model = zoo.make(
        args.model, n_layers=args.n_layers, n_neurons=args.n_neurons, optimizer=args.optimizer,
        lr=args.lr, batch_size=args.batch_size, max_epochs=args.max_epochs,
        patience=args.patience, seed=args.seed, threads=args.threads, verbose=not args.smoke,
    )  # fmt: skip
    t0 = time.perf_counter()
    model.fit(X_fit, y_fit)
    h = model.history_
    print(
        f"{model.name}: {h['n_epochs']} epochs in {time.perf_counter() - t0:.1f} s, best "
        f"epoch {h['best_epoch']}, validation MAE {model.best_val_loss_:.5f} (normalised)"
    )

    # 4. test metrics: normalised like the paper's Table 4, and in newtons
    ev = model.evaluate(X_test, y_test)
    per = ", ".join(f"{v:.4f}" for v in ev["mae_newton_per_output"])
    print(
        f"test MAE {ev['mae_normalised']:.5f} normalised, {ev['mae_newton']:.4f} N "
        f"[F_xA, F_yA, F_xB, F_yB: {per}]"
    )

    # 5. one model file, reloaded safely
    model.save(args.out)
    same = zoo.load(args.out)
    assert np.array_equal(same.predict(X_test[:64]), model.predict(X_test[:64]))
    print(f"saved and reloaded {args.out}")

    # 6. real-time use: frame by frame
    same.reset_stream()
    frames = X_test[:500, -1]  # the newest frame of each window
    t0 = time.perf_counter()
    outs = np.array([same.stream_step(f) for f in frames])  # NaN until a window is full (MLP)
    dt = (time.perf_counter() - t0) / len(frames)
    print(f"streamed {len(frames)} frames, {dt * 1e6:.0f} us per frame")
    consecutive = np.array_equal(X_test[1:500, :-1], X_test[:499, 1:])  # one episode?
    if model.name != "gru" and consecutive:  # the ring-buffer stream equals batch prediction
        ref = same.predict(X_test[args.window - 1 : 500])
        np.testing.assert_allclose(outs[args.window - 1 :], ref, rtol=1e-4, atol=1e-4)


if __name__ == "__main__":
    main()
