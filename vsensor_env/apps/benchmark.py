"""The scenario benchmark: virtual sensors scored on a fixed, versioned suite of conditions.

One 15 s test (Dataset 3) says little about a sensor that users run on their own motion and
cameras. :func:`run_benchmark` scores sensors on a suite of scenarios, each a dataset generated
from a seed on the one dataset path (:func:`vsensor_env.datasets.simulate_dataset`), and writes:

* ``leaderboard.md``: the worst-force NRMSE per sensor and scenario, the mean last, then the
  streaming latency, the calibration of the reported std (for sensors that give one) and the
  scenario list;
* ``leaderboard.json``: per force NRMSE, RMSE, R² and MAE, the fraction of frames with an
  estimate, the calibration metrics and reliability curves, the per-frame ``update`` latency
  (p50/p99, one core), the suite version and every scenario's full description (what
  :func:`Scenario.generate` needs to regenerate it exactly);
* ``forces_<scenario>.png`` (the best non-reference sensor among those that estimated nearly
  as many frames as any, against the truth) and
  ``reliability_<sensor>.png`` (observed against nominal coverage, all scenarios pooled).

Scenarios are cached under ``DIR/scenarios`` as dataset files and regenerated when their
description (or the suite version) changes.

**Scoring.** Each sensor is scored on the frames after a fixed warm-up of
:data:`WARMUP_FRAMES` frames from the start of each run where it gives an estimate, and the
fraction of those frames with an estimate is reported beside, so that a sensor that gives NaN
through a dropout is not rewarded for skipping it. NRMSE is in % of each force's peak-to-peak
on the frames scored (:func:`vsensor_env.evaluation.force_metrics`); "worst" is the largest of
the four. A sensor made for one frame rate (a trained file) is not applicable to scenarios at
another: those cells are ``n/a``, and its mean is over the scenarios it ran.

**Reference rows**, always added: ``oracle`` (the closed-form reactions of the true crank
state: zero error, checks the pipeline), ``oracle-angle`` (the multibody sensor's
differentiation on the true crank angle: its lag alone), the paper's Model 2
(``paper-model2``, shipped pretrained) and the paper's ``multibody`` sensor.

**Suites** (:data:`SUITE_VERSION` changes whenever a scenario does): ``default`` (all of
:func:`default_scenarios`), ``quick`` (a subset for CI and the README, under 2 minutes on one
core) and a hidden ``smoke`` suite of two short scenarios for tests.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vsensor_env._files import file_label, markdown_cell, path_inside, printable, replace_on_success
from vsensor_env.evaluation.metrics import (
    _json_default,
    reliability_curve,
    score_estimates,
)
from vsensor_env.physics.mechanism import FourBarMechanism
from vsensor_env.physics.motion import (
    REV_PER_S,
    Chirp,
    ConstantSpeed,
    MotionLaw,
    MultiSine,
    PiecewiseLinear,
    Steps,
    law_from_dict,
)
from vsensor_env.uncertainty.specs import Fixed
from vsensor_env.uncertainty.tables import TABLE3, TABLE5, paper_test_kwargs

__all__ = [
    "REFERENCE_SENSORS",
    "SUITES",
    "SUITE_VERSION",
    "WARMUP_FRAMES",
    "Scenario",
    "default_scenarios",
    "leaderboard_table",
    "render_leaderboard",
    "run_benchmark",
    "suite_scenarios",
]

#: Version of the scenario suites; bumped whenever a scenario's definition changes (2: the
#: edge-of-run scenarios, from ``start-rest`` on).
SUITE_VERSION = 2
#: Frames from the start of each run that no sensor is scored on.
WARMUP_FRAMES = 30
#: Public suites (``smoke`` is a hidden one for tests).
SUITES = ("default", "quick")
#: Rows every leaderboard has, after the sensors asked for.
REFERENCE_SENSORS = ("oracle", "oracle-angle", "paper-model2", "multibody")
#: Scenarios of the quick suite (a subset of the default one).
QUICK = ("D3-s0", "steps-fast", "chirp", "cam-1", "dropout")
#: Latency runs per sensor (the median of their percentiles).
DEFAULT_REPEATS = 3


@dataclass(frozen=True)
class Scenario:
    """One benchmark condition: a dataset generated from a seed, and what it tests.

    Arguments are those of :func:`~vsensor_env.datasets.simulate_dataset` (``law`` as its
    ``to_dict()``, ``uncertainty`` as the JSON specs its metadata records), plus ``name``
    (the leaderboard column) and ``title`` (one line: what the scenario changes).
    """

    name: str
    title: str
    law: dict[str, Any]
    seconds: float
    seed: int = 0
    uncertainty: dict[str, Any] | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    mode: str = "points"
    crank_angle: float = 0.0
    dataset: int = 0
    mechanism: dict[str, Any] | None = None

    @property
    def frame_rate(self) -> float:
        return float(self.env_kwargs.get("frame_rate", 60.0))

    def on_machine(self, machine: Any) -> Scenario:
        """The same condition on a machine's linkage and camera (:mod:`vsensor_env.machine`):
        its env settings first, the scenario's own changes (frame rate, camera model, pixels
        mode options) on top."""
        kwargs = machine.env_kwargs()
        mech = kwargs.pop("mechanism")
        from dataclasses import replace

        return replace(self, env_kwargs={**kwargs, **self.env_kwargs}, mechanism=mech)

    def description(self) -> dict[str, Any]:
        """Everything that defines the scenario, as JSON (the cache key, and what the
        leaderboard records)."""
        desc = {
            "name": self.name,
            "title": self.title,
            "suite_version": SUITE_VERSION,
            "law": self.law,
            "seconds": self.seconds,
            "seed": self.seed,
            "uncertainty": self.uncertainty,
            "env_kwargs": self.env_kwargs,
            "mode": self.mode,
            "crank_angle": self.crank_angle,
            "dataset": self.dataset,
            "mechanism": self.mechanism,
        }
        return json.loads(json.dumps(desc))

    @classmethod
    def from_description(cls, desc: Mapping[str, Any]) -> Scenario:
        """The scenario of a :meth:`description` (as ``leaderboard.json`` records it)."""
        if desc.get("suite_version") != SUITE_VERSION:
            raise ValueError(
                f"scenario {desc.get('name')!r} is from suite version "
                f"{desc.get('suite_version')!r}; this fourbarvision defines version "
                f"{SUITE_VERSION} (its definition still regenerates with Scenario(...))"
            )
        keys = ("name", "title", "law", "seconds", "seed", "uncertainty", "env_kwargs", "mode",
                "crank_angle", "dataset")  # fmt: skip
        return cls(**{k: desc[k] for k in keys}, mechanism=desc.get("mechanism"))

    def generate(self) -> dict[str, Any]:
        """The scenario's dataset (the same arrays every time: a test checks it)."""
        from vsensor_env.datasets.generation import simulate_dataset

        return simulate_dataset(
            law_from_dict(self.law),
            seconds=self.seconds,
            mechanism=self.mechanism,
            uncertainty=self.uncertainty,
            env_kwargs=self.env_kwargs,
            seed=self.seed,
            mode=self.mode,
            crank_angle=self.crank_angle,
            dataset=self.dataset,
            description=f"benchmark scenario {self.name}: {self.title}",
        )


def _scenario(name: str, title: str, law: MotionLaw, seconds: float, *, uncertainty=None,
              **kwargs: Any) -> Scenario:  # fmt: skip
    from vsensor_env.datasets.generation import uncertainty_json

    unc = paper_test_kwargs() if uncertainty is None else uncertainty
    return Scenario(name, title, law.to_dict(), float(seconds), uncertainty=uncertainty_json(unc),
                    **kwargs)  # fmt: skip


def _start_angle(seed: int) -> float:
    """A seeded crank angle [rad] at t = 0 (seed 0: 0, Dataset 3's own start)."""
    if seed == 0:
        return 0.0
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xA4613]))
    return float(rng.uniform(0.0, 2.0 * math.pi))


def default_scenarios() -> list[Scenario]:
    """The default suite, version :data:`SUITE_VERSION` (names are the leaderboard columns).

    Unless said otherwise a scenario is the paper's test condition: the ``Steps`` law (15 s),
    the Table 5 camera pose and crank-length error, 2 px Gaussian centroid noise per frame,
    60 fps, the orthographic camera, points mode; each scenario changes one thing.
    """
    rev = REV_PER_S
    steps = Steps()
    table5_camera = {k: Fixed(v) for k, v in TABLE5.items()}
    out = [
        _scenario(
            f"D3-s{s}",
            "Dataset 3, the paper's test"
            + (f" (seed {s}: centroid noise, start angle)" if s else " exactly"),
            steps,
            15.0,
            seed=s,
            dataset=3,
            crank_angle=_start_angle(s),
        )  # fmt: skip
        for s in range(5)
    ]
    out += [
        _scenario("steps-fast", "Steps with 0.3 s transitions (3x the acceleration)",
                  Steps(transition=0.3), 12.0),
        _scenario("chirp", "speed chirp 2 +- 0.8 rev/s, 0.1 -> 1.0 Hz over 20 s",
                  Chirp(2.0 * rev, 0.8 * rev, 0.1, 1.0, duration=20.0), 20.0),
        _scenario("const-1rps", "constant 1 rev/s", ConstantSpeed(1.0 * rev), 10.0),
        _scenario("const-3rps", "constant 3 rev/s", ConstantSpeed(3.0 * rev), 10.0),
        _scenario("ramps", "random ramps and holds of 0.3-1.5 s within 0.5-3 rev/s (seed 1): "
                  "jumps in acceleration",
                  PiecewiseLinear.random(1, duration=20.0, min_segment=0.3, max_segment=1.5,
                                         max_acceleration=40.0), 20.0),
    ]  # fmt: skip
    out += [
        _scenario(f"cam-{k}", f"Steps with a fresh Table 3 camera and dL draw (seed {k})",
                  steps, 15.0, seed=k, uncertainty=dict(TABLE3), crank_angle=_start_angle(k))
        for k in range(1, 6)
    ]  # fmt: skip
    out += [
        _scenario("pinhole", "pinhole (perspective) camera at the Table 5 pose", steps, 15.0,
                  env_kwargs={"camera_model": "pinhole"}),
        _scenario(
            "pixels-blur",
            "rendered frames + HSV tracking, 1/120 s exposure (motion blur), 2 grey-level "
            "sensor noise; no added centroid noise",
            steps, 15.0, mode="pixels", env_kwargs={"exposure_s": 1.0 / 120.0, "pixel_noise": 2.0},
            uncertainty={**table5_camera, "centroid": "off"},
        ),
        _scenario("dropout", "marker dropouts: 1 burst/s, 0.1 s mean, one marker lost",
                  steps, 15.0, uncertainty={**paper_test_kwargs(),
                                            "dropout": {"rate_hz": 1.0, "mean_duration_s": 0.1}}),
        _scenario("30fps", "a 30 fps camera", steps, 15.0, env_kwargs={"frame_rate": 30.0}),
        _scenario("120fps", "a 120 fps camera", steps, 15.0, env_kwargs={"frame_rate": 120.0}),
    ]  # fmt: skip
    return out + _edge_scenarios()


def _edge_scenarios() -> list[Scenario]:
    """The edges of a run (issue 22): starts, stops, acceleration corners, fast speed content."""
    rev = REV_PER_S
    # Rest 1 s, up to 2 rev/s in 1 s, 4 s there, down to rest in 1 s, rest 1 s, up again.
    start_rest = PiecewiseLinear(
        (0.0, 1.0, 2.0, 6.0, 7.0, 8.0, 9.0), (0.0, 0.0, 2.0 * rev, 2.0 * rev, 0.0, 0.0, 1.5 * rev)
    )
    # 1 <-> 2.8 rev/s ramps of 20 rad/s^2 between 0.8 s holds: the acceleration jumps by
    # 20 rad/s^2 at every corner.
    low, high = 1.0 * rev, 2.8 * rev
    ramp = (high - low) / 20.0
    times, speeds = [0.0], [low]
    while times[-1] < 12.0:
        level = high if len(times) % 4 == 1 else low
        times += [times[-1] + 0.8, times[-1] + 0.8 + ramp]
        speeds += [speeds[-1], level]
    corners = PiecewiseLinear(tuple(times), tuple(speeds))
    # A cyclic load: each second the speed drops by 0.5 rev/s in 0.1 s and recovers in 0.2 s.
    t_dip, v_dip = [0.0], [2.0 * rev]
    for k in range(10):
        t_dip += [k + 0.5, k + 0.6, k + 0.8]
        v_dip += [2.0 * rev, 1.5 * rev, 2.0 * rev]
    return [
        _scenario("start-rest", "the crank at rest for 1 s, up to 2 rev/s in 1 s, stopped "
                  "after 4 s, at rest 1 s, started again", start_rest, 10.0),
        _scenario("turning-short", "3 s of an already-turning crank (2 rev/s from frame 0): "
                  "the start dominates", ConstantSpeed(2.0 * rev), 3.0, seed=6,
                  crank_angle=_start_angle(6)),
        _scenario("accel-corners", "1 <-> 2.8 rev/s ramps of 20 rad/s² between 0.8 s holds: "
                  "sharp acceleration corners", corners, 12.0),
        _scenario("ripple-2hz", "2 rev/s with a 0.25 rev/s speed ripple at 2 Hz (a motor "
                  "under a cyclic load)", MultiSine(2.0 * rev, (0.25 * rev,), (2.0,), (0.0,)),
                  10.0),
        _scenario("speed-dip", "2 rev/s with a sharp 0.5 rev/s dip each second (0.1 s down, "
                  "0.2 s up)", PiecewiseLinear(tuple(t_dip), tuple(v_dip)), 10.0),
    ]  # fmt: skip


def _smoke_scenarios() -> list[Scenario]:
    spec = {**paper_test_kwargs(), "dropout": {"rate_hz": 2.0, "mean_duration_s": 0.1}}
    return [
        _scenario("D3-4s", "the first 4 s of Dataset 3", Steps(), 4.0, dataset=3),
        _scenario("dropout-4s", "4 s of Steps with marker dropouts", Steps(), 4.0,
                  uncertainty=spec, seed=1),
    ]  # fmt: skip


def suite_scenarios(
    suite: str = "default", *, names: Sequence[str] | None = None
) -> list[Scenario]:
    """The scenarios of ``suite`` (``default``, ``quick``), or only ``names`` of them."""
    if suite == "default":
        scenarios = default_scenarios()
    elif suite == "quick":
        scenarios = [s for s in default_scenarios() if s.name in QUICK]
    elif suite == "smoke":
        scenarios = _smoke_scenarios()
    else:
        raise ValueError(f"suite={suite!r} must be one of {SUITES}")
    if names:
        known = {s.name: s for s in scenarios}
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ValueError(
                f"unknown scenario(s) {unknown} in suite {suite!r}; available: {', '.join(known)}"
            )
        scenarios = [known[n] for n in dict.fromkeys(names)]
    return scenarios


# ------------------------------------------------------------------------------- sensors
@dataclass
class _Entry:
    """A leaderboard row: how to get the sensor for a frame rate, and what it is."""

    label: str
    spec: str
    kind: str
    description: str
    reference: bool
    build: Callable[[float, float], Any]  # (frame rate [Hz], exposure [s]) -> sensor
    frame_rate: float | None  # None: built for any frame rate
    supports_std: bool
    causal: bool


def _resolve(
    specs: Sequence[Any],
    mechanism: FourBarMechanism,
    log: Callable[[str], None] = lambda msg: None,
    *,
    device: str = "cpu",
) -> list[_Entry]:
    """Rows for the requested sensors and the reference ones, checked before any work (a
    reference file made for another linkage is left out, with a note)."""
    from vsensor_env.sensors.pipeline import SensorPipeline
    from vsensor_env.sensors.registry import available_sensors, load_sensor, make_sensor

    buildable = {e.name for e in available_sensors() if e.build is not None}
    rows: list[_Entry] = []
    seen: dict[str, str] = {}
    requested = [(s, False) for s in specs]
    requested += [(r, True) for r in REFERENCE_SENSORS if r not in specs]
    for spec, reference in requested:
        if isinstance(spec, str) and spec in buildable:
            sample = make_sensor(spec, mechanism=mechanism)
            # Built-in sensors are built for each scenario's camera: its frame rate and, for
            # those that model motion blur, its exposure.
            blur = "exposure_s" in sample.estimator.config()

            def build(fps: float, exposure_s: float = 0.0, name: str = spec, blur=blur) -> Any:
                extra = {"exposure_s": exposure_s} if blur and exposure_s else {}
                return make_sensor(name, mechanism=mechanism, frame_rate=fps, **extra)

            label, rate = spec, None
        else:
            try:
                sample = load_sensor(spec, mechanism=mechanism, source="the benchmark's linkage")
                if device != "cpu":  # leave a caller's own sensor object as it is
                    sample.to(device)
            except ValueError as exc:
                if not reference:
                    raise
                log(f"reference {spec} left out: {exc}")
                continue

            def build(fps: float, exposure_s: float = 0.0, sensor: SensorPipeline = sample) -> Any:
                return sensor

            label = spec if isinstance(spec, str) and not os.path.exists(spec) else sample.name
            rate = sample.frame_rate
        if label in seen:
            raise ValueError(
                f"two sensors are both labelled {label!r} ({seen[label]!r} and {str(spec)!r}); "
                "give each file its own name"
            )
        seen[label] = str(spec)
        rows.append(
            _Entry(
                label,
                str(spec) if not isinstance(spec, SensorPipeline) else spec.name,
                sample.kind,
                sample.description,
                reference,
                build,
                rate,
                sample.supports_std,
                sample.causal,
            )  # fmt: skip
        )
    return rows


# ----------------------------------------------------------------------------- scenarios
def _load_or_generate(scenario: Scenario, cache: Path, log: Callable[[str], None]):
    """The scenario's dataset from the cache, or generated (and cached); seconds spent."""
    from vsensor_env import datasets

    path = cache / f"{scenario.name}.npz"
    desc = scenario.description()
    if path.is_file():
        try:
            data = datasets.load(path)
        except ValueError:
            data = None
        if data is not None and data["metadata"].get("benchmark_scenario") == desc:
            return data, 0.0, True
    t0 = time.perf_counter()
    data = scenario.generate()
    seconds = time.perf_counter() - t0
    data["metadata"]["benchmark_scenario"] = desc
    datasets.save(path, data)
    log(f"generated {scenario.name} ({len(data['time'])} frames, {scenario.mode}) in "
        f"{seconds:.1f} s")  # fmt: skip
    return data, seconds, False


def _facts(data: Mapping[str, Any]) -> dict[str, Any]:
    """What a generated scenario turned out to be (not part of its definition)."""
    crank = np.asarray(data["crank"], dtype=float)
    visible = np.asarray(data["visible"], dtype=bool)
    return {
        "frames": int(crank.shape[0]),
        "frame_rate_hz": float(data["metadata"]["frame_rate"]),
        "speed_range_rev_s": [
            float(crank[:, 1].min() / REV_PER_S),
            float(crank[:, 1].max() / REV_PER_S),
        ],  # fmt: skip
        "peak_crank_acceleration_rad_s2": float(np.abs(crank[:, 2]).max()),
        "frames_with_a_lost_marker": float(np.mean(~visible.all(axis=1))),
    }


def run_frames(data: Mapping[str, Any]) -> np.ndarray:
    """Each frame's index within its run (episode) of a dataset."""
    episode = np.asarray(data["episode"])
    return np.arange(episode.size) - np.asarray(data["episode_start"])[episode]


#: A sensor with estimates on a share of frames this much lower is never the scenario's
#: figure, whatever its NRMSE on the frames it did estimate.
FIGURE_SHARE_MARGIN = 0.05


def _estimated_share(res: Mapping[str, Any]) -> float:
    return res["estimated_frames"] / max(res["scored_frames"], 1)


def _shown_before(candidate: tuple[float, float], best: tuple[float, float]) -> bool:
    """Whether ``candidate`` (share of frames estimated, worst NRMSE %) is the better sensor to
    draw than ``best``: more frames first (a sensor that estimates 43 % of the frames does not
    beat one that estimates all of them), then the lower NRMSE."""
    (share, nrmse), (best_share, best_nrmse) = candidate, best
    if abs(share - best_share) > FIGURE_SHARE_MARGIN:
        return share > best_share
    return nrmse < best_nrmse


def _scored_frames(data: Mapping[str, Any]) -> np.ndarray:
    """Frames at least :data:`WARMUP_FRAMES` after the start of their run."""
    return run_frames(data) >= WARMUP_FRAMES


def _cell_result(score: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON part of a :func:`score_estimates` result (its ``candidate_frames`` are the
    benchmark's ``scored_frames``: the frames past the warm-up, with an estimate or not)."""
    out = {k: v for k, v in score.items() if k not in ("mask", "scored_frames", "candidate_frames")}
    out["scored_frames"] = score["candidate_frames"]
    out["estimated_frames"] = score["scored_frames"]
    out["applicable"] = "worst_nrmse_pct" in score
    return out


def _score(entry: _Entry, sensor: Any, data: Mapping[str, Any]) -> dict[str, Any]:
    """Scored after the warm-up (the cell's own keys) and from frame 0 (``from_frame_0``),
    with the one scoring function of ``vsensor evaluate`` and ``vsensor track --truth``."""
    t0 = time.perf_counter()
    if entry.supports_std:
        pred, std = sensor.predict_dataset(data, return_std=True)
    else:
        pred, std = sensor.predict_dataset(data), None
    seconds = time.perf_counter() - t0
    ref = np.asarray(data["reactions"], dtype=float)
    index = run_frames(data)
    names = sensor.mechanism.reaction_names
    warm = score_estimates(
        ref, pred, std, run_frame=index, warmup_frames=WARMUP_FRAMES, names=names
    )
    first = score_estimates(ref, pred, std, run_frame=index, warmup_frames=0, names=names)
    valid = warm["mask"]
    out: dict[str, Any] = {"applicable": True, **_cell_result(warm), "predict_seconds": seconds}
    out["from_frame_0"] = _cell_result(first)
    if valid.sum() < 2:
        out.update(applicable=False, reason="fewer than 2 estimates after the warm-up")
        return out
    if std is not None:
        out["reliability"] = reliability_curve(ref[valid], pred[valid], std[valid], names=names)
        ok0 = first["mask"]
        out["_z"] = np.abs(pred[ok0] - ref[ok0]) / std[ok0]  # pooled from frame 0, not written
    out["_pred"], out["_valid"], out["_std"] = pred, valid, std
    return out


def _latency(entry: _Entry, sensor: Any, data: Mapping[str, Any], repeats: int) -> dict:
    from vsensor_env.benchmarks.sensors import latency_percentiles

    rows = list(np.asarray(data["points"], dtype=float))
    inputs = {k: np.asarray(data[k], dtype=float) for k in sensor.requires}
    figs = latency_percentiles(sensor, rows, repeats, frame_inputs=inputs)
    return {**figs, "frames": len(rows), "repeats": repeats, "frame_rate_hz": sensor.frame_rate}


def _pooled_reliability(z: list[np.ndarray], names: Any) -> dict[str, Any]:
    zz = np.vstack(z)
    return reliability_curve(np.zeros_like(zz), zz, np.ones_like(zz), names=names)


# ------------------------------------------------------------------------------- running
def run_benchmark(
    sensors: Sequence[Any],
    out_dir: str | os.PathLike,
    *,
    suite: str = "default",
    scenarios: Sequence[str] | None = None,
    repeats: int = DEFAULT_REPEATS,
    plots: bool = True,
    threads: int = 1,
    device: str = "cpu",
    command: str | None = None,
    log: Callable[[str], None] | None = None,
    machine: Any = None,
    overwrite: bool = True,
) -> dict[str, Any]:
    """Score ``sensors`` (built-in names, sensor files or :class:`SensorPipeline` objects) and
    the reference rows on a suite; write the leaderboard into ``out_dir`` (module docstring).

    Returns the leaderboard dict (also ``leaderboard.json``). Everything is checked before any
    work: sensor names and files (made for the suite's linkage), suite and scenario names.
    ``machine`` (a :class:`~vsensor_env.machine.Machine`) runs every scenario on that machine's
    linkage and camera, and builds the physics sensors for its mechanism. ``device`` runs
    the learned sensors' batch prediction there (physics sensors are numpy, on the CPU).
    ``overwrite=False``: a leaderboard that another run wrote into ``out_dir`` meanwhile is
    never replaced (that run keeps its leaderboard and figures; this one raises
    :class:`~vsensor_env._files.OutputExistsError`).
    """
    t_start = time.perf_counter()
    say = log or (lambda msg: None)
    if isinstance(repeats, bool) or int(repeats) != repeats or repeats < 1:
        raise ValueError(f"repeats={repeats!r} must be a positive integer")
    if isinstance(threads, bool) or int(threads) != threads or threads < 1:
        raise ValueError(f"threads={threads!r} must be a positive integer")
    chosen = suite_scenarios(suite, names=scenarios)
    mechanism = FourBarMechanism() if machine is None else machine.mechanism
    if machine is not None:
        chosen = [sc.on_machine(machine) for sc in chosen]
    entries = _resolve(list(sensors), mechanism, say, device=device)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a file; give a folder for the leaderboard")
    cache = out / "scenarios"
    cache.mkdir(parents=True, exist_ok=True)

    import torch

    torch.set_num_threads(int(threads))  # on purpose: per-frame latency is measured on one core
    say(f"suite {suite!r} v{SUITE_VERSION}: {len(chosen)} scenarios, {len(entries)} sensors")
    results: dict[str, dict[str, Any]] = {e.label: {} for e in entries}
    latency: dict[str, Any] = {}
    z_pool: dict[str, list[np.ndarray]] = {e.label: [] for e in entries}
    described, timings = [], {"generate_s": {}, "score_s": {}}
    plot_data: dict[str, tuple] = {}
    plot_rank: dict[str, tuple[float, float]] = {}  # (share of frames estimated, NRMSE)
    for scenario in chosen:
        data, gen_s, cached = _load_or_generate(scenario, cache, say)
        timings["generate_s"][scenario.name] = gen_s
        described.append({**scenario.description(), "measured": _facts(data), "cached": cached})
        t0 = time.perf_counter()
        fps = scenario.frame_rate
        for e in entries:
            if e.frame_rate is not None and not math.isclose(e.frame_rate, fps, rel_tol=1e-6):
                results[e.label][scenario.name] = {
                    "applicable": False,
                    "reason": f"made for {e.frame_rate:g} fps, the scenario is at {fps:g} fps",
                }
                continue
            sensor = e.build(fps, float(scenario.env_kwargs.get("exposure_s", 0.0)))
            try:
                res = _score(e, sensor, data)
            except (ValueError, RuntimeError, FloatingPointError, np.linalg.LinAlgError) as exc:
                first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                say(printable(f"warning: {e.label} failed on {scenario.name}: {first}"))
                results[e.label][scenario.name] = {
                    "applicable": False,
                    "reason": f"failed: {first}",
                }
                continue
            if "_z" in res:
                z_pool[e.label].append(res.pop("_z"))
            pred, valid = res.pop("_pred", None), res.pop("_valid", None)
            std = res.pop("_std", None)
            results[e.label][scenario.name] = res
            if pred is not None and not e.reference:
                best = plot_data.get(scenario.name)
                rank = (_estimated_share(res), res["worst_nrmse_pct"])
                if best is None or _shown_before(rank, plot_rank[scenario.name]):
                    plot_rank[scenario.name] = rank
                    truth = (np.asarray(data["time"]), np.asarray(data["reactions"]),
                             _scored_frames(data))  # fmt: skip
                    plot_data[scenario.name] = (
                        e.label, res["worst_nrmse_pct"], pred, valid, std, *truth,
                    )  # fmt: skip
            if e.label not in latency and e.causal and math.isclose(fps, 60.0):
                latency[e.label] = {**_latency(e, sensor, data, repeats), "scenario": scenario.name}
        timings["score_s"][scenario.name] = time.perf_counter() - t0
        say(f"scored {scenario.name} in {timings['score_s'][scenario.name]:.1f} s")

    from vsensor_env import __version__

    report: dict[str, Any] = {
        "format": "fourbarvision-leaderboard",
        "suite": {
            "name": suite,
            "version": SUITE_VERSION,
            "warmup_frames": WARMUP_FRAMES,
            "scenarios": described,
        },
        "command": command,
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "package_version": __version__,
        "platform": {
            "python": platform.python_version(),
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "torch_threads": int(threads),
        },
        "sensors": {},
        "results": results,
        "summary": {},
        "figures": [],
        "timings": timings,
    }
    for e in entries:
        cells = [r for r in results[e.label].values() if r.get("worst_nrmse_pct") is not None]
        calib = [r["calibration"]["mean"] for r in results[e.label].values() if "calibration" in r]
        firsts = [r["from_frame_0"] for r in cells if "from_frame_0" in r]
        calib0 = [r["calibration"]["mean"] for r in firsts if "calibration" in r]
        report["sensors"][e.label] = {
            "spec": e.spec,
            "kind": e.kind,
            "description": e.description,
            "reference": e.reference,
            "frame_rate_hz": e.frame_rate,
            "supports_std": e.supports_std,
            "causal": e.causal,
            "latency_us": latency.get(e.label),
        }
        report["summary"][e.label] = {
            "mean_worst_nrmse_pct": (
                float(np.mean([r["worst_nrmse_pct"] for r in cells])) if cells else None
            ),
            "scenarios_scored": len(cells),
            "scenarios": len(chosen),
            "min_estimate_fraction": (
                float(min(r["estimate_fraction"] for r in cells)) if cells else None
            ),
        }
        summary = report["summary"][e.label]
        scored0 = [r["worst_nrmse_pct"] for r in firsts if "worst_nrmse_pct" in r]
        summary["mean_worst_nrmse_pct_from_frame_0"] = float(np.mean(scored0)) if scored0 else None
        if calib0:
            for k in (1, 2):
                summary[f"mean_coverage_{k}sigma_from_frame_0"] = float(
                    np.mean([c[f"coverage_{k}sigma"] for c in calib0])
                )
        if calib:
            report["summary"][e.label]["mean_coverage_1sigma"] = float(
                np.mean([c["coverage_1sigma"] for c in calib])
            )
            report["summary"][e.label]["mean_coverage_2sigma"] = float(
                np.mean([c["coverage_2sigma"] for c in calib])
            )
            forces = [k for k in cells[0]["metrics"] if k != "mean"]
            report["summary"][e.label]["reliability_pooled"] = _pooled_reliability(
                z_pool[e.label], forces
            )
    figures = _figures(out, chosen, plot_data, report) if plots else []
    if plots:
        report["figures"] = [path.name for path, _ in figures]
    timings["total_s"] = time.perf_counter() - t_start
    text = json.dumps(report, indent=2, default=_json_default)
    # The leaderboard and its figures are committed together, the leaderboard files
    # create-exclusive unless overwriting: of two runs into one folder, one wins whole.
    finals = [out / "leaderboard.json", out / "leaderboard.md", *(p for p, _ in figures)]
    keep = [overwrite, overwrite] + [True] * len(figures)
    with replace_on_success(*finals, overwrite=keep) as (js, md, *tmp_figures):
        js.write_text(text)
        md.write_text(render_leaderboard(report))
        for (_, draw), tmp in zip(figures, tmp_figures):
            draw(tmp)
    say(f"done in {timings['total_s']:.1f} s: {out / 'leaderboard.md'}")
    return report


def _figures(out: Path, chosen, plot_data, report) -> list[tuple[Path, Callable[[Path], Any]]]:
    """The figures to draw: ``(path, draw)``, every path inside ``out``; ``draw(file)``
    writes the figure to ``file`` (the plotting functions take the file after the data)."""
    from functools import partial

    from vsensor_env.evaluation import plots

    files = []
    for scenario in chosen:
        if scenario.name not in plot_data:
            continue
        label, worst, pred, valid, std, t, reactions, scored = plot_data[scenario.name]
        shown = np.where(valid[:, None], pred, np.nan)[scored]  # gaps where it gave none
        band = None if std is None else np.where(valid[:, None], std, np.nan)[scored]
        path = path_inside(out, f"forces_{file_label(scenario.name)}.png")
        scores = report["results"].get(label, {}).get(scenario.name, {})
        names = [k for k in scores.get("metrics", {}) if k != "mean"] or None  # the linkage's
        draw = partial(
            plots.plot_force_predictions, t[scored], reactions[scored], shown,
            label=label, y_std=band, names=names,
            title=f"{scenario.name}: {label} (best non-reference sensor, worst-force NRMSE "
            f"{worst:.2f} %" + (", ±2σ band" if band is not None else "") + ")",
        )  # fmt: skip
        files.append((path, draw))
    curves = {
        label: s["reliability_pooled"]
        for label, s in report["summary"].items()
        if "reliability_pooled" in s
    }
    taken = {path.name for path, _ in files}
    for label, curve in curves.items():
        # The label may come from a sensor file: a label, never a path (and never two
        # sensors on one figure file).
        name = f"reliability_{file_label(label)}"
        while f"{name}.png" in taken:
            name += "_"
        taken.add(f"{name}.png")
        draw = partial(
            plots.plot_reliability, {label: curve},
            title=f"{label}: reliability of the reported std over the suite",
        )  # fmt: skip
        files.append((path_inside(out, f"{name}.png"), draw))
    return files


# ------------------------------------------------------------------------------- markdown
def _cell(res: Mapping[str, Any] | None) -> str:
    if res is None or not res.get("applicable", False):
        return "n/a"
    text = f"{res['worst_nrmse_pct']:.2f}"
    frac = 100.0 * res["estimate_fraction"]
    if frac < 99.95:  # a start-up window of 2 frames in 900 is 99.8 %, not "100 %"
        text += f" ({frac:.0f} %)" if frac < 99.5 else f" ({frac:.1f} %)"
    return text


def _from_frame_0(res: Mapping[str, Any] | None) -> Mapping[str, Any] | None:
    return None if res is None else res.get("from_frame_0")


def leaderboard_table(report: Mapping[str, Any], *, from_frame_0: bool = False) -> str:
    """The main table: a row per sensor, a column per scenario, the mean last; scored after
    the warm-up, or with ``from_frame_0`` from the first frame of each run."""
    names = [s["name"] for s in report["suite"]["scenarios"]]
    lines = [
        "| sensor | kind | " + " | ".join(names) + " | mean |",
        "|---|---|" + "---:|" * (len(names) + 1),
    ]
    for label, info in report["sensors"].items():
        summary = report["summary"][label]
        mean = summary[
            "mean_worst_nrmse_pct_from_frame_0" if from_frame_0 else "mean_worst_nrmse_pct"
        ]
        mean_txt = "n/a" if mean is None else f"**{mean:.2f}**"
        if mean is not None and summary["scenarios_scored"] < summary["scenarios"]:
            mean_txt += f" ({summary['scenarios_scored']}/{summary['scenarios']})"
        kind = info["kind"] + (
            " (ref.)" if info["reference"] and info["kind"] != "reference" else ""
        )
        results = report["results"][label]
        pick = _from_frame_0 if from_frame_0 else (lambda r: r)
        cells = [_cell(pick(results.get(n))) for n in names]
        row = f"| {markdown_cell(label)} | {kind} | " + " | ".join(cells)
        lines.append(row + f" | {mean_txt} |")
    return "\n".join(lines)


def _coverage_table(report, rows, names, *, from_frame_0: bool) -> list[str]:
    lines = ["| sensor | " + " | ".join(names) + " | mean |", "|---|" + "---:|" * (len(names) + 1)]
    tail = "_from_frame_0" if from_frame_0 else ""
    for label in rows:
        cells = []
        for n in names:
            res = report["results"][label].get(n, {})
            c = (res.get("from_frame_0") or {}) if from_frame_0 else res
            m = c.get("calibration", {}).get("mean")
            cells.append(
                "n/a" if m is None
                else f"{100 * m['coverage_1sigma']:.0f} / {100 * m['coverage_2sigma']:.0f}"
            )  # fmt: skip
        s = report["summary"][label]
        mean = (
            f"{100 * s['mean_coverage_1sigma' + tail]:.1f} / "
            f"{100 * s['mean_coverage_2sigma' + tail]:.1f}"
            if "mean_coverage_1sigma" + tail in s else "n/a"
        )  # fmt: skip
        lines.append(f"| {markdown_cell(label)} | " + " | ".join(cells) + f" | {mean} |")
    return lines


def render_leaderboard(report: Mapping[str, Any]) -> str:
    """``leaderboard.md`` from the leaderboard dict."""
    suite = report["suite"]
    names = [s["name"] for s in suite["scenarios"]]
    total = report["timings"].get("total_s")
    lines = [
        f"# Virtual-sensor benchmark: suite `{suite['name']}` (version {suite['version']})",
        "",
    ]
    if report.get("command"):
        lines += [f"Made with `{printable(report['command'])}`", ""]
    lines += [
        f"{len(names)} scenarios, fourbarvision {report['package_version']}, "
        f"{report['created_utc']}" + (f", {total:.0f} s in all" if total is not None else "") + ".",
        "",
        "Worst-force NRMSE [% of each force's peak-to-peak] over the frames where the sensor "
        "gives an estimate, from the first frame of each run (what a user sees), then after a "
        f"warm-up of {suite['warmup_frames']} frames; in brackets the share of those frames "
        "that have one, when below 100 %. n/a: the sensor is made for another frame rate. The "
        "mean is over the scenarios scored (a count when not all). Rows of kind reference and "
        "those marked (ref.) are added to every leaderboard.",
        "",
        "### From frame 0",
        "",
        leaderboard_table(report, from_frame_0=True),
        "",
        f"### After the {suite['warmup_frames']}-frame warm-up",
        "",
        leaderboard_table(report),
        "",
        "## Streaming latency and coverage",
        "",
        "Per-frame `update` time on one core (p50/p99 over the first 60 fps scenario, median "
        "of repeats; offline sensors have no streaming update), and the smallest share of "
        "frames with an estimate over the scenarios.",
        "",
        "| sensor | p50 [µs] | p99 [µs] | frames with an estimate (min) |",
        "|---|---:|---:|---:|",
    ]
    for label, info in report["sensors"].items():
        lat = info["latency_us"]
        frac = report["summary"][label]["min_estimate_fraction"]
        p50, p99 = ("-", "-") if lat is None else (f"{lat['p50_us']:.0f}", f"{lat['p99_us']:.0f}")
        lines.append(
            f"| {markdown_cell(label)} | {p50} | {p99} | "
            + ("-" if frac is None else f"{100 * frac:.1f} %")
            + " |"
        )
    std_rows = [label for label, info in report["sensors"].items() if info["supports_std"]]
    if std_rows:
        lines += [
            "",
            "## Calibration of the reported std",
            "",
            "Coverage [%] of the 1σ / 2σ intervals, mean over the four forces (a calibrated "
            "Gaussian std gives 68.3 / 95.4), from frame 0 and after the warm-up.",
        ]
        for first in (True, False):
            lines += ["", "### " + ("From frame 0" if first else "After the warm-up"), ""]
            lines += _coverage_table(report, std_rows, names, from_frame_0=first)
    lines += [
        "",
        "## Scenarios",
        "",
        "| scenario | what | law | frames | fps | peak crank accel. [rad/s²] |",
        "|---|---|---|---:|---:|---:|",
    ]
    for s in suite["scenarios"]:
        m, title = s["measured"], s["title"].replace("|", "/")  # a | would split the cell
        lines.append(
            f"| {s['name']} | {title} | {s['law']['type']} | {m['frames']} | "
            f"{m['frame_rate_hz']:g} | {m['peak_crank_acceleration_rad_s2']:.1f} |"
        )
    lines += [
        "",
        "Every scenario's full definition (law, uncertainty specs, env settings, seed, start "
        "angle) is in `leaderboard.json`; `vsensor_env.apps.benchmark.Scenario.from_description"
        "(definition).generate()` regenerates it.",
    ]
    if report.get("figures"):
        lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in report["figures"]]
    return "\n".join(lines) + "\n"
