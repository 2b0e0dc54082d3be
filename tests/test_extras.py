"""Optional dependency groups: tracking with a physics sensor needs neither torch nor
stable-baselines3 nor optuna; asking for a learned sensor without torch is a one-line error
that names the extra to install."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from vsensor_env.cli import main

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]

#: A python -c prelude that makes torch, stable-baselines3 and optuna uninstalled.
WITHOUT = """
import importlib.abc, sys
class _Gone(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in ("torch", "stable_baselines3", "optuna"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, _Gone())
"""


def _without(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", WITHOUT + code], cwd=cwd,
                          capture_output=True, text=True, timeout=300)  # fmt: skip


def test_core_dependencies_leave_out_torch_sb3_and_optuna() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = " ".join(project["dependencies"])
    assert not any(name in core for name in ("torch", "stable-baselines3", "optuna"))
    extras = project["optional-dependencies"]
    assert any(d.startswith("torch") for d in extras["learned"])
    assert "fourbarvision[all]" in extras["dev"]  # .ci/install still installs everything


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("extras")
    assert main(["render", "--out", str(folder / "v.mp4"), "--seconds", "1"]) == 0
    return folder / "v.mp4"


def _vsensor_without(argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return _without(f"from vsensor_env.cli import main; sys.exit(main({argv!r}))", cwd)


def test_track_with_a_physics_sensor_needs_no_torch(video) -> None:
    track = ["track", "v.mp4", "--out", "f.csv"]
    proc = _vsensor_without([*track, "--sensor", "kalman", "--plot", "f.png"], video.parent)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (video.parent / "f.png").is_file()
    proc = _vsensor_without([*track, "--sensor", "paper-model2", "--force"], video.parent)
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()  # one line, no traceback
    assert "needs torch" in line and "pip install 'fourbarvision[learned]'" in line


def test_python_api_names_the_extra(tmp_path) -> None:
    proc = _without("import zoo; zoo.make('mlp')", tmp_path)
    assert "zoo.make needs torch" in proc.stderr and "fourbarvision[learned]" in proc.stderr
    proc = _without("from vsensor_env.envs.sb3 import SB3VecEnv", tmp_path)
    assert "pip install 'fourbarvision[rl]'" in proc.stderr
    code = "from vsensor_env.sensors import make_sensor; make_sensor('kalman'); print('ok')"
    assert _without(code, tmp_path).stdout.strip() == "ok"
