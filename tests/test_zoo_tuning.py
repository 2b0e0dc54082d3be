"""Optuna search: resumable storage, bounds, aggregation, pruning, and the train/tune CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import optuna
import pytest
import torch
from real_data import real_windows

import zoo
from vsensor_env.commands import train as train_cmd
from vsensor_env.commands import tune as tune_cmd
from vsensor_env.sensors import SensorPipeline
from zoo.tuning import SearchSpace, TuneConfig, aggregate_folds, best_summary, run_study

torch.set_num_threads(1)

# CI-sized bounds: the search machinery is what is tested, not the paper's 1000-epoch budget
TINY = SearchSpace(batch_size=(32, 128), lr=(1e-3, 1e-2), n_layers=(1, 2), n_neurons=(8, 24))
FIXED = {"max_epochs": 4, "patience": 4, "threads": 1}


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    return real_windows(700, window=5, n_episodes=1, seed=4)


def _cfg(data, storage: str, **kw) -> TuneConfig:
    X, y = data
    args = {"space": TINY, "fixed_params": FIXED, "n_startup_trials": 2, "study_name": "t"}
    return TuneConfig(model="mlp", X=X, y=y, storage=storage, **{**args, **kw})


def test_search_runs_and_resumes_from_its_storage(data, tmp_path: Path) -> None:
    storage = str(tmp_path / "study.optuna-journal.log")
    study = run_study(_cfg(data, storage), n_trials=3)
    assert len(study.trials) == 3
    # a new process would see the same file: load it from scratch and continue
    study = run_study(_cfg(data, storage), n_trials=2)
    assert len(study.trials) == 5
    assert len({t.number for t in study.trials}) == 5
    summary = best_summary(study, _cfg(data, storage))
    assert summary["n_trials"] == 5 and summary["aggregate"] == "mean"
    for t in study.trials:
        if t.state == optuna.trial.TrialState.COMPLETE:
            p = t.params
            assert 32 <= p["batch_size"] <= 128 and 1e-3 <= p["lr"] <= 1e-2
            assert 1 <= p["n_layers"] <= 2 and 8 <= p["n_neurons"] <= 24
            assert len(t.user_attrs["fold_mae"]) == 3
            assert t.value == pytest.approx(np.mean(t.user_attrs["fold_mae"]))
            # per-epoch validation losses were reported for the pruner: 3 folds x <= 4 epochs
            assert set(t.intermediate_values) <= {f * 4 + e for f in range(3) for e in range(4)}
            assert {0, 4, 8} <= set(t.intermediate_values)


def test_sqlite_url_storage_also_resumes(data, tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'study.db'}"
    run_study(_cfg(data, url, aggregate="mean-std"), n_trials=1)
    study = run_study(_cfg(data, url, aggregate="mean-std"), n_trials=1)
    assert len(study.trials) == 2
    t = study.best_trial
    m = t.user_attrs["fold_mae"]
    assert t.value == pytest.approx(np.mean(m) - np.std(m))  # the paper's aggregation


def test_hopeless_trial_is_pruned_by_the_median_pruner(data, tmp_path: Path) -> None:
    storage = str(tmp_path / "prune.log")
    cfg = _cfg(
        data,
        storage,
        fixed_params={"max_epochs": 14, "patience": 14, "threads": 1},
        pruner="median",
    )
    study = optuna.create_study(study_name="t", storage=zoo.tuning.make_storage(storage))
    good = {"batch_size": 32, "lr": 1e-2, "n_layers": 2, "n_neurons": 24, "optimizer": "Adam"}
    for _ in range(5):  # the MedianPruner's startup trials
        study.enqueue_trial(good)
    study.enqueue_trial({**good, "lr": 1e-3, "optimizer": "SGD", "batch_size": 128})
    study = run_study(cfg, n_trials=6)
    states = [t.state for t in study.trials]
    assert states[:5] == [optuna.trial.TrialState.COMPLETE] * 5
    assert states[5] == optuna.trial.TrialState.PRUNED
    # pruned after the warm-up (10 steps), in the first fold
    assert 10 <= max(study.trials[5].intermediate_values) < 14


def test_successive_halving_prunes_on_fold_0_and_completes_the_full_protocol(
    data, tmp_path: Path
) -> None:
    storage = str(tmp_path / "sha.log")
    cfg = _cfg(data, storage, fixed_params={"max_epochs": 14, "patience": 14}, pruner="sha")
    study = optuna.create_study(study_name="t", storage=zoo.tuning.make_storage(storage))
    good = {"batch_size": 32, "lr": 1e-2, "n_layers": 2, "n_neurons": 24, "optimizer": "Adam"}
    study.enqueue_trial(good)
    study.enqueue_trial({**good, "lr": 1e-3, "optimizer": "SGD", "batch_size": 128})
    study = run_study(cfg, n_trials=2)
    first, bad = study.trials
    # the first trial has no competitor: it runs all 3 folds, its value is the full CV MAE
    assert first.state == optuna.trial.TrialState.COMPLETE
    assert first.user_attrs["epochs"] == [14, 14, 14]
    assert first.value == pytest.approx(np.mean(first.user_attrs["fold_mae"]))
    # only fold 0 is reported, as its best validation loss so far (non-increasing)
    steps = sorted(first.intermediate_values)
    assert steps == list(range(14))
    values = [first.intermediate_values[s] for s in steps]
    assert values == sorted(values, reverse=True)
    # the slow SGD trial is worse at the first rung (epoch index 10): pruned there, in fold 0
    assert bad.state == optuna.trial.TrialState.PRUNED
    assert max(bad.intermediate_values) == 10 and bad.user_attrs["epochs"] == [11, 0, 0]
    summary = best_summary(study, cfg)
    assert (summary["n_complete"], summary["n_pruned"], summary["pruner"]) == (1, 1, "sha")


def test_space_overrides_and_errors() -> None:
    s = SearchSpace().with_overrides(["n_layers=1:3", "lr=1e-4:1e-3", "optimizers=adam,sgd"])
    assert s.n_layers == (1, 3) and s.lr == (1e-4, 1e-3) and s.optimizers == ("Adam", "SGD")
    assert s.batch_size == (16, 4096) and s.n_neurons == (10, 400)  # paper Table 2
    assert SearchSpace().with_overrides(["n_neurons=32"]).n_neurons == (32, 32)
    with pytest.raises(ValueError, match="n_layers bounds"):
        SearchSpace(n_layers=(5, 2))
    with pytest.raises(ValueError, match=r"unknown search-space field\(s\) \['depth'\]"):
        SearchSpace().with_overrides(["depth=1:2"])
    with pytest.raises(ValueError, match="unknown optimizer 'lion'"):
        SearchSpace().with_overrides(["optimizers=Adam,lion"])
    with pytest.raises(ValueError, match="unknown aggregate 'median'"):
        aggregate_folds([0.1, 0.2], "median")
    assert aggregate_folds([0.1, 0.3], "mean+std") == pytest.approx(0.3)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vsensor")
    sub = parser.add_subparsers(dest="command")
    tune_cmd.add_parser(sub)
    train_cmd.add_parser(sub)
    return parser


def test_cli_tune_then_train_from_best_json(data, tmp_path: Path, capsys) -> None:
    X, y = data
    windows = tmp_path / "win.npz"
    np.savez(windows, X=X, y=y)
    out = tmp_path / "best.json"
    tune = [
        "tune", "--data", str(windows), "--trials", "2", "--out", str(out), "--quiet",
        "--space", "n_layers=1:2", "--space", "n_neurons=8:16", "--space", "batch_size=32:64",
        "--max-epochs", "3", "--patience", "3", "--startup-trials", "2",
    ]  # fmt: skip
    args = _parser().parse_args(tune)
    assert tune_cmd.run(args) == 0
    printed = capsys.readouterr().out
    assert f"optuna-dashboard {tmp_path / 'best.optuna-journal.log'}" in printed
    best = json.loads(out.read_text())
    assert best["model"] == "mlp" and best["n_trials"] == 2 and best["params"]["max_epochs"] == 3
    assert tune_cmd.run(_parser().parse_args(tune)) == 0  # resumes the same study
    assert json.loads(out.read_text())["n_trials"] == 4
    other = [*tune, "--study-name", "other", "--trials", "1"]  # another study: --force
    with pytest.raises(ValueError, match="holds the result of another study.*--force"):
        tune_cmd.run(_parser().parse_args(other))
    assert json.loads(out.read_text())["n_trials"] == 4
    assert tune_cmd.run(_parser().parse_args([*other, "--force"])) == 0
    assert json.loads(out.read_text())["study_name"] == "other"

    best = json.loads(out.read_text())
    model_path = tmp_path / "model.pt"
    train = ["train", "--data", str(windows), "--params", str(out), "--out", str(model_path)]
    assert train_cmd.run(_parser().parse_args([*train, "--quiet", "--test-fraction", "0.2"])) == 0
    model = SensorPipeline.load(model_path).estimator.regressor  # a sensor file
    assert {k: model.get_params()[k] for k in best["params"]} == best["params"]
    assert "test (" in capsys.readouterr().out


def test_cli_train_paper_preset_and_overrides(data, tmp_path: Path) -> None:
    X, y = data
    windows = tmp_path / "win.npz"
    np.savez(windows, X=X, y=y)
    out = tmp_path / "m1.pt"
    argv = [
        "train", "--data", str(windows), "--preset", "paper-model1", "--set", "n_neurons=12",
        "--max-epochs", "2", "--threads", "1", "--quiet", "--out", str(out),
    ]  # fmt: skip
    assert train_cmd.run(_parser().parse_args(argv)) == 0
    p = SensorPipeline.load(out).estimator.regressor.get_params()
    # Table 4 Model 1, with one override
    assert (p["optimizer"], p["batch_size"], p["lr"], p["n_layers"]) == ("Adadelta", 134, 0.0541, 5)
    assert p["n_neurons"] == 12 and p["max_epochs"] == 2
    bad = _parser().parse_args([*argv[:5], "--model", "gru", "--out", str(out)])
    with pytest.raises(ValueError, match="contradicts"):
        train_cmd.run(bad)
    with pytest.raises(FileNotFoundError):
        train_cmd.run(_parser().parse_args(["train", "--data", "nope.npz", "--out", str(out)]))


def test_bench_tune_reports_the_recorded_trial_costs(data, tmp_path: Path, capsys) -> None:
    from vsensor_env.benchmarks import tune as bench_tune

    storage = str(tmp_path / "study.log")
    study = run_study(_cfg(data, storage, pruner="sha"), n_trials=3)
    out = tmp_path / "costs.json"
    assert bench_tune.main(["--study", storage, "--machines", "1,4", "--json", str(out)]) == 0
    (r,) = json.loads(out.read_text())["studies"]
    cpu = [t.user_attrs["cpu_s"] for t in study.trials]
    assert r["total_cpu_s"] == pytest.approx(sum(cpu)) and r["trials_with_cost"] == 3
    assert r["projection_days"]["4"] == pytest.approx(1000 * np.mean(cpu) / 4 / 86400)
    assert r["best"] == pytest.approx(study.best_value) and r["pruner"] == "sha"
    assert "3 trials with costs" in capsys.readouterr().out
