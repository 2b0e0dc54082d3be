"""``vsensor tune``: Optuna search of a zoo model's hyperparameters (paper Table 2).

Example::

    vsensor tune --model mlp --data ds2.npz --trials 100 --workers 2 --out runs/best.json
    vsensor tune ... --storage postgresql://user@db-host/optuna   # several machines
    vsensor tune ... --space n_layers=1:3 --space batch_size=16:64 --max-epochs 20  # tiny

Re-running the same command resumes the study (``--trials`` more trials). Without
``--storage`` the study lives in ``<out stem>.optuna-journal.log`` next to ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tune",
        help="search hyperparameters with Optuna (TPE, K-fold CV MAE)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--model", default="mlp", help="zoo model name (default: mlp)")
    p.add_argument("--data", required=True, help="dataset file (.npz) or windows X/y .npz")
    p.add_argument("--window", type=int, default=5, help="frames per window (default: 5)")
    p.add_argument("--trials", type=int, default=20, help="trials to run now (default: 20)")
    p.add_argument("--storage", default=None, help="Optuna storage URL or journal file path")
    p.add_argument("--study-name", default=None, help="default: vsensor-<model>-<data stem>")
    p.add_argument("--workers", type=int, default=1, help="worker processes on this host")
    p.add_argument("--out", required=True, help="JSON file for the best parameters")
    p.add_argument("--k", type=int, default=3, help="cross-validation folds (default: 3)")
    p.add_argument(
        "--aggregate",
        default="mean",
        choices=["mean", "mean-std", "mean+std"],
        help="fold aggregation; the paper uses mean-std (default: mean, see zoo.tuning)",
    )
    p.add_argument(
        "--space",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH",
        help="override a bound (batch_size, lr, n_layers, n_neurons) or optimizers=A,B; repeatable",
    )
    p.add_argument("--max-epochs", type=int, default=1000, help="per fold (default: 1000)")
    p.add_argument("--patience", type=int, default=50, help="early stopping (default: 50)")
    p.add_argument("--startup-trials", type=int, default=10, help="random trials before TPE")
    p.add_argument("--no-prune", action="store_true", help="disable the median pruner")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def run(args: argparse.Namespace) -> int:
    from vsensor_env.datasets.windows import load_windows
    from zoo.models import model_class
    from zoo.tuning import (
        SearchSpace,
        TuneConfig,
        best_summary,
        dashboard_hint,
        default_storage,
        export_best,
        run_study,
    )

    model = model_class(args.model).name
    space = SearchSpace.for_model(model).with_overrides(args.space)
    X, y, _ = load_windows(args.data, window=args.window)
    out = Path(args.out)
    storage = args.storage or default_storage(out)
    cfg = TuneConfig(
        model=model,
        X=X,
        y=y,
        storage=storage,
        study_name=args.study_name or f"vsensor-{model}-{Path(args.data).stem}",
        space=space,
        k=args.k,
        aggregate=args.aggregate,
        fixed_params={"max_epochs": args.max_epochs, "patience": args.patience},
        seed=args.seed,
        threads=args.threads,
        n_startup_trials=args.startup_trials,
        prune=not args.no_prune,
        verbose=not args.quiet,
    )
    if not args.quiet:
        print(
            f"tuning {model} on {len(X)} windows from {args.data}: {args.trials} trial(s), "
            f"{args.workers} worker(s), study {cfg.study_name!r} in {storage}"
        )
    study = run_study(cfg, n_trials=args.trials, workers=args.workers)
    summary = best_summary(study, cfg)
    export_best(summary, out)
    print(json.dumps({k: summary[k] for k in ("params", "value", "fold_mae")}, indent=2))
    print(
        f"{summary['n_trials']} trials in the study ({summary['n_complete']} complete, "
        f"{summary['n_pruned']} pruned); best {cfg.aggregate} CV MAE (normalised) "
        f"{summary['value']:.5f} -> {out}"
    )
    print(f"train it: vsensor train --data {args.data} --params {out} --out model.pt")
    print(f"inspect:  {dashboard_hint(storage)}")
    return 0
