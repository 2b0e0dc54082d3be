"""Bad input and faults at the command line (issue 14): Ctrl-C, lost or half-written output,
late or raw errors. Every failure is a one-line error before the work, or correct behaviour."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from vsensor_env import datasets
from vsensor_env.cli import main
from vsensor_env.commands._io import check_output

LINUX = sys.platform.startswith("linux")


@pytest.fixture(scope="module")
def d3(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "d3.npz"
    return datasets.save(path, datasets.generate(3, seconds=1.0, progress=False))


def _no_work(*args, **kwargs):
    raise AssertionError("the command started its work before checking its input")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ------------------------------------------------------------------ Ctrl-C (fault injection)
def _group_members(pgid: int) -> list[str]:
    """Live (not zombie) processes of a process group, as ``"pid command line"``."""
    out = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            fields = stat[stat.rindex(")") + 2 :].split()
            if int(fields[2]) == pgid and fields[0] != "Z":
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
                out.append(f"{pid} {cmdline.decode()}")
        except (OSError, ValueError):
            continue  # exited meanwhile
    return out


def _frames_done(log: Path) -> int:
    """Frames the generate progress bar has counted so far (0 before it shows)."""
    done = re.findall(r"(\d+)/180000", log.read_text(errors="replace"))
    return max(map(int, done), default=0)


def _live_members(pgid: int) -> list[str]:
    """The group's live processes, after giving the resource tracker 5 s to see its pipe
    close and exit."""
    left = _group_members(pgid)
    for _ in range(50):
        if not left:
            break
        time.sleep(0.1)
        left = _group_members(pgid)
    return left


@contextmanager
def _generating(tmp_path: Path):
    """``vsensor generate --dataset 2 --workers 2`` in its own process group, yielded once
    both workers run episodes (two are done: the progress bar counts them); killed at the
    end whatever happened. Yields ``(process, log file)``."""
    out = tmp_path / "d2.npz"
    cmd = [sys.executable, "-m", "vsensor_env.cli", "generate", "--dataset", "2",
           "--seconds", "3000", "--workers", "2", "--out", str(out)]  # fmt: skip
    log = tmp_path.parent / f"{tmp_path.name}.log"
    with log.open("w") as fh:
        proc = subprocess.Popen(
            cmd, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True,
            # A terminal's Ctrl-C: SIGINT at its default, whatever the test runner inherited.
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while _frames_done(log) < 2 * 1800:
            assert proc.poll() is None, log.read_text()
            assert time.monotonic() < deadline, "the workers never got going"
            time.sleep(0.05)
        assert sum("spawn_main" in c for c in _group_members(proc.pid)) == 2
        assert proc.poll() is None, "generation ended before the fault; make it longer"
        yield proc, log
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


@pytest.mark.skipif(not LINUX, reason="process groups and /proc")
def test_ctrl_c_stops_generate_workers_at_once_and_leaves_nothing(tmp_path):
    """SIGINT to the whole process group, as a terminal sends it: the command exits within
    10 s, no worker (nor the resource tracker) outlives it, and no output or temporary file
    is left. It used to print "interrupted" and wait forever for the workers."""
    with _generating(tmp_path) as (proc, log):
        os.killpg(proc.pid, signal.SIGINT)
        start = time.monotonic()
        rc = proc.wait(timeout=10)
        assert time.monotonic() - start < 10
        assert rc == 130
        assert _live_members(proc.pid) == []
        assert list(tmp_path.iterdir()) == []  # no dataset, no temporary file
        text = log.read_text()
        assert "interrupted" in text and "Traceback" not in text


@pytest.mark.skipif(not LINUX, reason="process groups and /proc")
def test_a_killed_worker_stops_generate_with_a_clear_error(tmp_path):
    """A worker killed from outside (the OOM killer, say): one line, the other worker
    stopped, nothing written; it used to end in a BrokenProcessPool traceback."""
    with _generating(tmp_path) as (proc, log):
        worker = next(m for m in _group_members(proc.pid) if "spawn_main" in m)
        os.kill(int(worker.split()[0]), signal.SIGKILL)
        assert proc.wait(timeout=10) == 2
        assert _live_members(proc.pid) == []
        assert list(tmp_path.iterdir()) == []
        text = log.read_text()
        assert "error: a generation worker died" in text and "Traceback" not in text


# ------------------------------------------------------------------ outputs checked first
def test_generate_checks_its_output_before_the_work(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(datasets, "generate", _no_work)
    base = ["generate", "--dataset", "3", "--seconds", "0.5", "--no-progress"]
    # A folder as --out (even with --force) gave a traceback after the work.
    assert main([*base, "--out", str(tmp_path), "--force"]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "no" / "d.npz")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "d.npz").write_bytes(b"old")
    assert main([*base, "--out", str(tmp_path / "d.npz")]) == 2
    assert "pass --force" in capsys.readouterr().err


@pytest.mark.skipif(not LINUX, reason="/proc takes no files")
def test_an_output_folder_that_takes_no_files_is_refused_up_front():
    with pytest.raises(ValueError, match="does not take new files"):
        check_output("/proc/d.npz", force=False)


def test_generate_episode_seconds_nan_is_a_clear_error():
    with pytest.raises(ValueError, match="episode_seconds=nan must give at least one frame"):
        datasets.generate(3, seconds=1.0, episode_seconds=float("nan"), progress=False)


# ------------------------------------------------------------------ loaders
def test_loaders_say_directory_and_truncated(d3, tmp_path, capsys):
    with pytest.raises(ValueError, match="is a directory"):
        datasets.load(tmp_path)
    with pytest.raises(ValueError, match="is a directory"):
        datasets.save(tmp_path, datasets.load(d3))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(d3.read_bytes()[:20_000])
    # load_windows raised a raw zipfile.BadZipFile: now the dataset loader's error.
    with pytest.raises(ValueError, match="cut.npz: truncated or corrupt dataset file"):
        datasets.load_windows(cut)
    X, y = datasets.make_windows(np.zeros((20, 4)), np.zeros((20, 4)), window=5)
    np.savez(tmp_path / "win.npz", X=X, y=y)
    cut_windows = tmp_path / "cutwin.npz"
    cut_windows.write_bytes((tmp_path / "win.npz").read_bytes()[:900])
    with pytest.raises(ValueError, match="truncated or corrupt"):
        datasets.load_windows(cut_windows)
    # ... and vsensor train and tune say so too, instead of a BadZipFile traceback.
    for bad in (cut, cut_windows):
        assert main(["train", "--data", str(bad), "--out", str(tmp_path / "m.pt")]) == 2
        assert "truncated or corrupt" in capsys.readouterr().err
        assert main(["tune", "--data", str(bad), "--out", str(tmp_path / "b.json")]) == 2
        assert "truncated or corrupt" in capsys.readouterr().err
    assert not list(tmp_path.glob("b*"))  # no study journal, no result
    assert main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "m.pt")]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert not (tmp_path / "m.pt").exists()


def test_train_window_is_checked_and_used(d3, tmp_path, capsys):
    """Fixed on main (a 5-frame model for --window 0; --window 9 ignored on windows); kept."""
    out = tmp_path / "m.pt"
    assert main(["train", "--data", str(d3), "--window", "0", "--out", str(out)]) == 2
    assert "--window 0 must be an integer >= 1" in capsys.readouterr().err
    X, y = datasets.make_windows(np.ones((40, 4)), np.ones((40, 4)), window=5)
    np.savez(tmp_path / "win.npz", X=X, y=y)
    args = ["train", "--data", str(tmp_path / "win.npz"), "--window", "9", "--out", str(out)]
    assert main(args) == 2
    assert "holds 5-frame windows" in capsys.readouterr().err
    assert not out.exists()
    out.write_text("my model")  # also fixed on main: never overwritten without --force
    assert main(["train", "--data", str(d3), "--out", str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err and out.read_text() == "my model"


def test_sensor_files_get_the_umask_permissions(tmp_path):
    from vsensor_env.sensors.registry import make_sensor

    path = make_sensor("multibody").save(tmp_path / "mb.pt")
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask()  # not mkstemp's 0600
    from zoo.models import MLPRegressor

    rng = np.random.default_rng(0)
    model = MLPRegressor(n_layers=1, n_neurons=4, max_epochs=1, batch_size=8, val_fraction=0.2)
    model.fit(rng.normal(size=(20, 2, 4)), rng.normal(size=(20, 4)))
    ckpt = model.save(tmp_path / "mlp.pt")
    assert Path(ckpt).stat().st_mode & 0o777 == 0o666 & ~_umask()


# ------------------------------------------------------------------ evaluate, track
def test_evaluate_never_overwrites_without_force(d3, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    args = ["evaluate", "--sensor", "multibody", "--data", str(d3), "--out"]
    assert main([*args, str(tmp_path / "file")]) == 2  # fixed on main: no traceback
    assert "is a file" in capsys.readouterr().err
    out = tmp_path / "eval"
    assert main([*args, str(out)]) == 0
    first = (out / "metrics.json").read_text()
    (out / "metrics.json").write_text("mine")
    assert main([*args, str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert (out / "metrics.json").read_text() == "mine"
    assert main([*args, str(out), "--force"]) == 0
    assert (out / "metrics.json").read_text() == first
    assert main(["evaluate", "--sensor", "multibody", "--data", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_track_checks_plot_and_truth_before_tracking(tmp_path, monkeypatch, capsys):
    import vsensor_env.apps.video as video

    monkeypatch.setattr(video, "track_video", _no_work)
    clip = tmp_path / "clip.mkv"
    clip.write_bytes(b"not decoded: the checks come first")
    args = ["track", str(clip), "--sensor", "multibody", "--out", str(tmp_path / "f.csv")]
    assert main([*args, "--plot", str(tmp_path / "no" / "p.png")]) == 2  # fixed on main
    assert "does not exist" in capsys.readouterr().err
    assert main([*args, "--truth", str(tmp_path / "none.csv")]) == 2
    assert "--truth" in capsys.readouterr().err
    (tmp_path / "meta.json").write_text('{\n  "video": "clip.mkv",\n  "fps": 60\n}')
    assert main([*args, "--truth", str(tmp_path / "meta.json")]) == 2
    assert "not a numeric CSV" in capsys.readouterr().err
    (tmp_path / "other.csv").write_text("time_s,F_xA_N\n0,1\n")
    assert main([*args, "--truth", str(tmp_path / "other.csv")]) == 2
    assert "has no column(s) ['F_yA_N'" in capsys.readouterr().err
    # A header alone: before, nothing was scored and nothing said (watch: "no frame has an
    # estimate", which was not the reason).
    (tmp_path / "empty.csv").write_text("time_s,F_xA_N,F_yA_N,F_xB_N,F_yB_N\n")
    assert main([*args, "--truth", str(tmp_path / "empty.csv")]) == 2
    assert "has no rows" in capsys.readouterr().err
    monkeypatch.undo()
    assert main(["track", str(tmp_path), "--sensor", "multibody", "--out", "x.csv"]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_unreadable_files_give_one_line_errors(d3, monkeypatch, capsys):
    def denied(path, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(datasets, "load", denied)
    assert main(["evaluate", "--sensor", "multibody", "--data", str(d3)]) == 2
    assert "error: [Errno 13] Permission denied" in capsys.readouterr().err


# ------------------------------------------------------------------ render
RENDER = ["render", "--seconds", "0.2", "--width", "320", "--height", "200"]


def test_render_never_overwrites_without_force(tmp_path, capsys):
    video = tmp_path / "r.mkv"
    assert main([*RENDER, "--out", str(video)]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["r.mkv", "r_meta.json", "r_truth.csv"]  # no temporary file left
    for p in tmp_path.iterdir():
        assert p.stat().st_mode & 0o777 == 0o666 & ~_umask()
    for name in names:  # any one of the three existing is enough to refuse
        others = [p for p in tmp_path.iterdir() if p.name != name]
        for p in others:
            p.unlink()
        assert main([*RENDER, "--out", str(video)]) == 2
        assert f"{name}' exists; pass --force" in capsys.readouterr().err
        assert main([*RENDER, "--out", str(video), "--force"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == names


def test_interrupted_render_leaves_no_partial_files(tmp_path, monkeypatch):
    from vsensor_env.apps.video import render_video
    from vsensor_env.vision.render import FrameRenderer

    video = tmp_path / "r.mkv"
    render_video(video, 0.1, width=320, height=200)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    calls = []
    draw = FrameRenderer.render

    def ctrl_c_at_frame_5(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return draw(self, *args, **kwargs)

    monkeypatch.setattr(FrameRenderer, "render", ctrl_c_at_frame_5)
    with pytest.raises(KeyboardInterrupt):
        render_video(video, 1.0, width=320, height=200, seed=1)
    # The old set is untouched, and nothing partial or temporary is left beside it.
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    with pytest.raises(KeyboardInterrupt):
        calls.clear()
        render_video(tmp_path / "new.mkv", 1.0, width=320, height=200)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--seed", "-1"], "seed=-1 must be a non-negative integer"),
        (["--fps", "1e6"], "mp4v encoder takes at most 65535 Hz"),
        (["--fps", "1e-3"], "frame_rate >= 12.57 Hz"),  # the physics limit, not OpenCV's
        (["--fps", "nan"], "fps=nan Hz must be positive"),
    ],
)
def test_render_numbers_are_checked(tmp_path, capsys, flags, message):
    assert main([*RENDER, "--out", str(tmp_path / "r.mp4"), *flags]) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--width", "100000", "--height", "100000"], "at most 8191 px"),  # was a MemoryError
        (["--camera", "pinhole", "--focal-length-px", "1e-9"], "P0 and P1 would overlap"),
    ],
)
def test_render_refuses_frames_it_cannot_encode_or_track(tmp_path, capsys, flags, message):
    assert main([*RENDER, "--out", str(tmp_path / "r.mp4"), *flags]) == 2
    assert message in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["train", "evaluate", "reproduce"])
def test_absurd_thread_counts_are_refused(d3, tmp_path, capsys, command):
    # torch.set_num_threads(100000) crashed vsensor train with a segmentation fault.
    args = {
        "train": ["train", "--data", str(d3), "--out", str(tmp_path / "m.pt")],
        "evaluate": ["evaluate", "--sensor", "multibody", "--data", str(d3)],
        "reproduce": ["reproduce", "--smoke", "--out", str(tmp_path / "run")],
    }[command]
    assert main([*args, "--threads", "100000"]) == 2
    assert "--threads=100000 must be between 1 and" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_reproduce_does_not_replace_a_previous_run_without_force(tmp_path, monkeypatch, capsys):
    import vsensor_env.apps.reproduce as app

    (tmp_path / "report.md").write_text("my run")
    monkeypatch.setattr(app, "reproduce", _no_work)
    assert main(["reproduce", "--smoke", "--out", str(tmp_path)]) == 2
    assert "report.md' exists; pass --force" in capsys.readouterr().err
    with pytest.raises(AssertionError, match="started its work"):
        main(["reproduce", "--smoke", "--out", str(tmp_path), "--force"])


def test_an_impossible_size_is_a_one_line_error(tmp_path, capsys):
    out = tmp_path / "big.npz"
    assert main(["generate", "--dataset", "3", "--seconds", "1e12", "--out", str(out)]) == 2
    assert "error: out of memory (Unable to allocate" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_perf_figures_are_written_whole_or_not_at_all(tmp_path):
    # A figure json cannot hold (a numpy scalar a perf target forgot to convert) fails while
    # json.dump is half-way through: the --out file is then absent, or as it was, never cut.
    import json

    from vsensor_env.commands._io import write_figures

    out = tmp_path / "figures.json"
    with pytest.raises(TypeError):
        write_figures(out, {"kalman_p50_us": 47.2, "bad": np.float32(1.0)})
    assert list(tmp_path.iterdir()) == []
    out.write_text('{"old": 1}')
    with pytest.raises(TypeError):
        write_figures(out, {"kalman_p50_us": 47.2, "bad": np.float32(1.0)})
    assert out.read_text() == '{"old": 1}' and list(tmp_path.iterdir()) == [out]
    write_figures(out, {"kalman_p50_us": 47.2})
    assert json.loads(out.read_text()) == {"kalman_p50_us": 47.2}
