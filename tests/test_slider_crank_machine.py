"""Machine files of type slider-crank: init, check, errors, the env and the benchmark."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import tomllib

import vsensor_env  # noqa: F401  (registers the ids)
from vsensor_env.cli import main
from vsensor_env.evaluation.metrics import force_metrics
from vsensor_env.machine import Machine, MachineFileError, machine_report
from vsensor_env.physics.slider_crank import SliderCrankMechanism

PRESS = {"type": "slider-crank", "crank_length": 0.05, "rod_length": 0.2, "offset": -0.01,
         "guide_angle_deg": 90.0, "slider_mass": 1.5}  # fmt: skip


def test_init_writes_the_default_slider_crank_and_check_accepts_it(tmp_path, capsys):
    path = tmp_path / "press.toml"
    assert main(["init", "--type", "slider-crank", "--out", str(path)]) == 0
    machine = Machine.from_file(path)
    assert machine.mechanism == SliderCrankMechanism()
    assert 'type = "slider-crank"' in path.read_text()
    capsys.readouterr()
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    assert "slider-crank, stroke 0.1604 m" in out and "F_N" in out and "ok:" in out


def test_its_own_keys_build_the_mechanism_and_round_trip():
    machine = Machine({"mechanism": PRESS})
    mech = machine.mechanism
    assert isinstance(mech, SliderCrankMechanism)
    assert mech.guide_angle == pytest.approx(math.pi / 2)
    assert (mech.offset, mech.masses[2]) == (-0.01, 1.5)
    from vsensor_env.machine import machine_toml

    assert Machine(tomllib.loads(machine_toml(machine))) == machine
    report = machine_report(machine)
    assert set(report["peak_forces_N"]) == {"F_xA", "F_yA", "F_N"}
    # A vertical guide: the piston's weight rests on the crank, not on the guide.
    assert report["lengths_m"] == {"crank": 0.05, "rod": 0.2, "offset": -0.01}


@pytest.mark.parametrize(
    "change, match",
    [
        ({"rod_length": 0.05}, r"mechanism: the crank cannot turn fully.*rod_length=0.05"),
        ({"ground_length": 0.3}, r"mechanism.ground_length: unknown key in \[mechanism\] \(type"),
        ({"masses": [1, 1, 1]}, r"mechanism.slider_mass: given together with mechanism.masses"),
        ({"type": "slider"}, r"mechanism.type: 'slider'; allowed: \"four-bar\""),
        ({"guide_angle_deg": 400}, r"mechanism.guide_angle_deg: 400 is out of range"),
    ],
)
def test_bad_slider_crank_files_name_the_key(change, match):
    with pytest.raises(MachineFileError, match=match):
        Machine({"mechanism": {**PRESS, **change}})


def test_the_env_takes_the_machine_whole():
    env = gym.make("SliderCrankVision-v0", machine=Machine({"mechanism": PRESS}))
    obs, info = env.reset(seed=0)
    assert env.unwrapped.mechanism.masses[2] == 1.5
    assert info["reactions"].shape == (3,) and np.isfinite(obs).all()


def test_metrics_name_the_mechanism_s_forces():
    rng = np.random.default_rng(0)
    y = rng.normal(size=(50, 3))
    m = force_metrics(y, y + 0.1, names=SliderCrankMechanism.reaction_names)
    assert list(m) == ["F_xA", "F_yA", "F_N", "mean"]
    with pytest.raises(ValueError, match=r"shape \(n, 4\)"):
        force_metrics(y, y)  # the four-bar's by default


@pytest.mark.slow
def test_benchmark_runs_on_a_slider_crank_machine(tmp_path):
    path = tmp_path / "press.toml"
    assert main(["init", "--type", "slider-crank", "--out", str(path)]) == 0
    out = tmp_path / "bench"
    argv = ["benchmark", "--sensor", "kalman", "--scenario", "D3-s0", "--machine", str(path),
            "--out", str(out), "--no-plots"]  # fmt: skip
    assert main(argv) == 0
    board = (out / "leaderboard.md").read_text()
    assert "| kalman | physics | " in board and "n/a" not in board.split("| kalman |")[1][:40]
