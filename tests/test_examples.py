"""Every script in examples/ runs top to bottom with its fast smoke option (as CI does).

Each known script has its smoke arguments and the text its output must contain; a script that
is not listed here is still run with ``--smoke`` (so a new example is covered at once).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

#: script -> (extra arguments after --smoke, with {tmp} for a scratch folder; expected output)
KNOWN: dict[str, tuple[list[str], list[str]]] = {
    "sb3_speed_tracking.py": ([], ["PPO,", "trained", "zero", "random"]),
    "sb3_vector_env.py": ([], ["env steps/s", "PPO,", "trained", "2 rev/s", "random"]),
    "track_video.py": (["--out-dir", "{tmp}/tv"], ["tracking error", "RMSE"]),
    # no --out: the default runs/sensor.pt in a fresh folder (it crashed: no runs/)
    "train_sensor.py": ([], ["NRMSE", "equal to batch", "saved and reloaded runs/sensor.pt"]),
    "reproduce_paper.py": (
        [],
        ["Multibody", "R²", "| Model 2 (paper) | 2.384 |", "Model 2 beats Model 1 on:"],
    ),
}


def _scripts() -> list[str]:
    return sorted(p.name for p in EXAMPLES.glob("*.py"))


def test_every_documented_example_exists() -> None:
    missing = sorted(set(KNOWN) - set(_scripts()))
    assert not missing, f"examples listed in KNOWN but missing from examples/: {missing}"


@pytest.mark.parametrize("name", _scripts())
def test_example_runs_with_its_smoke_flag(name: str, tmp_path: Path) -> None:
    script = EXAMPLES / name
    extra, expected = KNOWN.get(name, ([], []))
    args = [a.replace("{tmp}", str(tmp_path)) for a in extra]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    proc = subprocess.run(
        [sys.executable, str(script), "--smoke", *args],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=tmp_path,  # examples must not need the repository as working directory
        env=env,
    )
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    for text in expected:
        assert text in proc.stdout, f"{name} output lacks {text!r}:\n{proc.stdout[-2000:]}"
