"""vsensor calibrate-camera writes its result into the user's machine file in place: their
comments and layout stay (tomlkit), only the calibrated camera keys change."""

from __future__ import annotations

import re
from pathlib import Path

from vsensor_env.cli import main
from vsensor_env.commands.calibrate_camera import _write_calibrated
from vsensor_env.machine import Machine


def _user_file(tmp_path: Path) -> Path:
    path = tmp_path / "machine.toml"
    assert main(["init", "--out", str(path)]) == 0
    text = path.read_text()
    text = re.sub(r'^model = "orthographic"', 'model = "pinhole"', text, count=1, flags=re.M)
    text = text.replace("[camera]\n", "[camera]\n# our Basler on the press, mounted 2025-03\n")
    path.write_text(text.replace("[drive]\n", "[drive]  # the VFD's limits\n"))
    return path


def test_calibration_keeps_the_users_comments(tmp_path) -> None:
    path = _user_file(tmp_path)
    machine = Machine.from_file(path)
    calibrated = machine.with_camera(
        focal_px=1201.5, principal_px=[1119.0, 600.5],
        distortion={"k1": -0.05, "k2": 0.0, "p1": 0.0, "p2": 0.0, "k3": 0.0},
        calibration={"rms_px": 0.12, "views": 10, "board": [9, 6, 30.0], "source": "board",
                     "created": "2026-12-22T00:00:00+00:00"},
    )  # fmt: skip
    header = "Camera calibrated by vsensor calibrate-camera from board: 10 views."
    _write_calibrated(calibrated, path, source=path, header=header)
    text = path.read_text()
    assert "# our Basler on the press, mounted 2025-03" in text
    assert "[drive]  # the VFD's limits" in text
    assert Machine.from_file(path).to_dict() == calibrated.to_dict()
    _write_calibrated(calibrated, path, source=path, header=header)  # recalibrating
    assert path.read_text().count("# Camera calibrated by") == 1
