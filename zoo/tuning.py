"""Hyperparameter search with Optuna (paper sec. 2.4, Table 2).

* Sampler: TPE (Bayesian optimisation; ``n_startup_trials`` random trials first, as in the
  paper), ``constant_liar`` so that parallel workers do not all try the same point.
* Space (:class:`SearchSpace`, defaults = paper Table 2): batch size 16-4096 (log), learning
  rate 1e-6-0.1 (log), layers 1-100, neurons per layer 10-400, optimizer in {SGD, Adam,
  RMSprop, Adadelta, Adagrad}. Every bound can be overridden (``space.replace(...)`` or
  ``--space n_layers=1:3`` on the command line).
* Objective: K-fold (default 3) cross-validated MAE in normalised units, from
  :func:`zoo.cross_validate` (contiguous folds). The fold MAEs are aggregated with
  ``aggregate``:

  - ``"mean"`` (the **default**): the mean fold MAE;
  - ``"mean-std"``: mean minus standard deviation, **what the paper uses**. Minimising it
    rewards configurations whose folds disagree a lot, i.e. unstable ones, which is why it is
    not the default;
  - ``"mean+std"``: a pessimistic score preferring stable configurations.

* Pruning: every epoch reports the fold model's validation loss at step
  ``fold * max_epochs + epoch``; a ``MedianPruner`` stops trials whose loss is worse than the
  median of earlier trials at the same step.
* Storage: any Optuna storage URL (``sqlite:///x.db``, ``postgresql://user@host/db`` for
  several machines) or a file path, which becomes a ``JournalFileBackend`` log (safe for several
  processes on one host). Studies are created with ``load_if_exists``, so re-running resumes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from zoo.base import OPTIMIZER_NAMES, resolve_optimizer

AGGREGATES: dict[str, Callable[[np.ndarray], float]] = {
    "mean": lambda m: float(np.mean(m)),
    "mean-std": lambda m: float(np.mean(m) - np.std(m)),
    "mean+std": lambda m: float(np.mean(m) + np.std(m)),
}
DEFAULT_AGGREGATE = "mean"


def aggregate_folds(fold_mae: Sequence[float], how: str = DEFAULT_AGGREGATE) -> float:
    """Objective value from the fold MAEs (see module docstring)."""
    if how not in AGGREGATES:
        raise ValueError(f"unknown aggregate {how!r}; allowed: {', '.join(AGGREGATES)}")
    return AGGREGATES[how](np.asarray(fold_mae, dtype=np.float64))


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """Bounds of the search (inclusive); defaults are the paper's Table 2."""

    batch_size: tuple[int, int] = (16, 4096)
    lr: tuple[float, float] = (1e-6, 0.1)
    n_layers: tuple[int, int] = (1, 100)
    n_neurons: tuple[int, int] = (10, 400)
    optimizers: tuple[str, ...] = OPTIMIZER_NAMES

    def __post_init__(self) -> None:
        for name in ("batch_size", "n_layers", "n_neurons"):
            lo, hi = getattr(self, name)
            if not (isinstance(lo, int) and isinstance(hi, int) and 1 <= lo <= hi):
                raise ValueError(f"{name} bounds {(lo, hi)!r} must be integers 1 <= low <= high")
        lo, hi = self.lr
        if not (0 < lo <= hi and math.isfinite(hi)):
            raise ValueError(f"lr bounds {(lo, hi)!r} must satisfy 0 < low <= high")
        if not self.optimizers:
            raise ValueError("optimizers must not be empty")
        object.__setattr__(self, "optimizers", tuple(resolve_optimizer(o) for o in self.optimizers))

    @classmethod
    def for_model(cls, model: str) -> SearchSpace:
        """Paper Table 2 for ``mlp``; the same with shallower depth for ``cnn1d`` (1-8 layers)
        and ``gru`` (1-4 layers, 8-256 units), where 100 layers make no sense."""
        if model == "cnn1d":
            return cls(n_layers=(1, 8), n_neurons=(8, 256))
        if model == "gru":
            return cls(n_layers=(1, 4), n_neurons=(8, 256))
        return cls()

    def replace(self, **overrides: Any) -> SearchSpace:
        """A copy with some bounds replaced, e.g. ``replace(n_layers=(1, 3))``."""
        fields = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ValueError(f"unknown search-space field(s) {unknown}; allowed: {sorted(fields)}")
        return dataclasses.replace(self, **{k: tuple(v) for k, v in overrides.items()})

    def with_overrides(self, specs: Sequence[str]) -> SearchSpace:
        """Apply command-line overrides: ``name=low:high`` or ``optimizers=Adam,SGD``."""
        changes: dict[str, Any] = {}
        for spec in specs:
            name, sep, value = spec.partition("=")
            name = name.strip().replace("-", "_")
            if not sep:
                raise ValueError(f"bad --space {spec!r}; use name=low:high or optimizers=A,B")
            if name == "optimizers":
                changes[name] = tuple(v.strip() for v in value.split(",") if v.strip())
                continue
            lo, sep, hi = value.partition(":")
            if not sep:
                lo = hi = value  # a single value fixes the parameter
            cast = float if name == "lr" else int
            try:
                changes[name] = (cast(lo), cast(hi))
            except ValueError as exc:
                raise ValueError(f"bad --space {spec!r}: {exc}") from exc
        return self.replace(**changes)

    def suggest(self, trial: Any) -> dict[str, Any]:
        """Sample one configuration from an Optuna trial."""
        return {
            "batch_size": trial.suggest_int("batch_size", *self.batch_size, log=True),
            "lr": trial.suggest_float("lr", *self.lr, log=True),
            "n_layers": trial.suggest_int("n_layers", *self.n_layers),
            "n_neurons": trial.suggest_int("n_neurons", *self.n_neurons),
            "optimizer": trial.suggest_categorical("optimizer", list(self.optimizers)),
        }

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) for k, v in dataclasses.asdict(self).items()}


PAPER_SPACE = SearchSpace()


# ---------------------------------------------------------------------------------- storage
def default_storage(out: str | os.PathLike) -> str:
    """The embedded storage used when none is given: a journal file next to ``out``."""
    out = Path(out)
    return str(out.with_name(out.stem + ".optuna-journal.log"))


def rdb_url(url: str) -> str:
    """``postgresql://`` made explicit about its driver: SQLAlchemy >= 2.1 means psycopg 3 by a
    bare ``postgresql://``, while the project installs psycopg2(-binary); use whichever exists."""
    import importlib.util

    scheme, sep, rest = url.partition("://")
    if scheme in ("postgresql", "postgres"):
        driver = "psycopg" if importlib.util.find_spec("psycopg") else "psycopg2"
        return f"postgresql+{driver}://{rest}"
    return url


def make_storage(spec: str) -> Any:
    """An Optuna storage from a URL (RDB) or a file path (journal file)."""
    import optuna
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    if "://" in spec:
        if spec.startswith("sqlite"):
            # sqlite under several processes: wait for locks instead of failing at once
            return optuna.storages.RDBStorage(spec, engine_kwargs={"connect_args": {"timeout": 60}})
        return optuna.storages.RDBStorage(rdb_url(spec), engine_kwargs={"pool_pre_ping": True})
    path = Path(spec)
    path.parent.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(str(path)))


def dashboard_hint(storage: str) -> str:
    return f"optuna-dashboard {storage}   (pip install optuna-dashboard; fourbarvision[dashboard])"


# ---------------------------------------------------------------------------------- objective
def make_objective(
    model: str,
    X: np.ndarray,
    y: np.ndarray,
    space: SearchSpace = PAPER_SPACE,
    k: int = 3,
    aggregate: str = DEFAULT_AGGREGATE,
    fixed_params: dict[str, Any] | None = None,
    seed: int = 0,
    prune: bool = True,
) -> Callable[[Any], float]:
    """The Optuna objective: K-fold CV MAE (normalised) of ``model`` with sampled params."""
    import optuna

    from zoo.models import make, model_class
    from zoo.validation import cross_validate, kfold_indices

    # fail now on bad names or too little data, not once per trial
    model_class(model)
    aggregate_folds([0.0], aggregate)
    kfold_indices(len(X), k)
    fixed = dict(fixed_params or {})

    def objective(trial: optuna.Trial) -> float:
        params = {**space.suggest(trial), **fixed}
        max_epochs = int(params.get("max_epochs", make(model).max_epochs))
        trial.set_user_attr("worker_pid", os.getpid())

        def on_epoch(fold: int, epoch: int, train_loss: float, val_loss: float) -> None:
            if not prune or not math.isfinite(val_loss):
                return
            trial.report(val_loss, fold * max_epochs + epoch)
            if trial.should_prune():
                raise optuna.TrialPruned(f"pruned in fold {fold} at epoch {epoch}")

        maes = cross_validate(
            lambda: make(model, **params), X, y, k=k, seed=seed, on_epoch=on_epoch
        )
        trial.set_user_attr("fold_mae", [float(m) for m in maes])
        trial.set_user_attr("mae_mean", float(maes.mean()))
        trial.set_user_attr("mae_std", float(maes.std()))
        value = aggregate_folds(maes, aggregate)
        return value if math.isfinite(value) else float("nan")  # NaN marks the trial failed

    return objective


# ---------------------------------------------------------------------------------- studies
@dataclasses.dataclass
class TuneConfig:
    """Everything a worker process needs (picklable for ``spawn``)."""

    model: str
    X: np.ndarray
    y: np.ndarray
    storage: str
    study_name: str
    space: SearchSpace = PAPER_SPACE
    k: int = 3
    aggregate: str = DEFAULT_AGGREGATE
    fixed_params: dict[str, Any] = dataclasses.field(default_factory=dict)
    seed: int = 0
    threads: int = 1
    n_startup_trials: int = 10
    prune: bool = True
    verbose: bool = False


def _sampler(cfg: TuneConfig, worker: int, offset: int) -> Any:
    import optuna

    # distinct seeds per worker and per resumed run: no two processes replay the same trials
    return optuna.samplers.TPESampler(
        seed=cfg.seed + 1000 * worker + offset,
        n_startup_trials=cfg.n_startup_trials,
        constant_liar=True,
    )


def _pruner() -> Any:
    import optuna

    return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=10)


def _optimize(cfg: TuneConfig, worker: int, n_trials: int, offset: int) -> None:
    import optuna
    import torch

    torch.set_num_threads(int(cfg.threads))  # on purpose: workers share the host's cores
    if not cfg.verbose:
        optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(
        study_name=cfg.study_name,
        storage=make_storage(cfg.storage),
        sampler=_sampler(cfg, worker, offset),
        pruner=_pruner(),
    )
    objective = make_objective(
        cfg.model,
        cfg.X,
        cfg.y,
        cfg.space,
        cfg.k,
        cfg.aggregate,
        cfg.fixed_params,
        cfg.seed,
        cfg.prune,
    )
    study.optimize(
        objective,
        n_trials=n_trials,
        catch=(ValueError, RuntimeError),  # one bad configuration must not end the search
        show_progress_bar=bool(cfg.verbose) and worker == 0,
    )


def _worker_main(cfg: TuneConfig, worker: int, n_trials: int, offset: int) -> None:
    _optimize(cfg, worker, n_trials, offset)


def run_study(cfg: TuneConfig, n_trials: int, workers: int = 1) -> Any:
    """Run ``n_trials`` more trials (split over ``workers`` processes) and return the study.

    The study is created if missing and resumed otherwise; ``workers > 1`` starts that many
    ``spawn`` processes on this host, each with its own share of the trials.
    """
    import optuna

    if n_trials < 1:
        raise ValueError(f"n_trials={n_trials} must be >= 1")
    if workers < 1:
        raise ValueError(f"workers={workers} must be >= 1")
    if not cfg.verbose:
        optuna.logging.set_verbosity(optuna.logging.WARNING)
    # Create once here: concurrent create_study calls on an RDB race on the unique name.
    study = optuna.create_study(
        study_name=cfg.study_name,
        storage=make_storage(cfg.storage),
        direction="minimize",
        load_if_exists=True,
    )
    offset = len(study.trials)
    shares = [n_trials // workers + (i < n_trials % workers) for i in range(workers)]
    shares = [s for s in shares if s > 0]
    if len(shares) == 1:
        _optimize(cfg, 0, shares[0], offset)
    else:
        ctx = multiprocessing.get_context("spawn")  # fork + torch threads can deadlock
        procs = [
            ctx.Process(target=_worker_main, args=(cfg, i, s, offset), name=f"tune-worker-{i}")
            for i, s in enumerate(shares)
        ]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        failed = [p.name for p in procs if p.exitcode != 0]
        if failed:
            raise RuntimeError(f"tuning worker(s) failed: {', '.join(failed)} (see stderr)")
    return optuna.load_study(study_name=cfg.study_name, storage=make_storage(cfg.storage))


def best_summary(study: Any, cfg: TuneConfig) -> dict[str, Any]:
    """The JSON-able result: best params (ready for ``vsensor train --params``) and context."""
    import optuna

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    if not done:
        states = sorted({t.state.name for t in study.trials})
        raise ValueError(f"study {cfg.study_name!r} has no completed trial yet (states: {states})")
    best = study.best_trial
    return {
        "model": cfg.model,
        "params": {**best.params, **cfg.fixed_params},
        "value": best.value,
        "aggregate": cfg.aggregate,
        "k": cfg.k,
        "fold_mae": best.user_attrs.get("fold_mae"),
        "best_trial": best.number,
        "n_trials": len(study.trials),
        "n_complete": len(done),
        "n_pruned": sum(t.state == optuna.trial.TrialState.PRUNED for t in study.trials),
        "study_name": cfg.study_name,
        "storage": cfg.storage,
        "space": cfg.space.to_dict(),
    }


def export_best(summary: dict[str, Any], path: str | os.PathLike) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2) + "\n")
    return path
