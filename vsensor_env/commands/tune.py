"""``vsensor tune``: Optuna search of a zoo model's hyperparameters (paper Table 2).

Example::

    vsensor tune --model mlp --data ds2.npz --trials 100 --workers 2 --out runs/best.json
    vsensor tune ... --storage postgresql://user@db-host/optuna   # several machines
    vsensor tune ... --space n_layers=1:3 --space batch_size=16:64 --max-epochs 20  # tiny

Re-running the same command resumes the study (``--trials`` more trials). Without
``--storage`` the study lives in ``<out stem>.optuna-journal.log`` next to ``--out``. The
storage is checked before any work; trials of workers that died (killed, power loss) are
marked failed when a run starts. Ctrl-C stops every worker, records the trials it cut short as
failed and writes the best result so far.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Any

from vsensor_env.commands._io import (
    add_deprecated_alias,
    add_device_argument,
    add_quiet_argument,
    check_device,
)

__all__ = [
    "add_parser",
    "run",
]


def add_parser(sub: argparse._SubParsersAction) -> None:
    from zoo.presets import DEFAULT_PRUNER, PRUNERS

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
    p.add_argument(
        "--pruner",
        default=DEFAULT_PRUNER,
        choices=PRUNERS,
        help=f"sha: successive halving on fold 0; median: Optuna's median pruner; none "
        f"(default: {DEFAULT_PRUNER}; see zoo.tuning)",
    )
    add_deprecated_alias(p, "--no-prune", "--pruner none", dest="pruner", flag=True, const="none")
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="SECONDS",
        help="wall-time cap on the study [s]: no new trial starts after it (default: none)",
    )
    add_deprecated_alias(p, "--timeout", "--time-budget", type=float)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    add_device_argument(p, what="the trials train")
    add_quiet_argument(p)
    p.add_argument(
        "--force", action="store_true",
        help="replace an existing --out written by another study (resuming its own study "
        "updates it without --force)",
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from zoo.models import model_class
    from zoo.tuning import (
        SearchSpace,
        TuneConfig,
        WorkerError,
        check_out_path,
        check_storage,
        default_storage,
        masked_url,
        run_study,
    )

    _log_notes()
    # everything that can be checked cheaply is checked before any work
    model = model_class(args.model).name
    space = SearchSpace.for_model(model).with_overrides(args.space)
    if args.trials < 1 or args.workers < 1:
        raise ValueError(f"--trials {args.trials} and --workers {args.workers} must be >= 1")
    if not Path(args.data).is_file():
        from vsensor_env.datasets.format import missing_data_file

        raise missing_data_file(args.data, "data file")
    out = Path(args.out)
    storage = args.storage or default_storage(out)
    check_out_path(out, storage, data=args.data)
    study_name = args.study_name or f"vsensor-{model}-{Path(args.data).stem}"
    _check_replace(out, study_name, storage, force=args.force)
    for note in check_storage(storage):
        logging.getLogger("zoo.tuning").warning(note)

    from vsensor_env.datasets import load_windows

    X, y, _ = load_windows(args.data, window=args.window)
    cfg = TuneConfig(
        model=model,
        X=X,
        y=y,
        storage=storage,
        study_name=study_name,
        space=space,
        k=args.k,
        aggregate=args.aggregate,
        fixed_params={
            "max_epochs": args.max_epochs,
            "patience": args.patience,
            "device": check_device(args.device),
        },
        seed=args.seed,
        threads=args.threads,
        n_startup_trials=args.startup_trials,
        pruner=args.pruner,
        timeout=args.time_budget,
        verbose=not args.quiet,
    )
    if not args.quiet:
        print(
            f"tuning {model} on {len(X)} windows from {args.data}: {args.trials} trial(s), "
            f"{args.workers} worker(s), pruner {cfg.pruner}, study {cfg.study_name!r} in "
            f"{masked_url(storage)}"
        )
    try:
        study = run_study(cfg, n_trials=args.trials, workers=args.workers)
    except KeyboardInterrupt:
        try:  # keep what was found; the study itself is safe in its storage anyway
            _report(_load(cfg), cfg, args, out, stopped="interrupted")
        except Exception:  # e.g. interrupted before the study existed
            pass
        raise
    except WorkerError as exc:
        _report(exc.study, cfg, args, out, stopped="a worker died")
        print(f"vsensor tune: error: {exc}; re-run the same command to resume", file=sys.stderr)
        return 1
    _report(study, cfg, args, out)
    return 0


def _check_replace(out: Path, study_name: str, storage: str, *, force: bool) -> None:
    """An existing ``--out`` is replaced only by the study that wrote it (a resumed run
    updates its own result) or with ``--force``."""
    import json

    from zoo.tuning import masked_url

    if force or not out.is_file():
        return
    try:
        old = json.loads(out.read_text(encoding="utf-8"))
    except (ValueError, OSError, UnicodeDecodeError):
        old = None
    same = isinstance(old, dict) and (old.get("study_name"), old.get("storage")) == (
        study_name, masked_url(storage))  # fmt: skip
    if not same:
        raise ValueError(
            f"--out {str(out)!r} exists and holds the result of another study (not "
            f"{study_name!r} in {masked_url(storage)!r}); pass --force to replace it"
        )


class _NoteHandler(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        print(f"vsensor tune: note: {record.getMessage()}", file=sys.stderr)


def _log_notes() -> None:
    """Show zoo.tuning's warnings (repairs, trials marked failed) as one-line notes."""
    log = logging.getLogger("zoo.tuning")
    if not any(isinstance(h, _NoteHandler) for h in log.handlers):
        log.addHandler(_NoteHandler())
        log.propagate = False


def _load(cfg: Any) -> Any:
    import optuna

    return optuna.load_study(study_name=cfg.study_name, storage=cfg.open_storage())


def _report(study: Any, cfg: Any, args: argparse.Namespace, out: Path, stopped: str = "") -> None:
    """Export the best trial and print the counts; after a stop, say what is kept."""
    from zoo.tuning import best_summary, dashboard_hint, export_best, masked_url, trial_counts

    counts = trial_counts(study)
    states = ", ".join(f"{n} {state}" for state, n in counts.items() if n or state != "waiting")
    line = f"{sum(counts.values())} trials in the study ({states})"
    if not counts["complete"]:
        where = f"; the study is kept in {masked_url(cfg.storage)}" if stopped else ""
        print(f"{line}; no completed trial yet, {out} not written{where}", file=sys.stderr)
        return
    summary = best_summary(study, cfg, counts=counts)
    export_best(summary, out)
    if stopped:
        print(
            f"{stopped}: {line}; best {cfg.aggregate} CV MAE so far {summary['value']:.5f} -> "
            f"{out}; the study is kept in {masked_url(cfg.storage)}",
            file=sys.stderr,
        )
        return
    print(json.dumps({k: summary[k] for k in ("params", "value", "fold_mae")}, indent=2))
    print(f"{line}; best {cfg.aggregate} CV MAE (normalised) {summary['value']:.5f} -> {out}")
    print(f"train it: vsensor train --data {args.data} --params {out} --out model.pt")
    print(f"inspect:  {dashboard_hint(cfg.storage)}")
