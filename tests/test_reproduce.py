"""Smoke test of ``vsensor reproduce`` (every stage, tiny sizes) and ``vsensor evaluate``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vsensor_env.apps.reproduce import PROFILES, window_end_frames
from vsensor_env.cli import main
from vsensor_env.evaluation.metrics import FORCE_NAMES, METRIC_NAMES, force_metrics

ESTIMATORS = {"Model 1", "Model 2", "Multibody", "Multibody-cal"} | {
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
    for name in ("Model 1", "GRU-w15-cal"):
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
    # The multibody sensor needs no training: its report figures must be reproducible here.
    pred = np.load(smoke_dir / "predictions.npz")
    mask = pred["mask"]
    again = force_metrics(pred["reference"][mask], pred["Multibody"][mask])
    assert again == report["estimators"]["Multibody"]["metrics"]


def test_evaluate_command_on_the_smoke_outputs(smoke_dir, tmp_path, capsys):
    data = smoke_dir / "datasets" / "dataset3.npz"
    out = tmp_path / "mb"
    args = ["evaluate", "--estimator", "multibody", "--data", str(data), "--out", str(out)]
    assert main(args) == 0
    got = json.loads((out / "metrics.json").read_text())["results"]["multibody"]
    pred = np.load(smoke_dir / "predictions.npz")
    # No history needed: every frame is evaluated.
    assert got == force_metrics(pred["reference"], pred["Multibody"])
    assert "| RMSE | F_xA [N]" in (out / "metrics.md").read_text()

    out = tmp_path / "m2"
    model = smoke_dir / "models" / "model2.pt"
    assert main(["evaluate", "--model", str(model), "--data", str(data), "--out", str(out)]) == 0
    res = json.loads((out / "metrics.json").read_text())
    assert res["meta"]["window"] == 5 and res["meta"]["evaluated_frames"] == len(pred["mask"]) - 4
    m2 = pred["Model 2"]
    ok = np.isfinite(m2).all(axis=1)
    want = force_metrics(pred["reference"][ok], m2[ok])
    for force in FORCE_NAMES:
        assert res["results"]["model2"][force] == pytest.approx(want[force], rel=1e-5)
    # A wrong window is refused with the value that would work.
    assert main(["evaluate", "--model", str(model), "--data", str(data), "--window", "7"]) == 2
    assert "trained on 5-frame windows" in capsys.readouterr().err


def test_window_end_frames_follow_episodes():
    ep = np.array([0, 0, 0, 1, 1, 1, 1, 2])
    assert window_end_frames(ep, 8, 3).tolist() == [2, 5, 6]
    assert window_end_frames(None, 4, 2).tolist() == [1, 2, 3]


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
