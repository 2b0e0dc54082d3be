"""Reproduce the paper's section 3 end to end: datasets, Models 1-2, the multibody sensor, report.

Stages (each prints a progress line):

1. generate Datasets 1-3 (:func:`vsensor_env.datasets.generate`), cached under ``DIR/datasets``;
2. train Model 1 on Dataset 1 and Model 2 on Dataset 2 with the paper's Table 4
   hyperparameters (5-frame MLPs), or with tuned ones;
3. train our zoo models (1-D CNN and GRU over longer windows) on a Dataset 2 of the wider
   randomised motion law (same length, cameras and noise), reading points that the camera
   self-calibration has mapped into the mechanism frame;
4. run the multibody virtual sensor (the paper's, and ours with self-calibration) and our
   shipped learned sensor (``structured``, loaded, not trained: the "Ours" row) on Dataset 3;
5. evaluate everything on the same Dataset 3 frames and write ``report.md``, ``report.json``,
   ``predictions.npz`` and the paper's figures as PNGs;
6. score the trained sensors and multibody-cal on the quick scenario suite of
   :mod:`vsensor_env.apps.benchmark` (``DIR/benchmark``; the smoke profile uses its two-scenario
   suite) and add that short leaderboard to the report.

Profiles: ``smoke`` (seconds, for tests), ``quick`` (a few minutes on 2 cores) and ``full`` (the
paper's scale: 3000 s training datasets, up to 1000 epochs with patience 50).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env._files import file_label, path_inside, replace_on_success
from vsensor_env.datasets.format import dataset_frame_rate, dataset_mechanism
from vsensor_env.evaluation.metrics import (
    FORCE_NAMES,
    PAPER_TABLE6_RMSE,
    common_finite_mask,
    force_metrics,
    metrics_table,
    paper_ratio,
)
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.sensors.multibody import DEFAULT_CUTOFF_HZ
from vsensor_env.sensors.pipeline import SensorPipeline
from vsensor_env.sensors.registry import make_sensor, sensor_from_regressor
from vsensor_env.sensors.training import train_sensor

__all__ = [
    "PAPER_MODELS",
    "PROFILES",
    "EstimatorResult",
    "Profile",
    "ZooSpec",
    "load_or_generate",
    "read_tuned",
    "render_markdown",
    "reproduce",
    "summarise",
]


@dataclass(frozen=True)
class ZooSpec:
    """One extra learned sensor of the comparison: label, zoo model, window [frames] (the
    burn-in for ``mode="carry"``), its parameters, the preprocessing (``"self-calibrate"`` or
    ``"none"``), how it trains and runs (``"window"``: on overlapping windows; ``"carry"``: a
    recurrent model on whole runs with a carried state), an epoch limit of its own and the
    motion law of the Dataset 2 it trains on (``training_law``: ``"randomised"``, our wider
    law, or ``"paper"``; Model 1 and Model 2 always use the paper's)."""

    label: str
    model: str
    window: int
    params: dict[str, Any] = field(default_factory=dict)
    preprocess: str = "self-calibrate"
    mode: str = "window"
    max_epochs: int | None = None
    training_law: str = "randomised"


@dataclass(frozen=True)
class Profile:
    """Sizes of one reproduction run.

    ``train_seconds``: length [s] of Datasets 1 and 2; ``test_seconds``: Dataset 3 (None: the
    generator's default, the paper's 15 s scenario). ``max_epochs``/``patience`` apply to every
    model; ``zoo_max_epochs`` caps the CNN and GRU separately (they cost more per epoch).
    ``time_budget_s`` [s] caps each model's training time: training stops after the epoch that
    crosses it and keeps the best validation epoch, as early stopping does.
    """

    name: str
    train_seconds: float
    test_seconds: float | None
    max_epochs: int
    patience: int
    zoo_max_epochs: int
    zoo: tuple[ZooSpec, ...]
    workers: int = 1
    time_budget_s: float | None = None


_CNN = {
    "n_layers": 3,
    "n_neurons": 48,
    "kernel_size": 5,
    "optimizer": "Adam",
    "lr": 2e-3,
    "batch_size": 256,
}
_GRU = {"n_layers": 1, "n_neurons": 64, "optimizer": "Adam", "lr": 3e-3, "batch_size": 256}
#: The same GRU trained on whole runs (TBPTT over 30-frame chunks, 30-frame burn-in): every
#: frame is read once per epoch instead of 30 times, about 20x less time per epoch.
_GRU_SEQ = {**_GRU, "burn_in": 30, "tbptt_steps": 30}

PROFILES: dict[str, Profile] = {
    # Tiny: exercises every stage in seconds (tests, CI).
    "smoke": Profile(
        "smoke",
        40.0,
        6.0,
        max_epochs=2,
        patience=2,
        zoo_max_epochs=2,
        zoo=(
            ZooSpec("CNN1D-w15-cal", "cnn1d", 15, {**_CNN, "n_neurons": 16}),
            ZooSpec(
                "GRU-seq-cal", "gru", 15, {**_GRU_SEQ, "n_neurons": 16, "burn_in": 15}, mode="carry"
            ),
        ),
    ),
    # A few minutes on a 2-core laptop. Model 2's large batches make few steps per epoch, so
    # the MLPs get more epochs than the CNN and GRU.
    "quick": Profile(
        "quick",
        300.0,
        None,
        max_epochs=400,
        patience=20,
        zoo_max_epochs=25,
        zoo=(
            ZooSpec("CNN1D-w30-cal", "cnn1d", 30, _CNN),
            ZooSpec("GRU-seq-cal", "gru", 30, _GRU_SEQ, mode="carry", max_epochs=300),
        ),
    ),
    # The paper's scale: 3000 s datasets, 1000 epochs with patience 50, each model also capped
    # in wall time (best validation epoch kept) so that the run fits about 40 min on 2 cores.
    "full": Profile(
        "full",
        3000.0,
        None,
        max_epochs=1000,
        patience=50,
        zoo_max_epochs=1000,
        zoo=(
            ZooSpec("CNN1D-w30-cal", "cnn1d", 30, _CNN),
            ZooSpec("GRU-seq-cal", "gru", 30, _GRU_SEQ, mode="carry"),
        ),
        time_budget_s=540.0,
    ),
}

#: Table 4 preset names of the paper's two models.
#: Our best learned sensor, shipped pretrained: the report's "Ours" row.
OURS = "structured"
PAPER_MODELS = {"Model 1": ("paper-model1", 1), "Model 2": ("paper-model2", 2)}


def _log(msg: str, t0: float) -> None:
    print(f"[reproduce {time.perf_counter() - t0:7.1f} s] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------- datasets
def load_or_generate(
    out_dir: Path,
    dataset: int,
    *,
    seed: int,
    seconds: float | None,
    workers: int,
    log: Callable[[str], None],
    machine: Any = None,
    training_law: str = "paper",
) -> dict[str, Any]:
    """Dataset ``dataset`` from the cache ``out_dir/datasets``, generating it when missing.

    A cached file is reused only when its recorded request (dataset, seed, seconds, machine,
    training law) matches. ``machine`` (a :class:`~vsensor_env.machine.Machine`) generates it
    for that machine instead of the default linkage and camera.
    """
    from vsensor_env import datasets as ds

    cache = out_dir / "datasets"
    cache.mkdir(parents=True, exist_ok=True)
    stem = dataset_stem(dataset, training_law)
    path = cache / f"{stem}.npz"
    key_path = cache / f"{stem}.request.json"
    request: dict[str, Any] = {"dataset": dataset, "seed": seed, "seconds": seconds}
    law: dict[str, Any] = {}
    if training_law != "paper":
        request["training_law"] = law["training_law"] = training_law
    if machine is not None:
        request["machine"] = machine.to_dict()
    name = f"Dataset {dataset}" + (f" ({training_law} law)" if law else "")
    if path.is_file() and key_path.is_file() and json.loads(key_path.read_text()) == request:
        log(f"{name}: cached {path}")
        return ds.load(path)
    log(f"{name}: generating ({seconds or 'default'} s, seed {seed})")
    data = ds.generate(
        dataset, seed=seed, seconds=seconds, mode="points", workers=workers, progress=False,
        machine=machine, **law,
    )  # fmt: skip
    ds.save(path, data)
    key_path.write_text(json.dumps(request))
    return data


def dataset_stem(dataset: int, training_law: str = "paper") -> str:
    """The cache file name (without ``.npz``) of Dataset ``dataset`` with ``training_law``."""
    return f"dataset{dataset}" + ("" if training_law == "paper" else f"-{training_law}")


def _train_job(job: Mapping[str, Any]) -> dict[str, Any]:
    """One learned sensor: train it on its cached dataset and save it (a top-level function,
    so worker processes can run it)."""
    import torch

    import zoo
    from vsensor_env.datasets.format import load

    torch.set_num_threads(int(job["threads"]))  # on purpose: one thread per worker
    data = load(Path(job["cache"]) / f"{dataset_stem(job['dataset'], job['training_law'])}.npz")
    regressor = zoo.make(
        job["model"],
        **{**job["params"], "max_epochs": job["max_epochs"], "patience": job["patience"],
           "seed": job["seed"], "threads": job["threads"], "device": job["device"]},
    )  # fmt: skip
    sensor = sensor_from_regressor(
        regressor, preprocess=job["preprocess"], mechanism=dataset_mechanism(data),
        frame_rate=dataset_frame_rate(data), window=job["window"], mode=job["mode"],
        name=job["label"], description=job["description"],
    )  # fmt: skip
    train_sensor(sensor, data, time_budget_s=job["time_budget_s"], source=job["source"],
                 progress=job.get("progress", True))  # fmt: skip
    sensor.machine = job.get("machine")
    sensor.save(Path(job["models"]) / job["file"])
    return dict(sensor.info)


def _run_training_jobs(
    jobs: list[dict[str, Any]], workers: int, log: Callable[[str], None]
) -> list[dict[str, Any]]:
    """Run :func:`_train_job` for every job, in ``workers`` spawned processes (1: inline)."""

    def report(job: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        log(
            f"{job['label']}: {info['epochs']} epochs ({info['stop_reason']}) in "
            f"{info['train_seconds']:.1f} s"
        )

    if workers == 1:
        out = []
        for job in jobs:
            log(f"{job['label']}: training {job['model']} on Dataset {job['dataset']}")
            out.append(_train_job(job))
            report(job, out[-1])
        return out
    from vsensor_env._processes import run_in_processes

    return run_in_processes(
        _train_job, jobs, workers, on_done=lambda i, info: report(jobs[i], info),
        what="training worker", item="job", flag="--workers",
    )  # fmt: skip


#: Training-run settings that the profile decides, dropped from tuned parameters.
_RUN_KEYS = (
    "max_epochs", "patience", "seed", "threads", "device", "verbose", "window", "model",
)  # fmt: skip


#: The key of Model 1 / Model 2 in a tuned-parameters file (:func:`read_tuned`).
_TUNED_KEYS = {"Model 1": "model1", "Model 2": "model2"}


def _paper_params(which: str, tuned: Mapping[str, Any] | None) -> tuple[str, int, dict]:
    """(model, window, params) of Model 1 / Model 2: Table 4, or the tuned ones if given."""
    import zoo

    preset_name, _ = PAPER_MODELS[which]
    p = zoo.preset(preset_name)
    model, window, params = p["model"], int(p["window"]), dict(p["params"])
    entry = (tuned or {}).get(_TUNED_KEYS[which])
    if entry:
        raw = entry.get("params", entry)
        params.update({k: v for k, v in raw.items() if k not in _RUN_KEYS})
        window = int(entry.get("window", raw.get("window", window)))
        model = entry.get("model", model)
    return model, window, params


def read_tuned(path: str | Path) -> dict[str, Any]:
    """Tuned hyperparameters for Models 1 and 2 from a JSON file.

    Accepted: ``{"model1": ENTRY, "model2": ENTRY}`` (either may be missing), or one ENTRY
    alone, which is taken as Model 2's (it is the model trained on Dataset 2, what
    ``vsensor tune --data ds2.npz`` tunes). ENTRY is a plain params dict, or an export of
    ``vsensor tune`` / a ``zoo.preset``: ``{"model", "window", "params": {...}}``. Epoch limits,
    patience and seeds in it are ignored: the profile sets them.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"tuned parameters file {str(p)!r} does not exist")
    from vsensor_env._files import parse_nested, read_text_file

    try:
        data = parse_nested(
            json.loads, read_text_file(p, what="tuned parameters file"), source=str(p)
        )
    except json.JSONDecodeError as exc:
        raise ValueError(f"tuned parameters file {str(p)!r} is not valid JSON: {exc}") from None
    if not isinstance(data, dict) or not data:
        raise ValueError(f"{str(p)!r} must hold a non-empty JSON object of hyperparameters")
    keys = set(_TUNED_KEYS.values())
    tuned = (
        {k: data[k] for k in sorted(keys) if k in data} if keys & set(data) else {"model2": data}
    )
    for key, entry in tuned.items():  # checked now, not after the datasets are generated
        if not isinstance(entry, dict):
            raise ValueError(
                f"{str(p)!r}: {key!r} is {type(entry).__name__} {entry!r:.40}; expected a JSON "
                'object of hyperparameters, or {"model", "window", "params": {...}}'
            )
        if not isinstance(entry.get("params", {}), dict):
            raise ValueError(f'{str(p)!r}: {key!r}\'s "params" must be a JSON object')
        _paper_params(next(m for m, k in _TUNED_KEYS.items() if k == key), tuned)
    return tuned


# ---------------------------------------------------------------------- main entry
@dataclass
class EstimatorResult:
    label: str
    description: str
    trained_on: str | None
    window: int | None
    predictions: np.ndarray
    settings: dict[str, Any] = field(default_factory=dict)
    train_seconds: float | None = None
    metrics: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class _Run:
    """One reproduction's checked settings: where it writes, its sizes, seed and training."""

    out: Path
    prof: Profile
    seed: int
    tuned: Mapping[str, Any] | None
    threads: int
    device: str
    cutoff_hz: float
    jobs: int
    machine: Any
    progress: bool


def reproduce(
    out_dir: str | Path,
    *,
    profile: str | Profile = "quick",
    seed: int = 0,
    tuned: Mapping[str, Any] | None = None,
    threads: int | None = None,
    device: str = "cpu",
    max_epochs: int | None = None,
    time_budget_s: float | None = None,
    cutoff_hz: float = DEFAULT_CUTOFF_HZ,
    plots: bool = True,
    jobs: int = 1,
    machine: Any = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the whole reproduction into ``out_dir``; returns the report dict (also saved).

    ``jobs`` learned sensors train at once, each in its own process with ``threads`` torch
    threads (the 2-core default machine: ``jobs=2``), on ``device`` (``"cpu"``, ``"cuda"``,
    ...: :func:`zoo.base.resolve_device`). ``machine`` (a
    :class:`~vsensor_env.machine.Machine`) runs the paper's protocol on that machine's linkage
    and camera; the paper's numbers are then only loosely comparable. ``progress``: a line
    per stage and each training's epoch bar on stderr (``vsensor reproduce --quiet``: none).
    """
    t0 = time.perf_counter()
    prof = _profile_in_force(profile, time_budget_s, max_epochs)
    _check_jobs(jobs)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        if progress:
            _log(msg, t0)

    run = _Run(
        out=out, prof=prof, seed=seed, tuned=tuned, threads=_torch_threads(threads),
        device=device, cutoff_hz=cutoff_hz, jobs=jobs, machine=machine, progress=progress,
    )  # fmt: skip
    log(f"profile {prof.name!r}, seed {seed}, torch threads {run.threads}, output {out}")
    timings: dict[str, float] = {}
    t = time.perf_counter()
    data = _datasets(run, log)
    timings["datasets_s"] = time.perf_counter() - t
    test = data[3]
    mech, fs = dataset_mechanism(test), dataset_frame_rate(test)
    estimators = _trained_estimators(run, test, log, timings)
    estimators += _multibody_estimators(mech, fs, test, cutoff_hz)
    estimators.append(_ours(mech, fs, test))
    log("evaluating on Dataset 3")
    mask, results = _evaluate(test, estimators)
    findings = summarise(results)
    timings["total_s"] = time.perf_counter() - t0
    _save_predictions(out, test, mask, estimators)
    figures = _figures(out, data, estimators, mask, results) if plots else []
    trained = [out / e.settings["sensor_file"] for e in estimators if "sensor_file" in e.settings]
    suite = "smoke" if prof.name == "smoke" else "quick"
    leaderboard = _leaderboard(out, trained, suite, plots, log, machine)
    report = _report(run, test, mask, estimators, findings, figures, leaderboard, timings)
    _write_report(out, report)
    log(f"done in {timings['total_s']:.1f} s: {out / 'report.md'}")
    return report


def _profile_in_force(
    profile: str | Profile, time_budget_s: float | None, max_epochs: int | None
) -> Profile:
    """The run's sizes: the named (or given) profile with the time budget [s] and epoch cap."""
    if isinstance(profile, str) and profile not in PROFILES:
        raise ValueError(f"profile={profile!r} must be one of {sorted(PROFILES)}")
    prof = PROFILES[profile] if isinstance(profile, str) else profile
    if time_budget_s is not None:
        if not time_budget_s > 0:
            raise ValueError(f"time_budget_s={time_budget_s!r} must be positive (seconds)")
        prof = replace(prof, time_budget_s=float(time_budget_s))
    if max_epochs is not None:
        prof = replace(
            prof,
            max_epochs=int(max_epochs),
            zoo_max_epochs=min(prof.zoo_max_epochs, int(max_epochs)),
        )
    return prof


def _check_jobs(jobs: Any) -> None:
    """Refuse a count of training processes that is not a positive integer."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs={jobs!r} must be a positive integer (training processes)")


def _torch_threads(threads: int | None) -> int:
    """The torch threads of this process (None: 1), checked and set."""
    import torch

    # One thread by default: these small networks are call-overhead bound, and on a shared
    # 2-core machine two torch threads measured 10-20x slower per step than one.
    n_threads = 1 if threads is None else int(threads)
    if n_threads < 1:
        raise ValueError(f"threads={threads!r} must be at least 1")
    torch.set_num_threads(n_threads)  # on purpose: 2-core CI and shared machines
    return n_threads


def _datasets(run: _Run, log: Callable[[str], None]) -> dict[int, dict[str, Any]]:
    """Datasets 1-3 of the paper's law, and Dataset 2 of every other law the zoo trains on."""
    prof = run.prof
    data = {
        k: load_or_generate(
            run.out,
            k,
            seed=run.seed + k - 1,
            seconds=prof.train_seconds if k < 3 else prof.test_seconds,
            workers=prof.workers,
            log=log,
            machine=run.machine,
        )
        for k in (1, 2, 3)
    }
    # Our zoo models train on the wider randomised law (docs/learned.md: better on every
    # scenario at equal training time); Models 1-2 keep the paper's Dataset 2.
    for law in sorted({spec.training_law for spec in prof.zoo} - {"paper"}):
        load_or_generate(
            run.out, 2, seed=run.seed + 1, seconds=prof.train_seconds, workers=prof.workers,
            log=log, machine=run.machine, training_law=law,
        )  # fmt: skip
    return data


def _paper_job(label: str, run: _Run) -> dict[str, Any]:
    """The training job of Model 1 or Model 2: Table 4 (or tuned) on the paper's dataset."""
    model_name, window, params = _paper_params(label, run.tuned)
    k = PAPER_MODELS[label][1]
    return {
        "label": label, "model": model_name, "window": window, "params": params,
        "dataset": k, "training_law": "paper", "source": f"Dataset {k}",
        "preprocess": "none", "mode": "window",
        "max_epochs": run.prof.max_epochs,
        "file": f"{file_label(label.replace(' ', '').lower())}.pt",
        "description": f"paper protocol: {model_name} on Dataset {k}, "
        + ("tuned hyperparameters" if (run.tuned or {}).get(_TUNED_KEYS[label]) else "Table 4"),
    }  # fmt: skip


def _zoo_job(spec: ZooSpec, prof: Profile) -> dict[str, Any]:
    """The training job of one of our zoo sensors, on Dataset 2 of its training law."""
    cal = spec.preprocess == "self-calibrate"
    how = "whole runs (TBPTT)" if spec.mode == "carry" else f"{spec.window}-frame windows"
    source = "Dataset 2" + ("" if spec.training_law == "paper" else f" ({spec.training_law} law)")
    return {
        "label": spec.label, "model": spec.model, "window": spec.window,
        "params": dict(spec.params), "dataset": 2, "training_law": spec.training_law,
        "source": source, "preprocess": spec.preprocess,
        "mode": spec.mode, "max_epochs": spec.max_epochs or prof.zoo_max_epochs,
        "file": f"{file_label(spec.label.lower())}.pt",
        "description": f"ours: {spec.model} on {source}, trained on {how}"
        + (", camera self-calibrated points" if cal else ""),
    }  # fmt: skip


def _job_settings(run: _Run) -> dict[str, Any]:
    """What every training job shares: patience, seed, threads, device, budget and folders."""
    return {"patience": run.prof.patience, "seed": run.seed, "threads": run.threads,
            "device": run.device, "time_budget_s": run.prof.time_budget_s,
            "cache": str(run.out / "datasets"), "progress": run.progress,
            "models": str(run.out / "models"),
            "machine": None if run.machine is None else run.machine.to_dict()}  # fmt: skip


def _trained_estimators(
    run: _Run, test: Mapping[str, Any], log: Callable[[str], None], timings: dict[str, float]
) -> list[EstimatorResult]:
    """Models 1-2 and the zoo sensors, trained, saved, reloaded and run on Dataset 3."""
    models_dir = run.out / "models"
    models_dir.mkdir(parents=True, exist_ok=True)
    # Every learned sensor is one training job; jobs run in `jobs` worker processes (one
    # torch thread each), so the paper-scale run trains its models to patience in about the
    # time one core took for half of them.
    train_jobs = [_paper_job(label, run) for label in ("Model 1", "Model 2")]
    train_jobs += [_zoo_job(spec, run.prof) for spec in run.prof.zoo]
    common = _job_settings(run)
    n_jobs = min(run.jobs, len(train_jobs))
    log(f"training {len(train_jobs)} sensors in {n_jobs} process(es)")
    t = time.perf_counter()
    done = _run_training_jobs([{**j, **common} for j in train_jobs], n_jobs, log)
    timings["training_s"] = time.perf_counter() - t
    estimators = []
    for job, result in zip(train_jobs, done, strict=True):
        sensor = SensorPipeline.load(models_dir / job["file"])
        settings = {
            "model": job["model"], **job["params"], "preprocess": job["preprocess"],
            "mode": job["mode"], "epochs": result["epochs"], "stop_reason": result["stop_reason"],
            "sensor_file": f"models/{job['file']}",
        }  # fmt: skip
        estimators.append(
            EstimatorResult(
                job["label"],
                job["description"],
                job["source"],
                sensor.window,
                sensor.predict_dataset(test),
                settings,
                result["train_seconds"],
            )
        )
    return estimators


def _multibody_estimators(
    mech: FourBarMechanism, fs: float, test: Mapping[str, Any], cutoff_hz: float
) -> list[EstimatorResult]:
    """The paper's multibody sensor and ours with self-calibration, run on Dataset 3."""
    estimators = []
    for label, name, desc in (
        (
            "Multibody",
            "multibody",
            "paper sec. 3.3: crank angle from P1, Butterworth-filtered "
            "derivatives, closed-form inverse dynamics",
        ),
        ("Multibody-cal", "multibody-cal", "ours: the same with the camera self-calibration"),
    ):
        sensor = make_sensor(name, mechanism=mech, frame_rate=fs, cutoff_hz=cutoff_hz)
        t = time.perf_counter()
        pred = sensor.predict_dataset(test)
        estimators.append(
            EstimatorResult(
                label, desc, None, None, pred, sensor.to_dict(), time.perf_counter() - t
            )
        )
    return estimators


def _evaluate(
    test: Mapping[str, Any], estimators: list[EstimatorResult]
) -> tuple[np.ndarray, dict[str, Any]]:
    """Each estimator's force metrics on the Dataset 3 frames where every one of them is finite:
    (that frame mask, the metrics by label); the metrics are also set on each estimator."""
    ref = np.asarray(test["reactions"], dtype=float)
    mask = common_finite_mask(*(e.predictions for e in estimators))
    for e in estimators:
        e.metrics = force_metrics(ref[mask], e.predictions[mask])
    return mask, {e.label: e.metrics for e in estimators}


def _save_predictions(
    out: Path, test: Mapping[str, Any], mask: np.ndarray, estimators: list[EstimatorResult]
) -> None:
    """``predictions.npz``: Dataset 3's time [s], reference forces [N], the mask, each estimate."""
    np.savez_compressed(
        out / "predictions.npz",
        time=np.asarray(test["time"]),
        reference=np.asarray(test["reactions"], dtype=float),
        mask=mask,
        **{e.label: e.predictions for e in estimators},
    )


def _report(
    run: _Run,
    test: Mapping[str, Any],
    mask: np.ndarray,
    estimators: list[EstimatorResult],
    findings: dict[str, Any],
    figures: list[str],
    leaderboard: dict[str, Any],
    timings: dict[str, float],
) -> dict[str, Any]:
    """The report dict (``report.json``): settings, Dataset 3, estimators, findings, timings."""
    return {
        "profile": asdict(run.prof),
        "seed": run.seed,
        "machine": None if run.machine is None else run.machine.to_dict(),
        "threads": run.threads,
        "cutoff_hz": run.cutoff_hz,
        "tuned": dict(run.tuned) if run.tuned else None,
        "test": {
            "frames": int(np.asarray(test["points"]).shape[0]),
            "evaluated_frames": int(mask.sum()),
            "frame_rate_hz": dataset_frame_rate(test),
            "metadata": _jsonable(test.get("metadata", {})),
        },
        "estimators": {
            e.label: {
                "description": e.description,
                "trained_on": e.trained_on,
                "window": e.window,
                "settings": _jsonable(e.settings),
                "seconds": e.train_seconds,
                "metrics": e.metrics,
            }
            for e in estimators
        },
        "paper_table6_rmse": {
            k: dict(zip(FORCE_NAMES, v, strict=True)) for k, v in PAPER_TABLE6_RMSE.items()
        },
        "findings": findings,
        "figures": figures,
        "leaderboard": leaderboard,
        "timings": timings,
        "platform": {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
        },
    }


def _write_report(out: Path, report: Mapping[str, Any]) -> None:
    """``report.json`` and ``report.md`` in ``out``."""
    with replace_on_success(out / "report.json", out / "report.md") as (js, md):
        js.write_text(json.dumps(report, indent=2))  # both whole, or neither
        md.write_text(render_markdown(report))


def _ours(mech: FourBarMechanism, fs: float, test: Mapping[str, Any]) -> EstimatorResult:
    """Our best learned sensor, shipped pretrained (:data:`OURS`): loaded, not trained; on
    another linkage or frame rate its physics head is retargeted (no retraining)."""
    sensor = make_sensor(OURS, mechanism=mech, frame_rate=fs)  # retargeted where needed
    t = time.perf_counter()
    pred = sensor.predict_dataset(test)
    desc = f"ours: the shipped `{OURS}` sensor (loaded, not trained): " + sensor.description
    return EstimatorResult(
        "Ours", desc, sensor.info.get("trained_on") or None, sensor.window, pred,
        {"sensor": OURS, **sensor.to_dict()}, time.perf_counter() - t,
    )  # fmt: skip


def _leaderboard(
    out: Path, files: list[Path], suite: str, plots: bool, log, machine: Any = None
) -> dict[str, Any]:
    """The trained sensors and multibody-cal on a scenario suite (``out/benchmark``), on the
    machine's linkage and camera when there is one."""
    from vsensor_env.apps.benchmark import leaderboard_table, run_benchmark

    # The shipped sensor is built by name, so it is retargeted to a machine's linkage too.
    sensors = [str(f) for f in files] + ["multibody-cal", OURS]
    board = run_benchmark(sensors, out / "benchmark", suite=suite, repeats=1, plots=plots,
                          log=lambda msg: log(f"benchmark: {msg}"), machine=machine)  # fmt: skip
    summary = {k: v["mean_worst_nrmse_pct"] for k, v in board["summary"].items()}
    return {"suite": suite, "file": "benchmark/leaderboard.md", "mean_worst_nrmse_pct": summary,
            "table": leaderboard_table(board)}  # fmt: skip


def summarise(results: Mapping[str, Mapping[str, Mapping[str, float]]]) -> dict[str, Any]:
    """The paper's qualitative claims, checked on our numbers."""
    m1, m2 = results["Model 1"], results["Model 2"]
    beats = {f: m2[f]["rmse"] < m1[f]["rmse"] for f in FORCE_NAMES}
    zoo_labels = [
        k for k in results if k not in ("Model 1", "Model 2") and not k.startswith("Multibody")
    ]
    best_zoo = (
        min(zoo_labels, key=lambda k: results[k]["mean"]["nrmse_pct"]) if zoo_labels else None
    )
    out: dict[str, Any] = {
        "model2_beats_model1": beats,
        "model2_beats_model1_on_all": all(beats.values()),
        "rmse_ratio_model2_over_model1": {f: m2[f]["rmse"] / m1[f]["rmse"] for f in FORCE_NAMES},
        "paper_rmse_ratio_model2_over_model1": dict(zip(FORCE_NAMES, paper_ratio(), strict=True)),
    }
    if "Multibody" in results:
        mb = results["Multibody"]
        out["multibody_r2_minus_model2_r2"] = {f: mb[f]["r2"] - m2[f]["r2"] for f in FORCE_NAMES}
    if best_zoo is not None:
        ratio = {f: results[best_zoo][f]["nrmse_pct"] / m2[f]["nrmse_pct"] for f in FORCE_NAMES}
        out.update(
            best_zoo=best_zoo,
            best_zoo_nrmse_over_model2=ratio,
            best_zoo_at_most_half_of_model2=all(v <= 0.5 for v in ratio.values()),
        )
    return out


def _jsonable(value: Any) -> Any:
    return json.loads(
        json.dumps(value, default=lambda v: v.tolist() if hasattr(v, "tolist") else str(v))
    )


def _figures(
    out: Path,
    data: Mapping[int, Mapping[str, Any]],
    estimators: list[EstimatorResult],
    mask: np.ndarray,
    results: Mapping[str, Any],
) -> list[str]:
    from vsensor_env.evaluation import plots

    files = []
    for k, fig, what in ((1, 6, "training"), (3, 7, "test")):
        d = data[k]
        crank = d.get("crank")
        if crank is None:
            continue
        t = np.asarray(d["time"], dtype=float)
        ep = d.get("episode")
        sel = slice(None) if ep is None else np.asarray(ep) == np.asarray(ep)[0]
        files.append(
            plots.plot_motion_law(
                t[sel],
                np.asarray(crank)[sel, 1],
                out / f"fig{fig}_motion_law_dataset{k}.png",
                title=f"Dataset {k} ({what}) crank speed and its FFT",
            ).name
        )
    t3 = np.asarray(data[3]["time"], dtype=float)[mask]
    ref = np.asarray(data[3]["reactions"], dtype=float)[mask]
    for e in estimators:
        slug = e.label.lower().replace(" ", "")
        files.append(
            plots.plot_force_predictions(
                t3,
                ref,
                e.predictions[mask],
                path_inside(out, f"forces_{file_label(slug)}.png"),
                label=e.label,
                title=f"{e.label} on Dataset 3",
            ).name
        )
    files.append(
        plots.plot_r2_comparison(results, out / "fig10_r2.png", title="R² on Dataset 3").name
    )
    return files


def render_markdown(report: Mapping[str, Any]) -> str:
    """``report.md``: the tables, the comparison with the paper and the findings, in words."""
    results = {k: v["metrics"] for k, v in report["estimators"].items()}
    f = report["findings"]
    prof = report["profile"]
    lines = [
        "# Reproduction of the paper's section 3 (FourBarVision)",
        "",
        f"Profile **{prof['name']}**: Datasets 1-2 of {prof['train_seconds']:g} s, Dataset 3 "
        f"of {report['test']['frames']} frames ({report['test']['evaluated_frames']} evaluated, "
        f"the same frames for every estimator), seed {report['seed']}, "
        f"{report['threads']} torch thread(s), total {report['timings']['total_s']:.0f} s.",
        "",
    ]
    if report.get("machine"):
        lines += [
            f"Machine **{report['machine']['name']}** (`--machine`): the paper's datasets and "
            "protocol on that linkage and camera.",
            "",
        ]
    lines += [
        "## Estimators",
        "",
        "| estimator | what | trained on | window [frames] |",
        "|---|---|---|---:|",
    ]
    for name, e in report["estimators"].items():
        lines.append(
            f"| {name} | {e['description']} | {e['trained_on'] or '-'} | {e['window'] or '-'} |"
        )
    lines += [
        "",
        "## Table 6 layout: RMSE on Dataset 3",
        "",
        metrics_table(results, "rmse", reference=PAPER_TABLE6_RMSE),
        "",
        "The paper's rows are its own mechanism, so compare newtons only loosely; the "
        "normalised error and R² below are the comparable figures.",
        "",
        "## NRMSE (% of each force's peak-to-peak in the reference)",
        "",
        metrics_table(results, "nrmse_pct"),
        "",
        "## R² (paper Figure 10)",
        "",
        metrics_table(results, "r2"),
        "",
        "## MAE",
        "",
        metrics_table(results, "mae"),
        "",
        "## Findings",
        "",
    ]
    beats = f["model2_beats_model1"]
    ratio = f["rmse_ratio_model2_over_model1"]
    pr = f["paper_rmse_ratio_model2_over_model1"]
    lines.append(
        "- Paper: Model 2 beats Model 1 on every force (RMSE ratio Model 2 / Model 1: "
        + ", ".join(f"{k} {pr[k]:.2f}" for k in FORCE_NAMES)
        + "). Here: "
        + (
            "**yes, on all four**"
            if f["model2_beats_model1_on_all"]
            else "**no**, only on " + (", ".join(k for k, v in beats.items() if v) or "none")
        )
        + " (ratio "
        + ", ".join(f"{k} {ratio[k]:.2f}" for k in FORCE_NAMES)
        + ")."
    )
    if "multibody_r2_minus_model2_r2" in f:
        d = f["multibody_r2_minus_model2_r2"]
        better = [k for k in FORCE_NAMES if d[k] > 0]
        lines.append(
            "- Paper: the multibody sensor and Model 2 agree well, both with high R². Here the "
            "multibody sensor's R² minus Model 2's is "
            + ", ".join(f"{k} {d[k]:+.4f}" for k in FORCE_NAMES)
            + f" (multibody better on {', '.join(better) if better else 'no force'})."
        )
    if "best_zoo" in f:
        r = f["best_zoo_nrmse_over_model2"]
        lines.append(
            f"- Goal: the best zoo model ({f['best_zoo']}) at most half of Model 2's NRMSE on "
            "every force: "
            + ("**met**" if f["best_zoo_at_most_half_of_model2"] else "**not met**")
            + " (ratio "
            + ", ".join(f"{k} {r[k]:.2f}" for k in FORCE_NAMES)
            + ")."
        )
    if report.get("leaderboard"):
        board = report["leaderboard"]
        lines += [
            "",
            f"## Beyond Dataset 3: the `{board['suite']}` scenario suite",
            "",
            "Worst-force NRMSE [%] per scenario (`vsensor benchmark`; definitions, latency and "
            f"per-force figures in [{board['file']}]({board['file']})):",
            "",
            board["table"],
        ]
    lines += ["", "## Figures", ""] + [f"![{p}]({p})" for p in report["figures"]]
    return "\n".join(lines) + "\n"
