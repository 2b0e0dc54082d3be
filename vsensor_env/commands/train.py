"""``vsensor train``: train one zoo model and write it to a single model file.

Parameters come, in increasing priority, from ``--preset`` (the paper's Table 4 models),
``--params`` (a ``vsensor tune`` result JSON, or an inline JSON object), ``--set name=value``
and the explicit training flags. Examples::

    vsensor train --data ds2.npz --preset paper-model2 --out model2.pt
    vsensor train --data ds2.npz --params runs/best.json --out tuned.pt
    vsensor train --data ds2.npz --model gru --set n_neurons=64 --max-epochs 200 --out gru.pt

The last ``--val-fraction`` of the windows (the latest frames) is the validation set for
early stopping; ``--test-fraction`` holds out a further tail before it, reported at the end.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any


def add_parser(sub: argparse._SubParsersAction) -> None:
    from zoo.presets import PAPER_TABLE4  # plain dicts, no torch

    p = sub.add_parser(
        "train",
        help="train a zoo model (e.g. the paper's Table 4 models) into a model file",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--data", required=True, help="dataset file (.npz) or windows X/y .npz")
    p.add_argument("--out", required=True, help="model file to write (.pt)")
    p.add_argument("--model", default=None, help="zoo model name (default: mlp)")
    p.add_argument("--preset", choices=sorted(PAPER_TABLE4), help="paper Table 4 parameters")
    p.add_argument("--params", default=None, help="tune result JSON file or inline JSON object")
    p.add_argument(
        "--set", action="append", default=[], metavar="NAME=VALUE", help="one hyperparameter"
    )
    p.add_argument("--window", type=int, default=None, help="frames per window (default: 5)")
    p.add_argument("--max-epochs", type=int, default=None, help="default: 1000 (paper)")
    p.add_argument("--patience", type=int, default=None, help="default: 50 (paper)")
    p.add_argument("--val-fraction", type=float, default=None, help="default: 0.2")
    p.add_argument("--test-fraction", type=float, default=0.0, help="held-out tail to report")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _parse_value(text: str) -> Any:
    try:
        return json.loads(text)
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
        text = path.read_text() if path.suffix == ".json" or path.is_file() else args.params
        try:
            loaded = json.loads(text)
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
    }
    params.update({k: v for k, v in flags.items() if v is not None})
    if args.model:
        if model and args.model.lower() != model:
            raise ValueError(f"--model {args.model!r} contradicts the preset/params ({model!r})")
        model = args.model
    return (model or "mlp"), params, int(args.window or window or 5)


def run(args: argparse.Namespace) -> int:
    from vsensor_env.datasets.windows import load_windows
    from zoo.models import make

    model_name, params, window = resolve_params(args)
    if not 0 <= args.test_fraction < 1:
        raise ValueError(f"--test-fraction={args.test_fraction} must be in [0, 1)")
    model = make(model_name, **params)
    model.set_params(verbose=0 if args.quiet else 1)
    model._check_params()  # bad hyperparameters fail before the data are read
    X, y, _ = load_windows(args.data, window=window)
    n_test = int(round(len(X) * args.test_fraction))
    X_fit, y_fit = (X[:-n_test], y[:-n_test]) if n_test else (X, y)
    print(f"training {model!r} on {len(X_fit)} windows from {args.data}")
    t0 = time.perf_counter()
    model.fit(X_fit, y_fit)
    wall = time.perf_counter() - t0
    h = model.history_
    print(
        f"{h['n_epochs']} epochs in {wall:.1f} s (stop: {h['stop_reason']}); best epoch "
        f"{h['best_epoch']}: validation MAE {model.best_val_loss_:.5f} (normalised)"
    )
    if n_test:
        ev = model.evaluate(X[-n_test:], y[-n_test:])
        per = ", ".join(f"{v:.4f}" for v in ev["mae_newton_per_output"])
        print(
            f"test ({n_test} windows): MAE {ev['mae_normalised']:.5f} normalised, "
            f"{ev['mae_newton']:.4f} N [F_xA, F_yA, F_xB, F_yB: {per}]"
        )
    model.save(args.out)
    print(f"wrote {args.out}")
    return 0
