"""Issue 26 items 1, 2 and 8: names read from files are labels (never paths, never terminal
input), credentials are never printed or written, an output is never one of the inputs."""

from __future__ import annotations

import json
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest
import torch

from vsensor_env import datasets
from vsensor_env._files import file_label, markdown_cell, path_inside, printable
from vsensor_env.cli import main
from vsensor_env.sensors.registry import make_sensor

EVIL = "x/../../../../ESCAPED\x1b[31mRED|forged|row\n| fake | row |"


@pytest.fixture(scope="module")
def d3(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "d3.npz"
    return datasets.save(path, datasets.generate(3, seconds=1.0, progress=False))


@pytest.fixture(scope="module")
def sensor_file(tmp_path_factory) -> Path:
    return make_sensor("multibody").save(tmp_path_factory.mktemp("sensor") / "mb.pt")


def _renamed(src: Path, dst: Path, name: str) -> Path:
    payload = torch.load(src, weights_only=True)
    payload["name"] = name
    torch.save(payload, dst)
    return dst


# ------------------------------------------------------------------------- 1: labels
def test_label_sanitisers():
    assert file_label("x/../../../../ESCAPED") == "x_.._.._.._.._ESCAPED"
    assert file_label("../.hidden") == "_.hidden" and file_label("") == "unnamed"
    assert file_label("multibody-cal") == "multibody-cal"  # real names are unchanged
    assert printable("a\x1b[2Jb\r\nc\u202e") == "a\\x1b[2Jb\\r\\nc\\u202e"
    assert markdown_cell("a|b\nc") == "a\\|b\\nc"
    with pytest.raises(ValueError, match="outside"):
        path_inside("/tmp/out", "../x.png")
    assert path_inside("out", "a.png") == Path("out/a.png")


def test_a_sensor_name_is_a_label_never_a_path(tmp_path, sensor_file, capsys):
    """Probe 1: a name with ``/../`` wrote a figure four folders above --out; escape
    sequences, ``|`` and newlines went raw to the terminal and forged a leaderboard row."""
    evil = _renamed(sensor_file, tmp_path / "evil.pt", EVIL)
    out = tmp_path / "a" / "b" / "c" / "bench"
    args = ["benchmark", "--sensor", str(evil), "--suite", "smoke", "--scenario", "D3-4s",
            "--repeats", "1", "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    captured = capsys.readouterr()
    written = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*.png"))
    assert all(p.startswith("a/b/c/bench/") for p in written), written
    assert not list(tmp_path.rglob("ESCAPED*"))
    assert "reliability_x_.._.._.._.._ESCAPED_x1b_31mRED_forged_row_n__fake___row__.png" in {
        Path(p).name for p in written
    }
    md = (out / "leaderboard.md").read_text()
    assert "\x1b" not in md and "\x1b" not in captured.out + captured.err
    assert "| fake | row |" not in md  # the name stays inside its own cell
    row = next(line for line in md.splitlines() if "ESCAPED" in line and "learned" not in line)
    assert row.startswith("| x/../../../../ESCAPED\\x1b[31mRED\\|forged\\|row\\n\\| fake \\|")
    report = json.loads((out / "leaderboard.json").read_text())
    assert all("\x1b" not in label for label in report["sensors"])


def test_every_command_prints_a_loaded_name_harmlessly(tmp_path, sensor_file, d3, capsys):
    evil = _renamed(sensor_file, tmp_path / "evil.pt", "evil\x1b]0;pwned\x07\x1b[2J")
    from vsensor_env.sensors.pipeline import SensorPipeline

    assert SensorPipeline.load(evil).name == "evil\\x1b]0;pwned\\x07\\x1b[2J"
    assert main(["evaluate", "--sensor", str(evil), "--data", str(d3)]) == 0
    out = capsys.readouterr()
    assert "\x1b" not in out.out + out.err


# ---------------------------------------------------------------------- 2: credentials
def test_masked_url_hides_every_password():
    from zoo.tuning import has_credentials, masked_url, split_study_spec

    url = "postgresql://user:S3CRET@db-host:5432/optuna"
    assert masked_url(url) == "postgresql://user:***@db-host:5432/optuna"
    assert masked_url("postgresql://u:p%40ss@h/db?sslmode=require&password=x") == (
        "postgresql://u:***@h/db?sslmode=require&password=***"
    )
    assert masked_url("postgresql://user@host/db") == "postgresql://user@host/db"
    assert masked_url("runs/study.optuna-journal.log") == "runs/study.optuna-journal.log"
    assert masked_url("postgresql://u:p@h:notaport/db") == "postgresql://u:***@h:notaport/db"
    assert has_credentials(url) and has_credentials("postgresql://user@host/db")
    assert not has_credentials("sqlite:///x.db") and not has_credentials("j.log")
    # bench tune --study STORAGE@NAME: the user and password are not a study name.
    assert split_study_spec(url) == (url, "")
    assert split_study_spec(url + "@my-study") == (url, "my-study")
    assert split_study_spec("j.log@s") == ("j.log", "s")


def test_best_parameters_never_hold_the_password(tmp_path):
    from zoo.tuning import best_summary, export_best

    class Study:  # the two things best_summary reads from an Optuna study
        class best_trial:  # noqa: N801
            params, value, number, user_attrs = {"lr": 1e-3}, 0.1, 0, {}

    class Config:
        model, fixed_params, aggregate, k, pruner, study_name = "mlp", {}, "mean", 3, "none", "s"
        storage = "postgresql://user:S3CRET@db-host/optuna"

        class space:  # noqa: N801
            to_dict = staticmethod(lambda: {})

    counts = {"complete": 1, "pruned": 0, "failed": 0, "running": 0, "waiting": 0}
    out = export_best(best_summary(Study, Config, counts=counts), tmp_path / "best.json")
    assert "S3CRET" not in out.read_text()
    assert json.loads(out.read_text())["storage"] == "postgresql://user:***@db-host/optuna"
    assert stat.S_IMODE(out.stat().st_mode) == 0o600  # it names a database user


def test_bench_tune_never_echoes_the_password(capsys):
    url = "postgresql://user:S3CRET@127.0.0.1:1/optuna"  # nothing listens on port 1
    assert main(["bench", "tune", "--study", url]) == 2
    err = capsys.readouterr().err
    assert "S3CRET" not in err and "user:***@127.0.0.1:1" in err


# ----------------------------------------------------------------- 8: inputs kept safe
def test_train_refuses_to_overwrite_its_data(tmp_path, d3, capsys):
    data = Path(shutil.copy(d3, tmp_path / "d.npz"))
    before = data.read_bytes()
    assert main(["train", "--data", str(data), "--out", str(data), "--force"]) == 2
    assert "is the --data file" in capsys.readouterr().err
    assert data.read_bytes() == before


@pytest.mark.parametrize("which", ["video", "--truth", "--sensor", "--plot=video"])
def test_track_refuses_to_overwrite_an_input(tmp_path, sensor_file, capsys, which):
    video = tmp_path / "demo.mp4"
    video.write_bytes(b"not decoded: refused before")
    truth = tmp_path / "demo_truth.csv"
    truth.write_text("time_s\n0\n")
    sensor = Path(shutil.copy(sensor_file, tmp_path / "s.pt"))
    target = {"video": video, "--truth": truth, "--sensor": sensor, "--plot=video": video}[which]
    args = ["track", str(video), "--sensor", str(sensor), "--truth", str(truth), "--force"]
    if which == "--plot=video":
        args += ["--out", str(tmp_path / "f.csv"), "--plot", str(tmp_path / "demo.png")]
        (tmp_path / "demo.png").symlink_to(video)
    else:
        args += ["--out", str(target)]
    before = target.read_bytes()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"is the {which.split('=')[0] if '=' not in which else 'video'} file" in err
    assert target.read_bytes() == before


def test_evaluate_refuses_metrics_over_its_data(tmp_path, d3, capsys):
    data = Path(shutil.copy(d3, tmp_path / "metrics.json"))
    args = ["evaluate", "--sensor", "multibody", "--data", str(data), "--out", str(tmp_path)]
    assert main([*args, "--force"]) == 2
    assert "is the --data file" in capsys.readouterr().err
    assert np.load(data)["points"].shape[1] == 4  # still the dataset
