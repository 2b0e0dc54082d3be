"""The README, docs/your_machine.md and the package-index page run as written, from an empty folder.

Every ```python block of the README and every `vsensor` line of the ```bash blocks of both run
as a new user would run them. Durations are shortened only with options the commands have
(appended to the line, e.g. ``--max-epochs 2``), never by editing the text; what the user
brings (their edit of the machine file, their checkerboard video, their machine's video) is
made here with vsensor's own commands. The long ones (reproduce, the README's sensor
snippet, the detailed your-machine sections) are marked slow; the rest runs in CI.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from vsensor_env.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
YOUR_MACHINE = ROOT / "docs" / "your_machine.md"

#: command -> options appended to shorten it (they exist; the later value wins in argparse)
SHORTER: dict[str, list[str]] = {
    "train": ["--max-epochs", "2"],
}
#: blocks that need what a test machine has not: (text in the block, why)
NEEDS_HARDWARE = [("rtsp://", "a network camera (the live stream)")]


def fenced(path: Path, lang: str) -> list[str]:
    """The fenced code blocks of ``lang`` in ``path``, in order."""
    return re.findall(rf"^```{lang}\n(.*?)^```", path.read_text(), flags=re.S | re.M)


def vsensor_lines(block: str) -> list[list[str]]:
    """The ``vsensor`` command lines of a bash block (continuations joined, comments off)."""
    text = block.replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        argv = shlex.split(line, comments=True)
        if argv and argv[0] in ("vsensor", ".venv/bin/vsensor"):
            out.append(argv[1:])
        elif "vsensor" in argv:  # "bash .ci/install && .venv/bin/vsensor ...": the command
            out.append(argv[argv.index(".venv/bin/vsensor") + 1 :])
    return out


def _users_inputs(argv: list[str]) -> None:
    """What a user brings before a line: their camera edit, their board and machine videos."""
    cmd = argv[0]
    if cmd == "calibrate-camera" and not Path(argv[1]).exists():
        machine = argv[argv.index("--machine") + 1]
        board = ["--board", "9x6", "--square-mm", "30", "--views", "8"]
        assert main(["render", "--checkerboard", *board, "--machine", machine,
                     "--out", argv[1]]) == 0  # fmt: skip
    if cmd == "calibrate-markers" and not Path(argv[1]).exists():  # a clip of the machine
        machine = argv[argv.index("--machine") + 1] if "--machine" in argv else None
        extra = ["--machine", machine] if machine else []
        assert main(["render", *extra, "--seconds", "2", "--out", argv[1]]) == 0
    if cmd == "track" and not Path(argv[1]).exists():
        machine = argv[argv.index("--machine") + 1] if "--machine" in argv else None
        extra = ["--machine", machine] if machine else []
        assert main(["render", *extra, "--seconds", "3", "--out", argv[1]]) == 0


def _after(argv: list[str]) -> None:
    if argv[0] == "init":  # the user's edit: a real lens (calibrate-camera needs a pinhole)
        path = Path(argv[argv.index("--out") + 1])
        text = path.read_text().replace('model = "orthographic"', 'model = "pinhole"', 1)
        path.write_text(text)


def run_lines(lines: list[list[str]], *, shorten: dict[str, list[str]] | None = None) -> None:
    extra = {**SHORTER, **(shorten or {})}
    for argv in lines:
        _users_inputs(argv)
        full = [*argv, *extra.get(argv[0], [])]
        assert main(full) == 0, f"vsensor {shlex.join(full)} failed"
        _after(argv)


def _run_python(code: str, cwd: Path, timeout: float) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]


def _readme_python() -> tuple[list[str], str]:
    """(fast blocks, the sensor snippet); hardware blocks left out with their reason."""
    blocks = [b for b in fenced(README, "python")
              if not any(key in b for key, _ in NEEDS_HARDWARE)]  # fmt: skip
    (snippet,) = [b for b in blocks if "train_sensor(" in b]
    return [b for b in blocks if b is not snippet], snippet


def test_every_readme_python_block_is_run_or_says_why_not() -> None:
    blocks = fenced(README, "python")
    fast, snippet = _readme_python()
    skipped = [b for b in blocks if any(key in b for key, _ in NEEDS_HARDWARE)]
    assert len(fast) + 1 + len(skipped) == len(blocks) >= 5


def test_readme_python_blocks_run_as_written(tmp_path) -> None:
    fast, _ = _readme_python()
    _run_python("\n".join(fast), tmp_path, timeout=300)


@pytest.mark.slow
def test_readme_sensor_snippet_runs_as_written(tmp_path) -> None:
    """The sensor snippet in full (about 2-3 min on 2 cores: its timing is the issue's)."""
    fast, snippet = _readme_python()
    _run_python(fast[0] + "\n" + snippet, tmp_path, timeout=900)


def test_readme_your_machine_and_benchmark_lines_run(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    blocks = fenced(README, "bash")
    (machine,) = [b for b in blocks if "vsensor init" in b]
    (bench,) = [b for b in blocks if "vsensor benchmark" in b]
    run_lines(vsensor_lines(machine), shorten={"generate": ["--seconds", "20"]})
    run_lines(vsensor_lines(bench))
    assert Path("forces.csv").is_file() and Path("runs/bench/leaderboard.md").is_file()


@pytest.mark.slow
def test_readme_quick_start_main_job(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    (quick,) = [b for b in fenced(README, "bash") if "reproduce" in b]
    run_lines(vsensor_lines(quick))
    assert Path("runs/quick/report.md").is_file()


@pytest.mark.slow
def test_your_machine_doc_lines_run(tmp_path, monkeypatch) -> None:
    """Each section of docs/your_machine.md in order; the overview first, in its own folder."""
    overview, *sections = fenced(YOUR_MACHINE, "bash")
    first, rest = tmp_path / "overview", tmp_path / "sections"
    first.mkdir()
    rest.mkdir()
    monkeypatch.chdir(first)
    run_lines(vsensor_lines(overview), shorten={"generate": ["--seconds", "20"]})
    for name in ("machine.toml", "my_video.mp4"):
        (rest / name).write_bytes((first / name).read_bytes())
    monkeypatch.chdir(rest)
    for block in sections:
        run_lines(vsensor_lines(block), shorten={"generate": ["--seconds", "20"]})


PACKAGE_INDEX = ROOT / "docs" / "package_index.md"


def test_package_index_page_is_the_declared_readme_without_relative_links() -> None:
    """The index renders the declared readme alone: README.md's relative links and images
    would break there, so the page it shows has none."""
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["readme"] == "docs/package_index.md"
    text = PACKAGE_INDEX.read_text()
    targets = re.findall(r"\]\(([^)]*)\)", text) + re.findall(r"<img[^>]*src=\"([^\"]*)", text)
    assert [t for t in targets if not t.startswith(("https://", "http://"))] == []


def test_package_index_page_runs_as_written(tmp_path, monkeypatch) -> None:
    """Its commands and its Python block, from an empty folder (reproduce is the README's
    main job, run by the slow quick-start test)."""
    monkeypatch.chdir(tmp_path)
    (bash,) = [b for b in fenced(PACKAGE_INDEX, "bash") if "vsensor" in b]
    lines = [argv for argv in vsensor_lines(bash) if argv[0] != "reproduce"]
    assert [argv[0] for argv in lines] == ["init", "check", "render", "track"]
    run_lines(lines, shorten={"render": ["--seconds", "3"]})
    assert Path("forces.csv").is_file()
    (python,) = fenced(PACKAGE_INDEX, "python")
    _run_python(python, tmp_path, timeout=300)
