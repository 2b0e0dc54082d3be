"""vsensor export: a learned sensor as ONNX / TorchScript with its scalers folded in, run in
onnxruntime and torch.jit against SensorPipeline.predict; physics sensors are refused with
the reason (they need no export) and export their configuration."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vsensor_env.cli import main
from vsensor_env.datasets import generate
from vsensor_env.sensors.export import export_sensor, window_stack
from vsensor_env.sensors.registry import load_sensor

# The network runs in float32 in both; its sums in another order (ONNX Runtime's, torch's vs
# numpy's BLAS) differ by a few float32 ulps of the scaled output, times the force range (about
# 50 N): 1.5e-5 N at most here, as far as the sensor's own float32 path is from exact float64
# arithmetic (1.1e-5 N).
ATOL_N, RTOL = 2e-5, 0.0


@pytest.fixture(scope="module")
def run():
    points = generate(2, seconds=3.0, progress=False)["points"]
    sensor = load_sensor("paper-model2")
    return sensor, points, sensor.predict(points)


def test_onnx_export_gives_the_sensors_forces_in_newtons(run, tmp_path, capsys):
    ort = pytest.importorskip("onnxruntime")
    sensor, points, ref = run
    out = tmp_path / "m2.onnx"
    assert main(["export", "paper-model2", "--out", str(out)]) == 0
    assert "window 5" in capsys.readouterr().out
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    windows, ends = window_stack(points, sensor.window)
    assert ends.tolist() == list(range(4, len(points)))  # no lost marker in this run
    forces = session.run(None, {"points_mm": windows})[0]
    assert forces.shape == (len(ends), 4) and forces.dtype == np.float64
    np.testing.assert_allclose(forces, ref[ends], rtol=RTOL, atol=ATOL_N)
    assert np.ptp(forces[:, 1]) > 5.0  # newtons, not the network's scaled units
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["sensor"] == "paper-model2" and json.loads(meta["window"]) == 5
    assert float(meta["frame_rate_hz"]) == 60.0


def test_torchscript_export_matches_too(run, tmp_path):
    import torch

    sensor, points, ref = run
    out = export_sensor(sensor, tmp_path / "m2.torchscript.pt", format="torchscript")
    extra = {"sensor.json": ""}
    module = torch.jit.load(str(out), _extra_files=extra)
    windows, ends = window_stack(points, sensor.window)
    forces = module(torch.from_numpy(windows)).numpy()
    np.testing.assert_allclose(forces, ref[ends], rtol=RTOL, atol=ATOL_N)
    assert json.loads(extra["sensor.json"])["window"] == 5


def test_lost_markers_leave_the_windows_that_have_none():
    pts = np.zeros((12, 4))
    pts[6, 2] = np.nan
    windows, ends = window_stack(pts, 3)
    assert ends.tolist() == [2, 3, 4, 5, 9, 10, 11] and windows.shape == (7, 3, 4)


@pytest.mark.parametrize("name", ["kalman", "multibody", "structured"])
def test_sensors_that_are_not_one_network_say_why_and_export_their_config(name, tmp_path, capsys):
    assert main(["export", name, "--out", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err
    assert "needs no network export" in err and "--format json" in err
    assert not (tmp_path / "x.onnx").exists()
    out = tmp_path / "x.json"
    assert main(["export", name, "--format", "json", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["name"] == name
