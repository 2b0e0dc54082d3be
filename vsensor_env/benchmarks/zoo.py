"""``vsensor perf zoo``: inference latency and throughput of the zoo models (and training time).

Per model (the paper's Table 4 Model 2 MLP, 10 x 88 over a window of 5; ``cnn1d`` and ``gru``
with their defaults), it prints single-frame latency p50/p99 of

* ``predict(X[None])``: the torch path (``inference_mode``), what a batch API costs per call;
* ``predict_one(window)``: the numpy fast path meant for real time;
* ``stream_step(frame)`` (GRU): one recurrent step with a carried state,

as medians over ``--rounds`` rounds of ``--repeats`` calls, then the batch throughput of
``predict`` in samples/s. ``--data PATH`` also times training Table 4 Model 2 on that
dataset. ``--gru-epoch-data PATH`` times one training epoch of the full profile's GRU (1 x 64)
on that dataset both ways: over overlapping 30-frame windows (every frame read 30 times) and on
whole runs with truncated BPTT (``fit_sequences``; target: >= 10x less time per epoch). Latency
runs use ``--threads`` torch threads (default 1: for one sample, more threads
only add synchronisation). Target: p50 <= 100 us for the MLP and for the GRU streaming step.

``--device cuda`` (or ``mps``, ``auto``) puts the torch paths there: ``predict`` latency and
throughput, and the GRU epochs (then timed in wall-clock seconds, the device's work included,
next to the same epochs on one CPU core). The numpy paths stay on the CPU.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = [
    "TARGET_US",
    "main",
]

TARGET_US = 100.0


def _latency(fn: Callable[[], Any], repeats: int, rounds: int) -> tuple[float, float]:
    """(p50, p99) in microseconds: the median over rounds of each round's percentiles."""
    for _ in range(min(200, repeats)):
        fn()  # warm up caches and lazy initialisation
    p50s, p99s = [], []
    clock = time.perf_counter_ns
    for _ in range(rounds):
        samples = np.empty(repeats)
        for i in range(repeats):
            t0 = clock()
            fn()
            samples[i] = clock() - t0
        p50s.append(np.percentile(samples, 50) / 1e3)
        p99s.append(np.percentile(samples, 99) / 1e3)
    return statistics.median(p50s), statistics.median(p99s)


def _throughput(model: Any, X: np.ndarray, rounds: int) -> float:
    model.predict(X[:256])
    best = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        model.predict(X)
        best.append(len(X) / (time.perf_counter() - t0))
    return statistics.median(best)


def _models(X: np.ndarray, y: np.ndarray, threads: int, device: str) -> dict[str, Any]:
    import zoo
    from zoo.presets import preset

    m2 = preset("paper-model2")["params"]
    common = {"max_epochs": 1, "threads": threads, "batch_size": 256, "device": device}
    # One epoch: the weights' values do not change the cost, but the scalers must be fitted.
    return {
        "mlp (Table 4 Model 2, 10x88)": zoo.make(
            "mlp", n_layers=m2["n_layers"], n_neurons=m2["n_neurons"], **common
        ).fit(X, y),
        "cnn1d (2x32, k=3)": zoo.make("cnn1d", **common).fit(X, y),
        "gru (1x32)": zoo.make("gru", **common).fit(X, y),
    }


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import add_deprecated_alias, add_figures_out_argument

    parser = argparse.ArgumentParser(prog="vsensor perf zoo", description=__doc__)
    parser.add_argument("--repeats", type=int, default=2000, help="calls per round")
    parser.add_argument("--rounds", type=int, default=5, help="rounds (medians are reported)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads for latency")
    parser.add_argument("--batch", type=int, default=8192, help="throughput batch size")
    parser.add_argument("--data", default=None, help="dataset to time Model 2 training")
    add_deprecated_alias(parser, "--train-data", "--data")
    parser.add_argument(
        "--max-epochs", type=int, default=1000,
        help="epochs of that training (paper: 1000)",
    )  # fmt: skip
    add_deprecated_alias(parser, "--train-epochs", "--max-epochs", type=int)
    parser.add_argument(
        "--gru-epoch-data", default=None, help="dataset to time a GRU epoch: windows vs runs"
    )
    add_figures_out_argument(parser)
    parser.add_argument(
        "--device", default="cpu", help="torch paths on: cpu (default), cuda, cuda:N, mps, auto"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    from vsensor_env.commands._io import parse_figures_args, write_figures

    args = parse_figures_args(build_parser(), argv)
    if args.repeats < 10 or args.rounds < 1:
        raise ValueError("--repeats must be >= 10 and --rounds >= 1")

    import torch

    from vsensor_env import datasets
    from zoo.base import resolve_device

    device = str(resolve_device(args.device))
    torch.set_num_threads(args.threads)  # on purpose: 1 thread is fastest for single samples
    # Real windows (a short Dataset 2) so that the fitted weights are realistic.
    seconds = max(2000, args.batch + 4) / 60.0
    d = datasets.generate(2, seed=0, seconds=seconds, episode_seconds=seconds, progress=False)
    X, y = datasets.make_windows(d["points"], d["reactions"], d["episode"], window=5)
    models = _models(X[:2000], y[:2000], args.threads, device)
    window, frame = X[0].copy(), X[0, -1].copy()
    one = X[:1].copy()  # preallocated: the loop measures the model, not array creation
    results: dict[str, Any] = {
        "threads": args.threads, "torch": str(torch.__version__), "device": _device_name(device),
    }  # fmt: skip
    print(
        f"zoo inference latency, torch {torch.__version__}, {args.threads} thread(s), torch "
        f"paths on {results['device']}; median of {args.rounds} rounds x {args.repeats} calls"
    )
    print(f"{'model':30s} {'path':22s} {'p50 us':>9s} {'p99 us':>9s}")
    for name, model in models.items():
        paths: dict[str, Callable[[], Any]] = {
            "predict (torch)": lambda m=model: m.predict(one),
            "predict_one (numpy)": lambda m=model: m.predict_one(window),
        }
        if model.name == "gru":
            model.reset_stream()
            paths["stream_step (numpy)"] = lambda m=model: m.stream_step(frame)
        for path, fn in paths.items():
            p50, p99 = _latency(fn, args.repeats, args.rounds)
            results[f"{model.name}/{path}"] = {"p50_us": p50, "p99_us": p99}
            print(f"{name:30s} {path:22s} {p50:9.1f} {p99:9.1f}")

    print(f"\nbatch throughput, predict() on {args.batch} windows ({args.threads} thread(s))")
    for name, model in models.items():
        sps = _throughput(model, X[: args.batch], args.rounds)
        results[f"{model.name}/throughput_sps"] = sps
        print(f"{name:30s} {sps:14,.0f} samples/s")

    checks = [("mlp", "predict_one (numpy)"), ("gru", "stream_step (numpy)")]
    for model_name, path in checks:
        p50 = results[f"{model_name}/{path}"]["p50_us"]
        verdict = "ok" if p50 <= TARGET_US else "MISSED"
        print(f"target p50 <= {TARGET_US:.0f} us, {model_name} {path}: {p50:.1f} us {verdict}")

    if args.data:
        from vsensor_env.datasets.windows import load_windows
        from zoo.models import make
        from zoo.presets import preset

        Xd, yd, _ = load_windows(args.data, window=5)
        model = make("mlp", **preset("paper-model2")["params"], max_epochs=args.max_epochs)
        model.set_params(threads=torch.get_num_threads())
        t0 = time.perf_counter()
        model.fit(Xd, yd)
        wall = time.perf_counter() - t0
        h = model.history_
        results["train_model2"] = {
            "wall_s": wall,
            "epochs": h["n_epochs"],
            "windows": len(Xd),
            "val_mae_normalised": model.best_val_loss_,
        }
        print(
            f"\ntrain Table 4 Model 2 on {len(Xd)} windows: {wall:.1f} s, {h['n_epochs']} epochs "
            f"({wall / h['n_epochs']:.3f} s/epoch, stop: {h['stop_reason']}), "
            f"val MAE {model.best_val_loss_:.5f} (normalised)"
        )
    if args.gru_epoch_data:
        results["gru_epoch"] = _gru_epoch(args.gru_epoch_data, args.rounds)
        if device != "cpu":
            results["gru_epoch_device"] = _gru_epoch_on(args.gru_epoch_data, args.rounds, device)
    if args.out:
        write_figures(args.out, results)
    return 0


def _gru_epoch(path: str, rounds: int) -> dict[str, Any]:
    """Seconds per training epoch of the full profile's GRU: 30-frame windows vs whole runs."""
    from vsensor_env import datasets
    from vsensor_env.apps.reproduce import _GRU, _GRU_SEQ
    from vsensor_env.datasets.windows import drop_nonfinite, episode_runs
    from zoo.models import make

    d = datasets.load(path)
    points, reactions = d["points"], d["reactions"]
    runs = []
    for a, b in episode_runs(d["episode"], len(points)):
        if np.isfinite(
            points[a:b]
        ).all():  # lost markers split a run; the benchmark wants whole ones
            runs.append((points[a:b], reactions[a:b]))
    X, y, _ = drop_nonfinite(*datasets.make_windows(points, reactions, d["episode"], window=30))
    once = {"max_epochs": 1, "patience": None, "val_fraction": 0.0, "threads": 1}
    costs: dict[str, list[float]] = {"windows": [], "sequences": []}
    for _ in range(max(1, min(rounds, 3))):
        t0 = time.process_time()
        make("gru", **_GRU, **once).fit(X, y)
        costs["windows"].append(time.process_time() - t0)
        t0 = time.process_time()
        make("gru", **_GRU_SEQ, **once).fit_sequences(runs)
        costs["sequences"].append(time.process_time() - t0)
    win, seq = (statistics.median(costs[k]) for k in ("windows", "sequences"))
    print(
        f"\none epoch of the GRU (1 x 64) on {path}, 1 thread, CPU time, median of "
        f"{len(costs['windows'])}: 30-frame windows ({len(X)} windows) {win:.2f} s, whole runs "
        f"({len(runs)} runs, TBPTT 30) {seq:.2f} s -> {win / seq:.1f}x less per epoch "
        f"[{'ok' if win >= 10 * seq else 'MISSED'}: target >= 10x]"
    )
    return {"windows_s": win, "sequences_s": seq, "ratio": win / seq, "runs": len(runs)}


def _device_name(device: str) -> str:
    """``cpu``, or the accelerator's own name (e.g. ``cuda (NVIDIA H100 80GB HBM3)``)."""
    import torch

    if device.startswith("cuda"):
        return f"{device} ({torch.cuda.get_device_name(torch.device(device))})"
    return device


def _gru_epoch_on(path: str, rounds: int, device: str) -> dict[str, Any]:
    """Wall seconds of one GRU epoch on ``device`` against one CPU core, both ways."""
    import torch

    from vsensor_env import datasets
    from vsensor_env.apps.reproduce import _GRU, _GRU_SEQ
    from vsensor_env.datasets.windows import drop_nonfinite, episode_runs
    from zoo.models import make

    d = datasets.load(path)
    points, reactions = d["points"], d["reactions"]
    runs = [
        (points[a:b], reactions[a:b])
        for a, b in episode_runs(d["episode"], len(points))
        if np.isfinite(points[a:b]).all()
    ]
    X, y, _ = drop_nonfinite(*datasets.make_windows(points, reactions, d["episode"], window=30))
    once = {"max_epochs": 1, "patience": None, "val_fraction": 0.0, "threads": 1}

    def wall(fn: Callable[[], Any]) -> float:
        times = []
        for _ in range(max(1, min(rounds, 3))):
            t0 = time.perf_counter()
            fn()
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    out: dict[str, Any] = {"device": _device_name(device)}
    for how, fit in (
        ("windows", lambda dev: make("gru", **_GRU, **once, device=dev).fit(X, y)),
        ("sequences", lambda dev: make("gru", **_GRU_SEQ, **once, device=dev).fit_sequences(runs)),
    ):
        cpu, acc = wall(lambda f=fit: f("cpu")), wall(lambda f=fit: f(device))
        out[how] = {"cpu_s": cpu, "device_s": acc, "speedup": cpu / acc}
        print(
            f"one GRU (1 x 64) epoch on {how}: 1 CPU core {cpu:.2f} s, {out['device']} "
            f"{acc:.2f} s -> {cpu / acc:.1f}x [{'ok' if cpu >= 5 * acc else 'MISSED'}: >= 5x]"
        )
    return out


if __name__ == "__main__":
    raise SystemExit(main())
