"""The distribution: a wheel built from the tree has the license file, the PEP 561 markers, the
version written once (vsensor_env.__version__), and setuptools has nothing to warn about."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import vsensor_env

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> tuple[zipfile.ZipFile, str]:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-v", "--no-deps", "--no-build-isolation",
         str(ROOT), "-w", str(out)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    (whl,) = out.glob("fourbarvision-*.whl")
    return zipfile.ZipFile(whl), proc.stdout + proc.stderr


def test_wheel_has_license_typing_markers_and_one_version(wheel) -> None:
    whl, _ = wheel
    names = set(whl.namelist())
    assert "vsensor_env/py.typed" in names and "zoo/py.typed" in names
    (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
    text = whl.read(meta).decode()
    assert f"Version: {vsensor_env.__version__}\n" in text
    assert "License-Expression: MIT" in text
    (lic,) = [n for n in names if n.endswith(".dist-info/licenses/LICENSE")]
    assert whl.read(lic).decode().startswith("MIT License")
    assert (
        "version ="
        not in (ROOT / "pyproject.toml")
        .read_text()
        .split("[project]")[1]
        .split("[project.optional-dependencies]")[0]
    ), "the version is written once, in vsensor_env/__init__.py"


def test_setuptools_does_not_warn_about_the_license(wheel) -> None:
    _, log = wheel
    assert "SetuptoolsDeprecationWarning" not in log, log[-3000:]
