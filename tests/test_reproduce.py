"""Smoke test of ``vsensor reproduce`` (every stage, tiny sizes) and ``vsensor evaluate``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vsensor_env import datasets
from vsensor_env.apps.reproduce import PROFILES
from vsensor_env.cli import main
from vsensor_env.datasets import episode_runs
from vsensor_env.evaluation.metrics import FORCE_NAMES, METRIC_NAMES, force_metrics

ESTIMATORS = {"Model 1", "Model 2", "Multibody", "Multibody-cal", "Ours"} | {
    z.label for z in PROFILES["smoke"].zoo
}


@pytest.fixture(scope="module")
def smoke_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    # A tiny time budget stops every model after its first epoch: that path is exercised too.
    args = ["reproduce", "--smoke", "--out", str(out), "--threads", "1", "--time-budget", "1e-6"]
    assert main(args) == 0
    return out


def test_reproduce_smoke_writes_every_artefact(smoke_dir):
    report = json.loads((smoke_dir / "report.json").read_text())
    assert set(report["estimators"]) == ESTIMATORS
    for name, entry in report["estimators"].items():
        for force in FORCE_NAMES:
            for metric in METRIC_NAMES:
                assert np.isfinite(entry["metrics"][force][metric]), (name, force, metric)
    assert report["threads"] == 1
    for name in ("Model 1", "GRU-seq-cal"):
        settings = report["estimators"][name]["settings"]
        assert settings["stop_reason"] == "time_budget" and settings["epochs"] == 1
    assert set(report["findings"]["model2_beats_model1"]) == set(FORCE_NAMES)
    assert report["findings"]["best_zoo"] in ESTIMATORS
    md = (smoke_dir / "report.md").read_text()
    for name in ESTIMATORS:
        assert f"| {name} |" in md
    assert "| Model 2 (paper) | 2.384 | 1.404 | 0.534 | 0.533 |" in md
    assert report["figures"] and all((smoke_dir / f).is_file() for f in report["figures"])
    assert {"fig6_motion_law_dataset1.png", "fig7_motion_law_dataset3.png", "fig10_r2.png"} <= set(
        report["figures"]
    )
    for k in (1, 2, 3):
        assert (smoke_dir / "datasets" / f"dataset{k}.npz").is_file()
    # Models 1-2 train on the paper's Dataset 2, our zoo models on the randomised-law one.
    wide = datasets.load(smoke_dir / "datasets" / "dataset2-randomised.npz")["metadata"]
    assert wide["training_law"]["name"] == "randomised" and wide["dataset"] == 2
    paper = datasets.load(smoke_dir / "datasets" / "dataset2.npz")["metadata"]
    assert paper["training_law"]["name"] == "paper"
    assert report["estimators"]["Model 2"]["trained_on"] == "Dataset 2"
    assert report["estimators"]["GRU-seq-cal"]["trained_on"] == "Dataset 2 (randomised law)"
    # The short scenario leaderboard: every trained sensor, multibody-cal and the references.
    board = report["leaderboard"]
    assert board["suite"] == "smoke" and (smoke_dir / board["file"]).is_file()
    assert ESTIMATORS - {"Multibody", "Multibody-cal", "Ours"} | {
        "multibody-cal",
        "oracle",
        "structured",
    } <= set(board["mean_worst_nrmse_pct"])
    assert "Beyond Dataset 3" in md and "| GRU-seq-cal | learned |" in md
    # The multibody sensor needs no training: its report figures must be reproducible here.
    pred = np.load(smoke_dir / "predictions.npz")
    mask = pred["mask"]
    again = force_metrics(pred["reference"][mask], pred["Multibody"][mask])
    assert again == report["estimators"]["Multibody"]["metrics"]
    # "Ours" is the shipped sensor, loaded and not trained: the same file gives the same numbers.
    from vsensor_env.sensors import make_sensor

    ours = make_sensor("structured").predict_dataset(
        datasets.load(smoke_dir / "datasets" / "dataset3.npz")
    )
    np.testing.assert_array_equal(ours, pred["Ours"])
    assert report["estimators"]["Ours"]["settings"]["sensor"] == "structured"


def test_evaluate_command_on_the_smoke_outputs(smoke_dir, tmp_path, capsys):
    data = smoke_dir / "datasets" / "dataset3.npz"
    out = tmp_path / "mb"
    args = ["evaluate", "--estimator", "multibody", "--data", str(data), "--out", str(out)]
    assert main(args) == 0
    got = json.loads((out / "metrics.json").read_text())["results"]["multibody"]
    pred = np.load(smoke_dir / "predictions.npz")
    # No history needed: every frame is evaluated (and the std's calibration added).
    accuracy = {f: {m: v[m] for m in ("rmse", "nrmse_pct", "r2", "mae")} for f, v in got.items()}
    assert accuracy == force_metrics(pred["reference"], pred["Multibody"])
    assert 0.3 < got["mean"]["coverage_1sigma"] < 1.0
    assert "| RMSE | F_xA [N]" in (out / "metrics.md").read_text()

    out = tmp_path / "m2"
    sensor = smoke_dir / "models" / "model2.pt"
    assert main(["evaluate", "--sensor", str(sensor), "--data", str(data), "--out", str(out)]) == 0
    res = json.loads((out / "metrics.json").read_text())
    assert res["meta"]["sensor_description"]["estimator"]["window"] == 5
    assert res["meta"]["evaluated_frames"] == len(pred["mask"]) - 4
    m2 = pred["Model 2"]
    ok = np.isfinite(m2).all(axis=1)
    # The same sensor file gives the very numbers reproduce reported.
    assert res["results"]["model2"] == force_metrics(pred["reference"][ok], m2[ok])
    # A sensor records its preprocessing: saying another one is refused.
    args = ["evaluate", "--sensor", str(sensor), "--data", str(data), "--preprocess", "none"]
    assert main(args) == 2
    assert "records its own preprocessing" in capsys.readouterr().err


def test_episode_runs_split_frames_into_episodes():
    ep = np.array([0, 0, 0, 1, 1, 1, 1, 2])
    assert episode_runs(ep, 8) == [(0, 3), (3, 7), (7, 8)]
    assert episode_runs(None, 4) == [(0, 4)]


def test_tuned_parameters_override_table4(tmp_path):
    from vsensor_env.apps.reproduce import _paper_params, read_tuned

    export = {"model": "mlp", "params": {"lr": 0.002, "n_layers": 3, "max_epochs": 5}}
    path = tmp_path / "best.json"
    path.write_text(json.dumps(export))
    tuned = read_tuned(path)  # a single `vsensor tune` export is Model 2's
    model, window, params = _paper_params("Model 2", tuned)
    assert (model, window) == ("mlp", 5)
    assert params["lr"] == 0.002 and params["n_layers"] == 3 and params["n_neurons"] == 88
    assert "max_epochs" not in params  # the profile decides the epochs
    assert _paper_params("Model 1", tuned)[2]["optimizer"] == "Adadelta"  # untouched
    path.write_text("[]")
    with pytest.raises(ValueError, match="JSON object"):
        read_tuned(path)
    with pytest.raises(FileNotFoundError):
        read_tuned(tmp_path / "missing.json")


def test_one_sensor_file_gives_the_same_forces_in_every_tool(smoke_dir, tmp_path):
    """The self-calibrated GRU that reproduce trained: its file, `vsensor evaluate` and the
    streaming VirtualForceSensor on the very frames of Dataset 3 agree to 1e-6 N."""
    import gymnasium as gym

    from vsensor_env import datasets
    from vsensor_env.envs.wrappers import MeasurementUncertainty, MotionLawFollower
    from vsensor_env.physics.motion import law_from_dict
    from vsensor_env.sensors import SensorPipeline, VirtualForceSensor

    label = next(z.label for z in PROFILES["smoke"].zoo if z.model == "gru")
    path = smoke_dir / "models" / f"{label.lower()}.pt"
    copy = tmp_path / "any-name"
    copy.write_bytes(path.read_bytes())
    data_path = smoke_dir / "datasets" / "dataset3.npz"
    test = datasets.load(data_path)
    reported = np.load(smoke_dir / "predictions.npz")[label]
    batch = SensorPipeline.load(copy).predict_dataset(test)
    np.testing.assert_allclose(batch, reported, rtol=0, atol=1e-6, equal_nan=True)

    out = tmp_path / "eval"
    assert (
        main(["evaluate", "--sensor", str(copy), "--data", str(data_path), "--out", str(out)]) == 0
    )
    got = json.loads((out / "metrics.json").read_text())["results"]["any-name"]
    report = json.loads((smoke_dir / "report.json").read_text())
    ok = np.isfinite(reported).all(axis=1)
    assert got == force_metrics(test["reactions"][ok], reported[ok])
    assert report["estimators"][label]["metrics"]["mean"]["nrmse_pct"] > 0

    # Streaming: the env that generated Dataset 3, rebuilt from its metadata and stepped.
    meta = test["metadata"]
    env = MeasurementUncertainty(gym.make("FourBarVision-v0").unwrapped, **meta["uncertainty"])
    env = VirtualForceSensor(MotionLawFollower(env, law_from_dict(meta["law"])), sensor=copy)
    options = {"time_offset": 0.0, "crank_angle": float(test["episode_crank_angle0"][0])}
    _, info = env.reset(seed=int(test["episode_seed"][0]), options=options)
    online = [info["reactions_estimate"]]
    for _ in range(len(test["time"]) - 1):
        online.append(env.step(None)[-1]["reactions_estimate"])
    np.testing.assert_allclose(np.array(online), reported, rtol=0, atol=1e-6, equal_nan=True)


def test_an_unknown_profile_is_refused_with_the_names_allowed(tmp_path):
    from vsensor_env.apps.reproduce import reproduce

    with pytest.raises(ValueError, match=r"profile='bogus' must be one of \['full', "):
        reproduce(tmp_path / "out", profile="bogus")
    assert not (tmp_path / "out").exists()  # refused before anything is written
