"""Issue 26 items 10-14: untrusted sizes bounded before allocation, one-line errors for
crafted files, ready windows validated like datasets, slow or late failures made early, and
the decided edge cases (empty machine file, odd sensor files, frame rates)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from vsensor_env import datasets
from vsensor_env.cli import main
from vsensor_env.sensors.registry import make_sensor


@pytest.fixture(scope="module")
def d3(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "d3.npz"
    return datasets.save(path, datasets.generate(3, seconds=1.0, progress=False))


@pytest.fixture(scope="module")
def files(tmp_path_factory, d3) -> dict[str, Path]:
    """A physics sensor file, a small learned one and a machine file."""
    folder = tmp_path_factory.mktemp("files")
    mlp = folder / "mlp.pt"
    args = ["train", "--data", str(d3), "--out", str(mlp), "--max-epochs", "1", "--quiet",
            "--set", "n_layers=1", "--set", "n_neurons=4"]  # fmt: skip
    assert main(args) == 0
    assert main(["init", "--out", str(folder / "machine.toml")]) == 0
    return {
        "physics": make_sensor("multibody").save(folder / "mb.pt"),
        "learned": mlp,
        "machine": folder / "machine.toml",
    }


def _edited(src: Path, dst: Path, edit) -> Path:
    payload = torch.load(src, weights_only=True)
    edit(payload)
    torch.save(payload, dst)
    return dst


def _error(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# ------------------------------------------------------------------------ 10: sizes
def test_a_huge_width_in_a_sensor_file_is_refused_before_allocation(tmp_path, files, d3, capsys):
    """Probe 10: n_neurons=10^7 asked for 400 TB before the shapes were compared."""

    def wider(payload):
        payload["estimator"]["state"]["checkpoint"]["params"]["n_neurons"] = 10**7

    big = _edited(files["learned"], tmp_path / "big.pt", wider)
    t0 = time.perf_counter()
    assert main(["evaluate", "--sensor", str(big), "--data", str(d3)]) == 2
    assert "n_neurons=10000000 must be an integer between 1 and 100000" in _error(capsys)

    def other_shapes(payload):  # within the limits, but not what the weights are
        payload["estimator"]["state"]["checkpoint"]["params"]["n_neurons"] = 5000

    odd = _edited(files["learned"], tmp_path / "odd.pt", other_shapes)
    assert main(["evaluate", "--sensor", str(odd), "--data", str(d3)]) == 2
    assert "weights do not fit" in _error(capsys)
    assert time.perf_counter() - t0 < 30


@pytest.mark.parametrize(
    "setting, message",
    [
        ("n_layers=1000000", "n_layers=1000000 must be an integer between 1 and 1000"),
        ("n_neurons=99999", "at most 100,000,000 are allowed"),
        ("lr=1e300", "lr=1e+300 must be at most 10"),
    ],
)
def test_absurd_hyperparameters_are_refused_up_front(tmp_path, d3, capsys, setting, message):
    out = tmp_path / "m.pt"
    args = ["train", "--data", str(d3), "--out", str(out), "--max-epochs", "1", "--set", setting]
    if setting.startswith("n_neurons"):
        args += ["--set", "n_layers=20"]
    assert main(args) == 2
    assert message in _error(capsys)
    assert not out.exists()


# ---------------------------------------------------------------- 11: one-line errors
@pytest.mark.parametrize("kind", ["toml", "json"])
def test_deeply_nested_files_are_one_line_errors(tmp_path, capsys, kind):
    path = tmp_path / f"deep.{kind}"
    path.write_text("a = " + "[" * 5000 + "]" * 5000 if kind == "toml" else "[" * 10**5)
    assert main(["check", str(path)]) == 2
    assert "nested too deeply to be read" in _error(capsys)
    tuned = tmp_path / "tuned.json"
    tuned.write_text("[" * 10**5 + "]" * 10**5)
    assert main(["reproduce", "--smoke", "--tuned", str(tuned), "--out", str(tmp_path / "r")]) == 2
    assert "nested too deeply" in _error(capsys)
    assert main(["train", "--data", "x.npz", "--params", str(tuned), "--out", "m.pt"]) == 2
    assert "nested too deeply" in _error(capsys)


def test_check_preview_must_be_an_image(tmp_path, files, capsys):
    """Probe 11: cv2.error traceback for --preview prev.txt."""
    assert main(["check", str(files["machine"]), "--preview", str(tmp_path / "prev.txt")]) == 2
    assert "the preview image can be written as .png, .jpg, .jpeg" in _error(capsys)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda p: p.update(steps=5), "sensor entry 'steps' is 5; expected a list"),
        (lambda p: p.update(estimator=None), "sensor entry 'estimator' is None; expected a dict"),
        (lambda p: p.update(steps=[7]), "sensor entry 'steps[0]' is 7"),
        (lambda p: p.update(frame_rate="60"), "sensor entry 'frame_rate' is '60'"),
        (lambda p: p.pop("mechanism"), "is missing sensor entries: mechanism"),  # 14
        (lambda p: p.update(format_version=0), "format_version 0; versions start at 1"),  # 14
        (lambda p: p.update(kind="quantum"), "sensor entry 'kind' is 'quantum'"),  # 14
        (lambda p: p.update(kind="learned"), "says kind 'learned' but its estimator"),  # 14
    ],
)
def test_crafted_sensor_files_are_one_line_errors(tmp_path, files, d3, capsys, edit, message):
    bad = _edited(files["physics"], tmp_path / "bad.pt", edit)
    assert main(["evaluate", "--sensor", str(bad), "--data", str(d3)]) == 2
    assert message in _error(capsys)


def test_reproduce_checks_tuned_entries_before_the_datasets(tmp_path, capsys, monkeypatch):
    """Probe 11: a non-object entry failed with a traceback after the datasets were made."""
    import vsensor_env.apps.reproduce as app

    def no_work(*args, **kwargs):
        raise AssertionError("reproduce started before checking --tuned")

    monkeypatch.setattr(app, "reproduce", no_work)
    for content, message in (
        ({"model1": 5}, "'model1' is int 5; expected a JSON object"),
        ({"model2": {"params": [1]}}, "'model2''s \"params\" must be a JSON object"),
    ):
        tuned = tmp_path / "tuned.json"
        tuned.write_text(json.dumps(content))
        assert main(["reproduce", "--smoke", "--tuned", str(tuned), "--out", str(tmp_path)]) == 2
        assert message in _error(capsys)


# --------------------------------------------------------------- 12: ready windows
def test_ready_windows_are_validated_like_datasets(tmp_path, capsys):
    """Probe 12: tune on y with 3 columns failed every trial and exited 0; train on
    3-feature windows wrote a sensor no tool could use."""
    rng = np.random.default_rng(0)
    cases = {
        "y3.npz": (rng.normal(size=(60, 5, 4)), rng.normal(size=(60, 3)), "windows y has shape"),
        "f3.npz": (rng.normal(size=(60, 5, 3)), rng.normal(size=(60, 4)), "windows X has shape"),
        "rows.npz": (rng.normal(size=(60, 5, 4)), rng.normal(size=(59, 4)), "(60, 4): one"),
    }
    for name, (X, y, message) in cases.items():
        np.savez(tmp_path / name, X=X, y=y)
        for command in ("tune", "train"):
            out = tmp_path / f"{name}.{'json' if command == 'tune' else 'pt'}"
            assert main([command, "--data", str(tmp_path / name), "--out", str(out)]) == 2
            assert message in _error(capsys)
            assert not out.exists()


# ------------------------------------------------------------- 13: early and visible
def test_track_refuses_a_plot_it_cannot_write_before_the_run(tmp_path, capsys):
    video = tmp_path / "v.mp4"
    video.write_bytes(b"never decoded")
    args = ["track", str(video), "--sensor", "multibody", "--out", str(tmp_path / "f.csv")]
    assert main([*args, "--plot", str(tmp_path / "out.csv2")]) == 2
    assert "--plot" in (line := _error(capsys)) and "can be written as .png, .pdf, .svg" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]


# ----------------------------------------------------------------- 14: decided cases
@pytest.mark.parametrize("text", ["", "# only a comment\n"])
def test_an_empty_machine_file_is_refused(tmp_path, capsys, text):
    path = tmp_path / "machine.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == 2
    assert "the machine file is empty" in _error(capsys)


def test_calibrate_camera_rejects_frames_without_a_board_quickly(tmp_path, files, capsys):
    """Probe 13: about 19 s per 2240 x 1200 frame without a board, and no output at all."""
    import cv2

    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(2):
        noise = np.random.default_rng(i).integers(0, 255, (1200, 2240, 3), np.uint8)
        cv2.imwrite(str(folder / f"noise{i}.png"), noise)
    t0 = time.perf_counter()
    args = ["calibrate-camera", str(folder), "--board", "9x6", "--square-mm", "30",
            "--machine", str(files["machine"]), "--out", str(tmp_path / "cal.toml")]  # fmt: skip
    assert main(args) == 2
    assert time.perf_counter() - t0 < 10  # the full search alone took 2 x 17 s here
    err = capsys.readouterr().err
    assert "[calibrate-camera] image 1/2: no board" in err
    assert "[calibrate-camera] image 2/2: no board" in err
    assert "board was found in 0 image(s)" in err
    assert not (tmp_path / "cal.toml").exists()


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    video = tmp_path_factory.mktemp("clip") / "demo.mp4"
    assert main(["render", "--out", str(video), "--seconds", "1", "--width", "640",
                 "--height", "360"]) == 0  # fmt: skip
    return video


def _rewrite(src: Path, dst: Path, *, fps: float | None = None, flip: int | None = None) -> Path:
    """``src`` re-encoded (mp4v) at container rate ``fps``, mirrored by ``cv2.flip(flip)``."""
    import cv2

    cap = cv2.VideoCapture(str(src))
    rate = cap.get(cv2.CAP_PROP_FPS) if fps is None else fps
    frames = []
    while (got := cap.read())[0]:
        frames.append(got[1] if flip is None else cv2.flip(got[1], flip))
    cap.release()
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(dst), cv2.VideoWriter_fourcc(*"mp4v"), rate, (w, h))
    for frame in frames:
        writer.write(frame)
    writer.release()
    return dst


@pytest.mark.parametrize(
    "case, message",
    [
        ("mirrored", "the video looks mirrored left-right"),
        ("container-1fps", "the video's container says 1 Hz; a tracked video must be between 10"),
        ("rate-1e9", "frame rate is 1e+09 Hz; a tracked video must be between 10 and 65535"),
    ],
)
def test_track_refuses_mirrored_videos_and_implausible_rates(clip, tmp_path, capsys, case, message):
    """Probe 14: a mirrored video gave 52 % errors without a word; a container saying 1 fps
    failed on a filter's Nyquist limit, --fps 1e9 with an out-of-memory error. (Flipped upside
    down, the default linkage, B on P0's horizontal, keeps every length: no geometry can tell.)"""
    video, extra = clip, []
    if case == "mirrored":
        video = _rewrite(clip, tmp_path / "m.mp4", flip=1)
    elif case == "container-1fps":
        video = _rewrite(clip, tmp_path / "slow.mp4", fps=1.0)
    else:
        extra = ["--frame-rate", "1e9"]
    out = tmp_path / "f.csv"
    assert main(["track", str(video), "--sensor", "multibody", "--out", str(out), *extra]) == 2
    assert message in _error(capsys)
    assert not out.exists()
    if case == "mirrored":  # the same video as recorded passes
        assert main(["track", str(clip), "--sensor", "multibody", "--out", str(out)]) == 0
