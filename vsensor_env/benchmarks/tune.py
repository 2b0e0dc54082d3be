"""``vsensor perf tune``: what a hyperparameter search costs (paper: 1000 TPE trials, 3-fold CV).

Two parts, either or both:

* ``--data FILE``: the cost of one training epoch for ``--configs`` configurations drawn from
  the search space's prior (Table 2 unless ``--space`` overrides it), each timed for one epoch
  on the first ``--windows`` windows of FILE, as seconds per epoch per 1000 training windows
  (median, p10, p90), and scaled to one fold of FILE (``(k-1)/k`` of its windows, less the 20 %
  held out for early stopping). Several ``--windows`` sizes show that the cost is linear in
  the number of windows.
* ``--study STORAGE`` (repeatable; ``STORAGE@NAME`` picks a study): the per-trial cost of a
  ``vsensor tune`` run from what every trial records (``cpu_s``: CPU seconds, ``epochs`` per
  fold), by state; the projection of a ``--trials``-trial study on 1 and on ``--machines``
  machines (trials are independent, so N workers sharing one PostgreSQL study divide the time
  by N); and the best CV MAE reached within CPU budgets, to compare pruners at equal cost.

CPU seconds of one single-threaded worker are what a dedicated core would take as wall time;
they do not depend on how loaded a shared machine is.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

__all__ = ["main"]

import numpy as np


def _epoch_costs(args: argparse.Namespace) -> dict[str, Any]:
    import optuna
    import torch

    from vsensor_env.datasets import load_windows
    from zoo.models import make
    from zoo.tuning import SearchSpace

    torch.set_num_threads(1)  # one worker = one core
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    X, y, _ = load_windows(args.data, window=5)
    space = SearchSpace.for_model("mlp").with_overrides(args.space)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=args.seed))
    configs = []
    for _ in range(args.configs):
        trial = study.ask()
        configs.append(space.suggest(trial))
        study.tell(trial, 0.0)
    fold_windows = len(X) * (args.k - 1) / args.k * 0.8
    out: dict[str, Any] = {"data": args.data, "windows": len(X), "fold_train_windows": fold_windows}
    print(
        f"one epoch of {args.configs} configurations from the prior, 1 thread; {args.data}: "
        f"{len(X)} windows, one fold trains on {fold_windows:,.0f}"
    )
    for n in args.windows:
        if n > len(X):
            raise ValueError(f"--windows {n} exceeds the {len(X)} windows of {args.data}")
        per_1k = []
        for params in configs:
            model = make("mlp", **params, max_epochs=1, patience=None, val_fraction=0.0)
            t0 = time.process_time()
            model.fit(X[:n], y[:n])
            per_1k.append((time.process_time() - t0) / n * 1000)
        v = np.asarray(per_1k)
        row = {
            "s_per_epoch_per_1k": {
                "median": float(np.median(v)),
                "p10": float(np.percentile(v, 10)),
                "p90": float(np.percentile(v, 90)),
                "mean": float(v.mean()),
            },
            "per_config": per_1k,
        }
        out[f"windows_{n}"] = row
        s = row["s_per_epoch_per_1k"]
        print(
            f"  {n:>7,} windows: s/epoch/1k windows median {s['median']:.3f} "
            f"(p10 {s['p10']:.3f}, p90 {s['p90']:.3f}, mean {s['mean']:.3f}) -> one epoch of a "
            f"fold of this file: median {s['median'] * fold_windows / 1000:.1f} s, "
            f"mean {s['mean'] * fold_windows / 1000:.1f} s"
        )
    out["configs"] = configs
    return out


def _study_costs(spec: str, n_trials: int, machines: list[int]) -> dict[str, Any]:
    import optuna

    from zoo.tuning import make_storage, masked_url, split_study_spec, trial_counts

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage_spec, name = split_study_spec(spec)
    storage = make_storage(storage_spec)
    storage_spec = masked_url(storage_spec)  # what is printed and written from here on
    names = [s.study_name for s in optuna.get_all_study_summaries(storage)]
    if not name:
        if len(names) != 1:
            raise ValueError(f"{storage_spec} holds studies {names}; pick one with STORAGE@NAME")
        name = names[0]
    study = optuna.load_study(study_name=name, storage=storage)
    trials = [t for t in study.get_trials(deepcopy=False) if "cpu_s" in t.user_attrs]
    if not trials:
        raise ValueError(f"study {name!r} has no trial with a recorded cpu_s")
    cpu = np.asarray([t.user_attrs["cpu_s"] for t in trials])
    epochs = np.asarray([sum(t.user_attrs.get("epochs", [])) for t in trials])
    by_state = {}
    for state in sorted({t.state.name for t in trials}):
        sel = [i for i, t in enumerate(trials) if t.state.name == state]
        by_state[state] = {
            "n": len(sel),
            "median_cpu_s": float(np.median(cpu[sel])),
            "median_epochs": float(np.median(epochs[sel])),
        }
    # best CV MAE against the CPU spent so far, trials in the order they finished
    order = sorted(trials, key=lambda t: t.datetime_complete or t.datetime_start)
    spent, best, curve = 0.0, float("inf"), []
    for t in order:
        spent += t.user_attrs["cpu_s"]
        if t.state == optuna.trial.TrialState.COMPLETE and t.value is not None:
            best = min(best, t.value)
        curve.append((spent, best))
    mean = float(cpu.mean())
    result = {
        "study": name,
        "storage": storage_spec,
        "counts": trial_counts(study),
        "pruner": study.get_trials(deepcopy=False)[0].user_attrs.get("pruner"),
        "trials_with_cost": len(trials),
        "median_cpu_s": float(np.median(cpu)),
        "mean_cpu_s": mean,
        "total_cpu_s": float(cpu.sum()),
        "median_epochs": float(np.median(epochs)),
        "by_state": by_state,
        "projection_days": {str(m): n_trials * mean / m / 86400 for m in machines},
        "best_at_cpu_min": {
            str(b): _best_within(curve, b * 60)
            for b in (15, 30, 60, 120, 240)
            if b * 60 <= spent * 1.0001
        },
        "best": best,
        "curve": curve,
    }
    print(f"\nstudy {name!r} in {storage_spec}: {len(trials)} trials with costs")
    for state, row in by_state.items():
        print(
            f"  {state:9s} {row['n']:4d} trials, median {row['median_cpu_s']:8.1f} CPU s, "
            f"{row['median_epochs']:6.0f} epochs"
        )
    print(
        f"  per trial: median {result['median_cpu_s']:.1f} CPU s, mean {mean:.1f} CPU s "
        f"(median {result['median_epochs']:.0f} epochs); total {cpu.sum() / 3600:.2f} CPU h"
    )
    proj = ", ".join(f"{m} machine(s) {d:.1f} days" for m, d in result["projection_days"].items())
    print(f"  {n_trials} trials at this mean cost, one single-threaded worker per machine: {proj}")
    budgets = ", ".join(f"{b} min {v:.5f}" for b, v in result["best_at_cpu_min"].items())
    print(f"  best CV MAE within CPU budgets: {budgets}; at the end {best:.5f}")
    return result


def _best_within(curve: list[tuple[float, float]], budget_s: float) -> float:
    """The best CV MAE a study had reached within ``budget_s`` CPU seconds (inf: none yet)."""
    return min((v for s, v in curve if s <= budget_s), default=float("inf"))


def build_parser() -> argparse.ArgumentParser:
    from vsensor_env.commands._io import add_figures_out_argument

    parser = argparse.ArgumentParser(prog="vsensor perf tune", description=__doc__)
    parser.add_argument("--data", default=None, help="dataset for the epoch-cost part")
    parser.add_argument("--configs", type=int, default=30, help="prior draws (default: 30)")
    parser.add_argument(
        "--windows",
        type=lambda s: [int(v) for v in s.split(",")],
        default=[2400],
        help="training windows per timed epoch, comma-separated (default: 2400)",
    )
    parser.add_argument("--space", action="append", default=[], help="as in vsensor tune")
    parser.add_argument("--k", type=int, default=3, help="folds (default: 3)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--study", action="append", default=[], help="STORAGE or STORAGE@NAME")
    parser.add_argument("--trials", type=int, default=1000, help="study size to project")
    parser.add_argument(
        "--machines",
        type=lambda s: [int(v) for v in s.split(",")],
        default=[1, 4, 16],
        help="machines sharing one study, comma-separated (default: 1,4,16)",
    )
    add_figures_out_argument(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    from vsensor_env.commands._io import parse_figures_args, write_figures

    args = parse_figures_args(build_parser(), argv)
    if not args.data and not args.study:
        raise ValueError("give --data FILE (epoch costs) and/or --study STORAGE (trial costs)")
    results: dict[str, Any] = {}
    if args.data:
        results["epochs"] = _epoch_costs(args)
    results["studies"] = [_study_costs(s, args.trials, args.machines) for s in args.study]
    if len(results["studies"]) > 1:
        common = min(r["total_cpu_s"] for r in results["studies"])
        print(f"\nbest CV MAE within the common CPU budget ({common / 60:.0f} min):")
        for r in results["studies"]:
            best = _best_within(r["curve"], common)
            r["best_at_common_budget"] = best
            print(f"  {r['storage']} ({r['pruner'] or 'pruner not recorded'}): {best:.5f}")
    if args.out:
        write_figures(args.out, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
