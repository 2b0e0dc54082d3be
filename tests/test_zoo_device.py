"""device= on the zoo and the sensors: a CPU fit is unchanged, GPU-saved files load on the CPU,
and a device this machine lacks is refused with the fix."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from real_data import real_windows

import zoo
from vsensor_env.cli import main
from vsensor_env.sensors import make_sensor, sensor_from_regressor
from zoo.base import resolve_device
from zoo.models import from_checkpoint

torch.set_num_threads(1)
HAS_CUDA = torch.cuda.is_available()


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    return real_windows(600, window=5, n_episodes=1, seed=3)


def _mlp(**kw):
    return zoo.make("mlp", n_layers=2, n_neurons=16, batch_size=64, max_epochs=2, threads=1, **kw)


def test_device_is_a_parameter_kept_by_get_params_and_clone() -> None:
    from sklearn.base import clone

    model = zoo.make("gru", device="auto")
    assert model.get_params()["device"] == "auto"
    assert clone(model).device == "auto"
    assert zoo.make("mlp").device == "cpu"  # the default


def test_resolve_device_names_and_refusals() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if HAS_CUDA else resolve_device("auto").type)
    for bad in ("tpu", "cuda:x", "cpu:0:1", 3):
        with pytest.raises(ValueError, match="device"):
            resolve_device(bad)
    if not HAS_CUDA:
        with pytest.raises(ValueError, match="CUDA device"):
            resolve_device("cuda")


def test_cpu_device_fit_is_identical_to_the_default(data) -> None:
    X, y = data
    a = _mlp().fit(X, y)
    b = _mlp(device="cpu").fit(X, y)
    np.testing.assert_array_equal(a.predict(X), b.predict(X))
    assert a.history_["train_loss"] == b.history_["train_loss"]


def test_a_checkpoint_saved_on_a_gpu_loads_on_the_cpu(data, tmp_path: Path, monkeypatch) -> None:
    """Simulates a GPU-saved file: every tensor storage is tagged 'cuda:0' and the stored
    parameters say device='cuda', as torch.save writes them on a GPU machine."""
    X, y = data
    model = _mlp().fit(X, y)
    payload = model.to_checkpoint()
    payload["params"]["device"] = "cuda"
    path = tmp_path / "gpu.pt"
    monkeypatch.setattr(torch.serialization, "location_tag", lambda storage: "cuda:0")
    torch.save(payload, path)
    monkeypatch.undo()
    if not HAS_CUDA:  # the file really is tagged for a GPU: a plain load refuses it here
        with pytest.raises(RuntimeError, match="CUDA"):
            torch.load(path, weights_only=True)
    same = zoo.load(path)
    assert same.device == "cpu"
    assert next(same.module_.parameters()).device.type == "cpu"
    np.testing.assert_array_equal(same.predict(X), model.predict(X))


def test_a_device_this_machine_lacks_is_a_one_line_cli_error(tmp_path: Path, capsys) -> None:
    if HAS_CUDA:
        pytest.skip("this machine has CUDA")
    code = main(["train", "--data", str(tmp_path / "d.npz"), "--out", str(tmp_path / "s.pt"),
                 "--device", "cuda"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--device" in err[0] and "cpu" in err[0]


def test_sensor_to_device_keeps_cpu_predictions(data) -> None:
    X, y = data
    reg = _mlp().fit(X, y)
    sensor = sensor_from_regressor(reg, preprocess="none", window=5)
    points = X[:, -1, :].astype(np.float64)  # one run of frames
    before = sensor.predict(points)
    assert sensor.to("cpu") is sensor
    np.testing.assert_array_equal(sensor.predict(points), before)
    physics = make_sensor("multibody")
    assert physics.to("cpu") is physics  # numpy estimators: nothing to move
    with pytest.raises(ValueError, match="device"):
        sensor.to("tpu")


@pytest.mark.skipif(not HAS_CUDA, reason="needs a CUDA device")
def test_cuda_fit_and_batch_prediction_match_the_cpu(data) -> None:
    X, y = data
    gpu = _mlp(device="cuda").fit(X, y)
    ref = from_checkpoint(gpu.to_checkpoint())  # the same weights on the CPU
    np.testing.assert_allclose(gpu.predict(X), ref.predict(X), rtol=1e-4, atol=1e-4)
