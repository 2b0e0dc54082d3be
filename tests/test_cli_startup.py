"""The command line starts without importing what only some commands need: scipy.signal (the
multibody sensor's Butterworth filter) and scipy.optimize (the batch self-calibration) take
about 2.5 s to import, and every ``vsensor`` call paid them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("scipy.signal", "scipy.optimize", "torch")


def _imported(code: str) -> dict[str, bool]:
    probe = (
        f"{code}\nimport json, sys\nprint(json.dumps({{m: m in sys.modules for m in {HEAVY!r}}}))"
    )
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


def test_help_imports_neither_scipy_signal_nor_optimize_nor_torch() -> None:
    code = (
        "import contextlib, io\nfrom vsensor_env.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    main(['--help'])"
    )
    assert _imported(code) == dict.fromkeys(HEAVY, False)


@pytest.mark.parametrize(
    ("sensor", "needs"),
    [
        ("kalman", ()),
        ("multibody", ("scipy.signal", "scipy.optimize")),
        ("kalman-smoother", ("scipy.optimize",)),
    ],
)
def test_a_sensor_imports_what_its_own_stages_need(sensor: str, needs: tuple) -> None:
    code = (
        "import numpy as np\nfrom vsensor_env.sensors import make_sensor\n"
        f"s = make_sensor({sensor!r})\n"
        "t = np.linspace(0, 2, 120); p = np.c_[20 * np.cos(6 * t), 20 * np.sin(6 * t)]\n"
        "s.predict(np.c_[p, p + 60.0])"
    )
    got = _imported(code)
    assert got == {m: m in needs for m in HEAVY}, got
