"""One-file checkpoints: round trip, safe loading (malicious pickles refused), bad files."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from real_data import real_windows

import zoo

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    return real_windows(800, window=5, n_episodes=1, seed=2)


@pytest.mark.parametrize(
    "name, hp",
    [
        ("mlp", {"n_layers": 2, "n_neurons": 16}),
        ("cnn1d", {"n_layers": 2, "n_neurons": 8, "kernel_size": 3}),
        ("gru", {"n_layers": 2, "n_neurons": 8}),
    ],
)
def test_save_load_round_trip_identical(name, hp, data, tmp_path: Path) -> None:
    X, y = data
    model = zoo.make(name, **hp, batch_size=64, lr=np.float64(3e-3), max_epochs=3, threads=1)
    model.fit(X, y)
    path = tmp_path / "sub" / f"{name}.pt"
    model.save(path)
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temp file left behind
    same = zoo.load(path)
    assert type(same) is type(model)
    assert same.get_params() == model.get_params()
    np.testing.assert_array_equal(same.predict(X), model.predict(X))
    np.testing.assert_array_equal(same.predict_one(X[0]), model.predict_one(X[0]))
    np.testing.assert_array_equal(same.x_scaler_.min_, model.x_scaler_.min_)
    np.testing.assert_array_equal(same.y_scaler_.range_, model.y_scaler_.range_)
    assert same.history_["val_loss"] == model.history_["val_loss"]
    assert same.versions_["torch"] == torch.__version__
    # the file loads with the strictest torch setting, i.e. only tensors and plain containers
    raw = torch.load(path, weights_only=True)
    assert raw["model"] == name and raw["params"]["lr"] == 3e-3 and raw["window"] == 5


class _Evil:
    """Unpickling this would run a shell command."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
@pytest.mark.parametrize("how", ["torch.save", "pickle-protocol-2", "pickle-protocol-4"])
def test_malicious_pickle_is_refused_without_running(how, tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    payload = {"format": "fourbarvision-zoo", "format_version": 1, "x": _Evil(marker)}
    if how == "torch.save":
        torch.save(payload, path)
    else:
        with open(path, "wb") as f:
            pickle.dump(payload, f, protocol=int(how[-1]))
    # protocol 4 is rejected even earlier (unsupported opcode) with a "not readable" message
    match = (
        "refused to load.*may be malicious.*posix.system"
        if how != "pickle-protocol-4"
        else "not a readable zoo model file.*Unsupported operand"
    )
    with pytest.raises(ValueError, match=match):
        zoo.load(path)
    assert not marker.exists()
    # sanity: the payload really is live; a plain unpickle runs it
    if how.startswith("pickle"):
        with open(path, "rb") as f:
            pickle.load(f)  # deliberately unsafe: proves this test can fail
        assert marker.exists()


def test_wrong_and_corrupt_files_give_clear_errors(data, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        zoo.load(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint\n" * 10)  # fixed bytes: no flaky opcodes
    with pytest.raises(ValueError, match="not a readable zoo model file"):
        zoo.load(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match="not a zoo model"):
        zoo.load(other)

    X, y = data
    good = tmp_path / "good.pt"
    zoo.make("mlp", n_layers=1, n_neurons=8, max_epochs=1).fit(X, y).save(good)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:500])
    with pytest.raises(ValueError, match="not a readable zoo model file"):
        zoo.load(truncated)
    raw = torch.load(good, weights_only=True)
    raw["params"]["n_neurons"] = 9  # weights no longer fit the architecture
    torch.save(raw, tmp_path / "mismatch.pt")
    with pytest.raises(ValueError, match="weights do not fit"):
        zoo.load(tmp_path / "mismatch.pt")
    raw["format_version"] = 99
    torch.save(raw, tmp_path / "future.pt")
    with pytest.raises(ValueError, match="format_version 99"):
        zoo.load(tmp_path / "future.pt")
    with pytest.raises(ValueError, match="not fitted"):
        zoo.make("mlp").save(tmp_path / "unfitted.pt")


def test_directory_is_named_as_such(tmp_path: Path) -> None:
    with pytest.raises(IsADirectoryError, match=r"'.*' is a directory, not a checkpoint file"):
        zoo.load(tmp_path)


@pytest.mark.parametrize(
    "entry, key, index, value",
    [
        ("state_dict", "net.3.weight", (3, 1), float("nan")),
        ("state_dict", "net.5.bias", (2,), float("inf")),
        ("x_scaler", "range", (1,), float("inf")),
        ("y_scaler", "min", (0,), float("nan")),
    ],
)
def test_nan_or_inf_weights_and_scalers_are_refused(entry, key, index, value, data, tmp_path):
    X, y = data
    good = tmp_path / "good.pt"
    model = zoo.make("mlp", n_layers=2, n_neurons=8, max_epochs=1, threads=1).fit(X, y)
    model.save(good)
    raw = torch.load(good, weights_only=True)
    raw[entry][key][index] = value
    bad = tmp_path / "diverged.pt"
    torch.save(raw, bad)
    with pytest.raises(ValueError) as info:
        zoo.load(bad)
    msg = str(info.value)
    assert "\n" not in msg  # one line
    assert msg.startswith(f"refused to load {str(bad)!r}: tensor {entry}.{key} has 1 NaN/inf")
    # and such a model is not written in the first place
    with torch.no_grad():
        model.module_.net[1].weight[0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"refused to save .*tensor state_dict.net.1.weight"):
        model.save(tmp_path / "nan.pt")
    assert not (tmp_path / "nan.pt").exists()


@pytest.mark.parametrize("name", ["gru", "mlp"])
def test_format_version_1_files_still_load(name) -> None:
    """Files written by the zoo before format 2 (commit b46df03), kept in tests/data."""
    here = Path(__file__).parent / "data"
    path = here / f"zoo_v1_{name}.pt"
    assert torch.load(path, weights_only=True)["format_version"] == 1
    model = zoo.load(path)
    expected = np.load(here / f"zoo_v1_{name}_expected.npz")
    np.testing.assert_allclose(model.predict(expected["X"]), expected["pred"], rtol=1e-6)
    assert model.fit_mode_ == "windows" and model.window_ == 5
    assert model.get_params()["n_neurons"] == 8
    if name == "gru":  # parameters that did not exist then get their defaults
        assert model.get_params()["burn_in"] == 30
