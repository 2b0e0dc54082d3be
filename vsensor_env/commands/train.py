r"""``vsensor train``: train a learned sensor (preprocessing + a zoo regressor) into ONE file.

The file is a sensor (:class:`~vsensor_env.sensors.pipeline.SensorPipeline`) that every tool
takes: ``vsensor evaluate --sensor``, ``vsensor track --sensor``, ``vsensor benchmark``,
``VirtualForceSensor(env, sensor=...)``. ``--preprocess`` is part of it: ``none`` (points as
measured, the paper's protocol) or ``self-calibrate`` (the camera self-calibration step).

Regressor parameters come, in increasing priority, from ``--preset`` (the paper's Table 4
models), ``--params`` (a ``vsensor tune`` result JSON, or an inline JSON object), ``--set
name=value`` and the explicit training flags. Examples::

    vsensor train --data ds2.npz --preset paper-model2 --out model2.pt
    vsensor train --data ds2.npz --model gru --window 30 --preprocess self-calibrate \
        --set n_neurons=64 --max-epochs 200 --out gru-w30-cal.pt
    vsensor train --data ds2.npz --params runs/best.json --out tuned.pt
    vsensor train --data mine_d2.npz --machine machine.toml --preprocess self-calibrate \
        --model gru --window 30 --out sensor.pt     # a sensor for your machine

With ``--machine`` the dataset must have been generated for that machine (``vsensor generate
--machine``), and the sensor file records the machine description; a dataset generated with
``--machine`` passes its machine on to the sensor by itself.

The last ``--val-fraction`` of the windows (the latest frames) is the validation set for
early stopping; ``--test-fraction`` holds out a further tail of episodes, reported at the end.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from vsensor_env._files import parse_nested, read_text_file
from vsensor_env.commands._io import add_device_argument, add_quiet_argument, check_device
from vsensor_env.commands._machine import add_machine_argument, machine_from_args

__all__ = [
    "add_parser",
    "resolve_params",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    from zoo.presets import PAPER_TABLE4  # plain dicts, no torch

    p = sub.add_parser(
        "train",
        help="train a zoo model (e.g. the paper's Table 4 models) into a model file",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--data", required=True, help="dataset file (.npz, from vsensor generate)")
    p.add_argument("--out", required=True, help="sensor file to write (e.g. sensor.pt)")
    p.add_argument(
        "--preprocess",
        choices=("none", "self-calibrate"),
        default="none",
        help="none: points as measured (the paper); self-calibrate: the camera self-calibration "
        "step first (default none)",
    )
    p.add_argument("--model", default=None, help="zoo model name (default: mlp)")
    p.add_argument("--preset", choices=sorted(PAPER_TABLE4), help="paper Table 4 parameters")
    p.add_argument("--params", default=None, help="tune result JSON file or inline JSON object")
    p.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="one hyperparameter"
    )
    p.add_argument("--window", type=int, default=None, help="frames per window (default: 5)")
    p.add_argument(
        "--time-budget", type=float, default=None, metavar="SECONDS",
        help="wall-time cap on training [s]; the best epoch is kept (default: none)",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    p.add_argument("--max-epochs", type=int, default=None, help="default: 1000 (paper)")
    p.add_argument("--patience", type=int, default=None, help="default: 50 (paper)")
    p.add_argument("--val-fraction", type=float, default=None, help="default: 0.2")
    p.add_argument(
        "--test-fraction", type=float, default=0.0, help="held-out tail of episodes to report"
    )
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    add_device_argument(p)
    add_quiet_argument(p)
    add_machine_argument(p)


def _parse_value(text: str) -> Any:
    try:
        return parse_nested(json.loads, text, source=f"--set value {text[:40]!r}")
    except json.JSONDecodeError:
        return text  # bare words such as Adam


def resolve_params(args: argparse.Namespace) -> tuple[str, dict[str, Any], int]:
    """(model name, hyperparameters, window) from preset < params < --set < flags."""
    from zoo.presets import preset

    model, window, params = None, None, {}
    if args.preset:
        entry = preset(args.preset)
        model, window, params = entry["model"], entry["window"], entry["params"]
    if args.params:
        path = Path(args.params)
        text = args.params
        if path.suffix == ".json" or path.is_file():
            text = read_text_file(path, what="--params file")
        try:
            loaded = parse_nested(json.loads, text, source=f"--params {args.params!r}")
        except json.JSONDecodeError as exc:
            raise ValueError(f"--params {args.params!r} is not valid JSON: {exc}") from exc
        if not isinstance(loaded, dict):
            raise ValueError(f"--params must be a JSON object, got {type(loaded).__name__}")
        if "params" in loaded and isinstance(loaded["params"], dict):  # a tune result
            model = loaded.get("model", model)
            loaded = loaded["params"]
        params.update(loaded)
    for spec in args.set:
        name, sep, value = spec.partition("=")
        if not sep:
            raise ValueError(f"bad --set {spec!r}; use NAME=VALUE")
        params[name.strip()] = _parse_value(value)
    flags = {
        "max_epochs": args.max_epochs,
        "patience": args.patience,
        "val_fraction": args.val_fraction,
        "seed": args.seed,
        "threads": args.threads,
        "device": check_device(args.device),
    }
    params.update({k: v for k, v in flags.items() if v is not None})
    if args.model:
        if model and args.model.lower() != model:
            raise ValueError(f"--model {args.model!r} contradicts the preset/params ({model!r})")
        model = args.model
    if args.window is not None:
        window = args.window
    return (model or "mlp"), params, (5 if window is None else window)


def _check_window(window: Any) -> int:
    if isinstance(window, bool) or not isinstance(window, int) or window < 1:
        raise ValueError(f"--window {window!r} must be an integer >= 1 (frames per window)")
    return window


def _train_on_windows(args: argparse.Namespace, model: Any, windows: tuple, window: int):
    """A sensor from ready windows: the paper's protocol only (no preprocessing can be applied
    to windows), for the default linkage at 60 fps (windows record neither)."""
    from vsensor_env.datasets import drop_nonfinite
    from vsensor_env.sensors.registry import sensor_from_regressor

    X, y = windows
    if getattr(args, "machine", None) is not None:
        raise ValueError(
            f"{args.data!r} holds ready windows, which record no mechanism or camera; for "
            "--machine train on a dataset from vsensor generate --machine"
        )
    if args.preprocess != "none":
        raise ValueError(
            f"--preprocess {args.preprocess} needs per-frame data (a dataset from vsensor "
            f"generate); {args.data!r} holds ready windows"
        )
    if args.window is not None and args.window != X.shape[1]:
        raise ValueError(
            f"--window {args.window} but {args.data!r} holds {X.shape[1]}-frame windows; leave "
            "--window out or pass that value"
        )
    X, y, dropped = drop_nonfinite(X, y)
    n_test = int(round(len(X) * args.test_fraction))
    X_fit, y_fit = (X[:-n_test], y[:-n_test]) if n_test else (X, y)
    print(
        f"training {model!r} on {len(X_fit)} windows of {X.shape[1]} frames from {args.data} "
        f"({dropped} with lost markers dropped; sensor for the default linkage at 60 fps)"
    )
    t0 = time.perf_counter()
    model.fit(X_fit, y_fit)
    _report_fit(model, time.perf_counter() - t0)
    sensor = sensor_from_regressor(model, preprocess="none", name=Path(args.out).stem)
    if n_test:
        ev = model.evaluate(X[-n_test:], y[-n_test:])
        per = ", ".join(f"{v:.4f}" for v in ev["mae_newton_per_output"])
        print(
            f"test ({n_test} windows): MAE {ev['mae_normalised']:.5f} normalised, "
            f"{ev['mae_newton']:.4f} N [F_xA, F_yA, F_xB, F_yB: {per}]"
        )
    sensor.info.update(trained_on=str(args.data), epochs=model.history_["n_epochs"])
    return sensor


def _report_fit(model: Any, wall: float) -> None:
    h = model.history_
    print(
        f"{h['n_epochs']} epochs in {wall:.1f} s (stop: {h['stop_reason']}); best epoch "
        f"{h['best_epoch']}: validation MAE {model.best_val_loss_:.5f} (normalised)"
    )


def _train_on_dataset(args: argparse.Namespace, model: Any, window: int):
    from vsensor_env import datasets
    from vsensor_env.evaluation.metrics import common_finite_mask, force_metrics
    from vsensor_env.sensors.registry import sensor_from_regressor
    from vsensor_env.sensors.training import train_sensor

    data = datasets.load(args.data)
    machine = machine_from_args(args)
    if machine is not None:
        datasets.check_machine_matches(machine, data, repr(str(args.data)))
    mech, fps = datasets.dataset_mechanism(data), datasets.dataset_frame_rate(data)
    n_eps = int(data["episode"][-1]) + 1
    n_test = int(round(n_eps * args.test_fraction))
    if n_test and n_test >= n_eps:
        raise ValueError(f"--test-fraction={args.test_fraction} leaves no training episode")
    train_sel = data["episode"] < n_eps - n_test
    train = {k: (v[train_sel] if k in ("points", "reactions", "episode") else v)
             for k, v in data.items()}  # fmt: skip
    sensor = sensor_from_regressor(
        model, preprocess=args.preprocess, mechanism=mech, frame_rate=fps, window=window,
        name=Path(args.out).stem,
    )  # fmt: skip
    # The sensor records the machine it is for: the one given, else the dataset's.
    recorded = machine.to_dict() if machine is not None else data["metadata"].get("machine")
    if recorded is not None:
        sensor.machine = recorded
    print(
        f"training {model!r} (window {window}, preprocess {args.preprocess}) on "
        f"{int(train_sel.sum())} frames of {args.data}"
    )
    t0 = time.perf_counter()
    train_sensor(sensor, train, time_budget_s=args.time_budget, source=str(args.data),
                 progress=not args.quiet)  # fmt: skip
    _report_fit(model, time.perf_counter() - t0)
    if n_test:
        sel = ~train_sel
        pred = sensor.predict(data["points"][sel], episode=data["episode"][sel])
        ok = common_finite_mask(pred)
        names = sensor.reaction_names
        m = force_metrics(data["reactions"][sel][ok], pred[ok], names=names)
        per = ", ".join(f"{k} {m[k]['nrmse_pct']:.2f}" for k in names)
        print(f"test ({n_test} episode(s), {int(ok.sum())} frames): NRMSE % {per}")
        sensor.info["test"] = {"episodes": n_test, "metrics": m}
    return sensor


def run(args: argparse.Namespace) -> int:
    import torch

    from vsensor_env.commands._io import check_output, check_threads
    from vsensor_env.datasets.windows import read_ready_windows
    from zoo.models import make

    model_name, params, window = resolve_params(args)
    window = _check_window(window)
    if not 0 <= args.test_fraction < 1:
        raise ValueError(f"--test-fraction={args.test_fraction} must be in [0, 1)")
    if args.threads is not None:
        check_threads(args.threads)
    if Path(args.data).is_dir():
        raise ValueError(f"data file {args.data!r} is a directory; give a .npz file")
    if not Path(args.data).is_file():
        from vsensor_env.datasets.format import missing_data_file

        raise missing_data_file(args.data, "data file")
    params_file = args.params if args.params and Path(args.params).is_file() else None
    inputs = {
        "--data": args.data,
        "--machine": getattr(args, "machine", None),
        "--params": params_file,
    }
    out = check_output(args.out, force=args.force, inputs=inputs)
    model = make(model_name, **params)
    model.set_params(verbose=0 if args.quiet else 1)
    model._check_params()  # bad hyperparameters fail before the data are read
    torch.set_num_threads(args.threads)  # on purpose: small networks run best on one thread
    windows = read_ready_windows(args.data)  # None for a dataset file
    if windows is not None:
        sensor = _train_on_windows(args, model, windows, window)
    else:
        sensor = _train_on_dataset(args, model, window)
    sensor.save(out, overwrite=args.force)  # checked again at commit time
    print(f"wrote {out} (a sensor: vsensor evaluate --sensor {out} --data ...)")
    return 0
