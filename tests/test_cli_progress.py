"""Progress on every long command, and one ``--quiet`` with one meaning on all of them."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from vsensor_env.cli import build_parser, main
from vsensor_env.commands._io import QUIET_HELP


def _commands() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_command_takes_the_one_quiet_flag() -> None:
    commands = _commands()
    assert len(commands) >= 16
    for name, command in commands.items():
        quiet = [a for a in command._actions if "--quiet" in a.option_strings]
        assert len(quiet) == 1, f"vsensor {name} has no --quiet"
        assert quiet[0].option_strings == ["--quiet"] and quiet[0].help == QUIET_HELP, name
        assert isinstance(quiet[0], argparse._StoreTrueAction) and quiet[0].dest == "quiet", name


def test_old_progress_spellings_warn(capsys) -> None:
    args = build_parser().parse_args(["generate", "--dataset", "1", "--out", "d.npz",
                                      "--no-progress"])  # fmt: skip
    assert args.quiet is True
    assert "--no-progress is deprecated; use --quiet" in capsys.readouterr().err


@pytest.fixture(autouse=True)
def bar_at_once(monkeypatch):
    """Bars from the first frame (they appear after 2 s of work; these runs are shorter)."""
    monkeypatch.setattr("vsensor_env._progress.DELAY_S", 0.0)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    out = tmp_path_factory.mktemp("progress") / "clip.mp4"
    assert main(["render", "--out", str(out), "--seconds", "1", "--quiet"]) == 0
    return out


def _bar(err: str, desc: str) -> str:
    """The last redraw of the tqdm bar ``desc`` (tqdm redraws with a carriage return)."""
    lines = [line for line in err.replace("\r", "\n").splitlines() if line.startswith(desc)]
    return lines[-1] if lines else ""


def test_render_shows_progress_and_quiet_turns_it_off(tmp_path, video, capsys) -> None:
    capsys.readouterr()  # the fixture's render was --quiet
    assert main(["render", "--out", str(tmp_path / "a.mp4"), "--seconds", "0.5"]) == 0
    captured = capsys.readouterr()
    assert "30/30" in _bar(captured.err, "render:"), captured.err
    assert "render:" not in captured.out  # stdout stays the result
    assert main(["render", "--out", str(tmp_path / "b.mp4"), "--seconds", "0.5", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "wrote" in captured.out


def test_checkerboard_views_show_progress(tmp_path, capsys) -> None:
    args = ["render", "--checkerboard", "--camera", "pinhole", "--width", "320", "--height",
            "240", "--views", "2"]  # fmt: skip
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert "2/2" in _bar(capsys.readouterr().err, "render:")
    assert main([*args, "--out", str(tmp_path / "b"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_track_shows_progress_and_quiet_turns_it_off(tmp_path, video, capsys) -> None:
    capsys.readouterr()
    args = ["track", str(video), "--sensor", "multibody", "--out"]
    main([*args, str(tmp_path / "a.csv")])
    assert "60/60" in _bar(capsys.readouterr().err, "track:")
    main([*args, str(tmp_path / "b.csv"), "--quiet"])
    assert "track:" not in capsys.readouterr().err
    a = np.loadtxt(tmp_path / "a.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(tmp_path / "b.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(a, b)  # quiet changes what is shown, not what is computed


def test_calibrate_markers_shows_progress_and_quiet_turns_it_off(tmp_path, video, capsys):
    capsys.readouterr()
    args = ["calibrate-markers", str(video), "--max-frames", "20", "--out"]
    assert main([*args, str(tmp_path / "a.json")]) == 0
    assert "20/20" in _bar(capsys.readouterr().err, "calibrate-markers:")
    assert main([*args, str(tmp_path / "b.json"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""


def test_a_short_run_prints_no_bar(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setattr("vsensor_env._progress.DELAY_S", 60.0)
    assert main(["render", "--out", str(tmp_path / "a.mp4"), "--seconds", "0.2"]) == 0
    assert capsys.readouterr().err == ""


def test_calibrate_camera_quiet_drops_the_image_lines(tmp_path, capsys) -> None:
    import cv2

    machine = tmp_path / "m.toml"
    assert main(["init", "--out", str(machine), "--quiet"]) == 0
    folder = tmp_path / "frames"
    folder.mkdir()
    cv2.imwrite(str(folder / "noise.png"), np.random.default_rng(0).integers(0, 255, (120, 160, 3),
                                                                             np.uint8))  # fmt: skip
    args = ["calibrate-camera", str(folder), "--board", "9x6", "--square-mm", "30",
            "--machine", str(machine), "--out", str(tmp_path / "cal.toml")]  # fmt: skip
    capsys.readouterr()
    assert main(args) == 2
    assert "[calibrate-camera] image 1/1: no board" in capsys.readouterr().err
    assert main([*args, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "[calibrate-camera]" not in err and len(err.strip().splitlines()) == 1  # the error


def test_perf_takes_quiet_before_or_after_its_target(tmp_path, monkeypatch, capsys) -> None:
    from vsensor_env.commands import perf

    # A target that prints what it was given (the real ones print figures, no progress).
    (tmp_path / "probe_target.py").write_text("def main(argv):\n    print(argv)\n    return 0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(perf.TARGETS, "probe", "probe_target")
    for argv in (["perf", "--quiet", "physics", "--seconds", "1"],
                 ["perf", "physics", "--seconds", "1", "--quiet"]):  # fmt: skip
        assert build_parser().parse_args(argv).target == "physics"
        args = build_parser().parse_args(argv)
        args.target = "probe"
        assert perf.run(args) == 0
        assert capsys.readouterr().out.strip() == "['--seconds', '1']"


def test_benchmark_stage_lines_follow_quiet(capsys) -> None:
    import argparse as ap

    from vsensor_env.commands.benchmark import _logger

    _logger(ap.Namespace(quiet=False))("scenario 1/2")
    assert capsys.readouterr().err == "[benchmark] scenario 1/2\n"
    _logger(ap.Namespace(quiet=True))("scenario 1/2")
    assert capsys.readouterr().err == ""


@pytest.mark.slow
@pytest.mark.parametrize(
    "argv",
    [["benchmark", "--sensor", "multibody", "--suite", "smoke", "--no-plots"],  # ~14 s
     ["reproduce", "--smoke", "--no-plots"]],  # ~50 s
    ids=["benchmark", "reproduce"],
)  # fmt: skip
def test_long_commands_print_nothing_on_stderr_with_quiet(tmp_path, capsys, argv) -> None:
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    assert "[" in capsys.readouterr().err  # their stage lines, e.g. [reproduce 0.1 s] ...
    assert main([*argv, "--out", str(tmp_path / "b"), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and captured.out


def test_train_shows_epochs_and_quiet_turns_them_off(tmp_path, capsys) -> None:
    data = tmp_path / "d2.npz"
    assert main(["generate", "--dataset", "2", "--seconds", "10", "--out", str(data),
                 "--quiet"]) == 0  # fmt: skip
    train = ["train", "--data", str(data), "--model", "mlp", "--max-epochs", "2"]
    capsys.readouterr()
    assert main([*train, "--out", str(tmp_path / "a.pt")]) == 0
    assert "2/2" in _bar(capsys.readouterr().err, "mlp:")
    assert main([*train, "--out", str(tmp_path / "b.pt"), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert "epoch" not in captured.err and "wrote" in captured.out


def test_a_one_sensor_command_refuses_a_second_sensor(tmp_path, capsys) -> None:
    """argparse keeps the last of a repeated option: evaluate scored only the second."""
    for argv in (["evaluate", "--data", "d.npz"], ["track", "v.mp4"], ["watch", "v.mp4"]):
        with pytest.raises(SystemExit) as stop:
            main([*argv, "--sensor", "kalman", "--sensor", "multibody"])
        assert stop.value.code == 2
        err = capsys.readouterr().err
        assert "--sensor given twice ('kalman' and 'multibody')" in err, argv
        assert "vsensor benchmark --sensor A --sensor B" in err
