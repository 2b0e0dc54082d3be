"""The camera's exposure has one owner, the machine file's ``camera.exposure_s`` (or
``--exposure-s``): it renders the motion blur and reaches the sensors' measurement model
through ``vsensor track``, on a real mp4."""

from __future__ import annotations

import numpy as np
import pytest

from vsensor_env.apps.video import FORCE_COLUMNS, read_csv_columns, render_video
from vsensor_env.machine import Machine, MachineFileError
from vsensor_env.machine.files import write_machine

EXPOSURE_S = 1.0 / 120.0


def test_machine_exposure_is_checked_against_the_frame_time():
    camera = {"width": 1120, "height": 600, "frame_rate": 60.0}
    assert Machine({"camera": camera}).exposure_s == 0.0
    assert Machine({"camera": {**camera, "exposure_s": EXPOSURE_S}}).exposure_s == EXPOSURE_S
    with pytest.raises(MachineFileError, match=r"camera\.exposure_s.*1 / camera\.frame_rate"):
        Machine({"camera": {**camera, "exposure_s": 0.02}})
    with pytest.raises(MachineFileError, match=r"camera\.exposure_s"):
        Machine({"camera": {**camera, "exposure_s": -0.001}})


def test_machine_exposure_blurs_the_render_and_track_models_it(tmp_path, capsys):
    from vsensor_env.cli import main

    machine = Machine({"camera": {"width": 1120, "height": 600, "exposure_s": EXPOSURE_S}})
    machine_file = write_machine(machine, tmp_path / "machine.toml")
    assert Machine.from_file(machine_file).exposure_s == EXPOSURE_S  # written and read back
    rep = render_video(tmp_path / "blur.mp4", 2.0, seed=3, machine=machine)
    truth = read_csv_columns(rep.truth_csv)
    ref = np.stack([truth[c] for c in FORCE_COLUMNS], axis=1)

    def worst(out: str, *flags: str) -> float:
        args = ["track", str(rep.video), "--sensor", "kalman", "--machine", str(machine_file)]
        assert main([*args, "--out", str(tmp_path / out), *flags]) == 0
        got = read_csv_columns(tmp_path / out)
        est = np.stack([got[c] for c in FORCE_COLUMNS], axis=1)
        err = est[30:] - ref[30:]
        return float((np.sqrt(np.nanmean(err**2, axis=0)) / np.ptp(ref, axis=0)).max())

    modelled = worst("machine.csv")  # the machine file's exposure
    ignored = worst("ignored.csv", "--exposure-s", "0")  # the flag overrides it
    assert modelled < 0.005 and modelled < 0.3 * ignored
    from vsensor_env.live.stream import LiveSensor

    for given, told in ((None, EXPOSURE_S), (0.0, 0.0)):  # vsensor watch: the same owner
        with LiveSensor(rep.video, "kalman", machine=machine, exposure_s=given) as live:
            assert live.sensor.estimator.exposure_s == told
    capsys.readouterr()
    assert main(["track", str(rep.video), "--sensor", "multibody", "--machine",
                 str(machine_file), "--out", str(tmp_path / "mb.csv")]) == 0  # fmt: skip
    assert "does not model the camera's 8.33333 ms exposure" in capsys.readouterr().err
