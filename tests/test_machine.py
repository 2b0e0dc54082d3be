"""Machine files: the template is the default env, every error names its key, the figures of
``vsensor check`` are the closed form's, and the env, datasets and sensors take a machine."""

from __future__ import annotations

import json
import re

import cv2
import gymnasium as gym
import numpy as np
import pytest

import vsensor_env  # noqa: F401  (registers the envs)
from vsensor_env.cli import main
from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
from vsensor_env.machine import (
    Machine,
    MachineFileError,
    machine_report,
    machine_toml,
    write_machine,
)
from vsensor_env.physics.dynamics import inverse_dynamics
from vsensor_env.physics.mechanism import FourBarMechanism, uniform_bar
from vsensor_env.physics.motion import REV_PER_S

#: The second linkage of the docs: ground 0.45, crank 0.10, coupler 0.40, rocker 0.35 m, a
#: 40 x 15 mm section, a pinhole camera with k1 = -0.2 at 30 fps (half of 1920 x 1080 here).
PRESS = {
    "name": "press",
    "mechanism": {
        "ground_length": 0.45, "crank_length": 0.10, "coupler_length": 0.40,
        "rocker_length": 0.35, "bars": {"section": [0.04, 0.015], "density": 7850.0},
    },
    "camera": {
        "model": "pinhole", "width": 960, "height": 540, "frame_rate": 30.0, "focal_px": 1200.0,
        "distortion": {"k1": -0.2},
        "pose": {"Xc": 45.55, "Yc": -1585.0, "Zc": 80.14, "roll": 0.0, "Xt": 45.55,
                 "Yt": 15.0, "Zt": 80.14},
    },
}  # fmt: skip


def _with(base: dict, path: str, value) -> dict:
    """A deep copy of ``base`` with the dotted key set (None: removed)."""
    data = json.loads(json.dumps(base))
    *tables, key = path.split(".")
    node = data
    for t in tables:
        node = node.setdefault(t, {})
    if value is None:
        node.pop(key, None)
    else:
        node[key] = value
    return data


def test_init_template_loads_back_to_exactly_the_default_env(tmp_path, capsys):
    path = tmp_path / "machine.toml"
    assert main(["init", "--out", str(path)]) == 0
    machine = Machine.from_file(path)
    assert machine == Machine.default()
    assert machine.mechanism == FourBarMechanism()
    env_file, env_default = FourBarVisionEnv(machine=path), FourBarVisionEnv()
    assert repr(env_file.camera) == repr(env_default.camera)
    assert env_file.mechanism == env_default.mechanism
    assert (env_file.frame_rate, env_file.min_crank_speed, env_file.max_crank_speed) == (
        env_default.frame_rate, env_default.min_crank_speed, env_default.max_crank_speed,
    )  # fmt: skip
    a, b = env_file.reset(seed=5)[0], env_default.reset(seed=5)[0]
    for k in range(20):
        action = np.array([np.sin(k)], np.float32)
        a, b = env_file.step(action)[0], env_default.step(action)[0]
    assert np.array_equal(a, b)
    assert main(["init", "--out", str(path)]) == 2  # never overwritten without --force
    assert "exists" in capsys.readouterr().err


def test_toml_and_json_round_trips(tmp_path):
    press = Machine.from_dict(PRESS)
    for suffix in (".toml", ".json"):
        write_machine(press, tmp_path / f"m{suffix}")
        assert Machine.from_file(tmp_path / f"m{suffix}") == press
    explicit = _with(PRESS, "mechanism.bars", None)
    explicit["mechanism"].update(masses=[0.5, 2.0, 1.5], inertias=[4e-4, 0.03, 0.02],
                                 com_fractions=[0.5, 0.4, 0.6])  # fmt: skip
    m = Machine.from_dict(explicit)
    write_machine(m, tmp_path / "e.toml")
    again = Machine.from_file(tmp_path / "e.toml")
    assert again == m and again.mechanism.com_fractions == (0.5, 0.4, 0.6)
    text = machine_toml(m)
    assert "\n# masses = " not in text and "\n[mechanism.bars]\n" not in text


def test_bars_give_uniform_bar_masses_and_the_env_takes_the_machine(tmp_path):
    press = Machine.from_dict(PRESS)
    for length, mass, inertia in zip(
        (0.10, 0.40, 0.35), press.mechanism.masses, press.mechanism.inertias
    ):
        assert (mass, inertia) == uniform_bar(length, (0.04, 0.015), 7850.0)
    path = write_machine(press, tmp_path / "press.toml")
    env = gym.make("FourBarVision-v0", machine=str(path))
    _, info = env.reset(seed=0)
    base = env.unwrapped
    assert base.mechanism == press.mechanism and base.frame_rate == 30.0
    assert base.camera.lens.k1 == -0.2 and base.camera.focal_px == 1200.0
    assert base.max_crank_speed == pytest.approx(4 * REV_PER_S)
    with pytest.raises(ValueError, match="sets frame_rate; do not also pass frame_rate=25"):
        FourBarVisionEnv(machine=press, frame_rate=25.0)
    paper = gym.make("FourBarVisionPaper-v0", machine=press)
    paper.reset(seed=1)
    assert paper.unwrapped.camera.lens is not None


@pytest.mark.parametrize(
    "path, value, key, words",
    [
        # A non-Grashof linkage: no link turns fully.
        ("mechanism.crank_length", 0.35, "mechanism", "non-Grashof"),
        # Grashof, but the crank is not the shortest link: it cannot turn.
        ("mechanism.rocker_length", 0.04, "mechanism", "Grashof rocker-crank"),
        ("mechanism.masses", [-1.0, 2.0, 1.5], "mechanism.masses[0]", "out of range"),
        ("camera.focal_lenght", 1200.0, "camera.focal_lenght", "unknown key in [camera]"),
        ("colour", "red", "colour", "unknown key in the top level"),
        ("camera.pose.Yc", -400.0, "camera.pose", "cannot see the whole linkage"),
        ("camera.pose.Yc", 15.0, "camera.pose", "coincides with the target"),
        ("camera.distortion.k1", -3.0, "camera.distortion", "folds the image"),
        ("camera.distortion.k9", 0.1, "camera.distortion.k9", "unknown key"),
        ("camera.width", 10, "camera.width", "[16, 16384]"),
        ("camera.principal_px", [2000.0, 270.0], "camera.principal_px[0]", "outside the image"),
        ("mechanism.pivot_b", [0.45, 0.1], "mechanism.pivot_b", "[ground_length, 0]"),
        ("mechanism.bars.density", 0.0, "mechanism.bars.density", "(0, 30000]"),
        ("drive.max_crank_speed_rev_s", 15.0, "drive.max_crank_speed_rev_s", "(min_crank"),
        ("markers.colors", ["red", "orange", "blue"], "markers.colors", "60 deg apart"),
        ("mechanism.branch", 0, "mechanism.branch", "+1 or -1"),
    ],
)
def test_bad_files_name_the_key_and_what_is_allowed(path, value, key, words):
    data = _with(PRESS, path, value)
    if path == "mechanism.masses":  # explicit masses replace the bars
        data["mechanism"].pop("bars")
        data["mechanism"]["inertias"] = [4e-4, 0.03, 0.02]
    with pytest.raises(MachineFileError) as err:
        Machine.from_dict(data, source="m.toml")
    message = str(err.value)
    assert message.startswith(f"m.toml: {key}: "), message
    assert words in message and "allowed" in message, message


def test_more_bad_files(tmp_path):
    orthographic = _with(PRESS, "camera.model", "orthographic")
    orthographic["camera"].pop("focal_px")
    with pytest.raises(MachineFileError, match=r"camera.distortion.k1: -0.2 for camera.model"):
        Machine.from_dict(orthographic)
    both = _with(PRESS, "mechanism.masses", [1.0, 1.0, 1.0])
    with pytest.raises(MachineFileError, match="mechanism.bars: given together with"):
        Machine.from_dict(both)
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nwidth = \n")
    with pytest.raises(MachineFileError, match="not valid TOML"):
        Machine.from_file(bad)
    with pytest.raises(FileNotFoundError, match="vsensor init"):
        Machine.from_file(tmp_path / "none.toml")


def test_check_prints_the_closed_form_forces_and_writes_a_preview(tmp_path, capsys):
    path = write_machine(Machine.from_dict(PRESS), tmp_path / "press.toml")
    assert main(["check", str(path)]) == 0
    printed = capsys.readouterr().out
    assert "Grashof crank-rocker" in printed and "ok: the machine file is valid" in printed
    mech = Machine.from_dict(PRESS).mechanism
    theta = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    peaks = np.abs(inverse_dynamics(mech, theta, 2 * REV_PER_S).reactions).max(0)
    report = machine_report(Machine.from_dict(PRESS))
    assert list(report["peak_forces_N"].values()) == pytest.approx(peaks)
    assert f"F_yA {peaks[1]:.3g}" in printed
    assert report["camera"]["mm_per_px_at_target"] == pytest.approx(1600.0 / 1200.0)
    assert re.search(r"corners move \d+\.\d px", printed)
    preview = cv2.imread(str(tmp_path / "press_preview.png"))
    assert preview.shape == (540, 960, 3)
    # A bad file: one line naming the key, exit status 2.
    path.write_text(path.read_text().replace("crank_length = 0.1 ", "crank_lenght = 0.1 "))
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "mechanism.crank_lenght: unknown key in [mechanism]" in err


def test_datasets_and_sensors_record_and_check_the_machine(tmp_path, capsys):
    from vsensor_env import datasets
    from vsensor_env.sensors import SensorPipeline

    press = Machine.from_dict(PRESS)
    path = write_machine(press, tmp_path / "press.toml")
    data_path = tmp_path / "d1.npz"
    base = ["generate", "--dataset", "1", "--seconds", "8", "--no-progress"]
    assert main([*base, "--machine", str(path), "--out", str(data_path)]) == 0
    data = datasets.load(data_path)
    assert data["metadata"]["machine"] == press.to_dict()
    assert datasets.dataset_mechanism(data) == press.mechanism
    assert datasets.dataset_frame_rate(data) == 30.0
    sensor = tmp_path / "s.pt"
    train = ["train", "--data", str(data_path), "--model", "mlp", "--set", "n_neurons=8"]
    train += ["--max-epochs", "1", "--quiet", "--out", str(sensor)]
    assert main(train) == 0  # the dataset's machine passes to the sensor by itself
    assert SensorPipeline.load(sensor).machine == press.to_dict()
    # A dataset of the default linkage is refused for this machine.
    other = tmp_path / "d_default.npz"
    assert main([*base, "--out", str(other)]) == 0
    capsys.readouterr()
    refused = [*train[:2], str(other), *train[3:-1], str(tmp_path / "x.pt")]
    rc = main([*refused, "--machine", str(path)])
    assert rc == 2 and "generate it with --machine" in capsys.readouterr().err
    rc = main(["evaluate", "--sensor", "kalman", "--data", str(other), "--machine", str(path)])
    assert rc == 2 and "generate it with --machine" in capsys.readouterr().err
    # The drive range must cover the dataset's law.
    slow = write_machine(
        Machine.from_dict(_with(PRESS, "drive", {"max_crank_speed_rev_s": 2.0})),
        tmp_path / "slow.toml",
    )
    assert main([*base, "--machine", str(slow), "--out", str(tmp_path / "no.npz")]) == 2
    assert "drive: Dataset 1's law" in capsys.readouterr().err


def test_reproduce_runs_the_paper_protocol_on_the_machine(tmp_path, capsys):
    from vsensor_env import datasets
    from vsensor_env.sensors import SensorPipeline

    path = write_machine(Machine.from_dict(PRESS), tmp_path / "press.toml")
    out = tmp_path / "rep"
    args = ["reproduce", "--smoke", "--out", str(out), "--time-budget", "1e-6", "--no-plots"]
    assert main([*args, "--machine", str(path)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["machine"]["name"] == "press"
    assert "Machine **press**" in (out / "report.md").read_text()
    test = datasets.load(out / "datasets" / "dataset3.npz")
    assert datasets.dataset_frame_rate(test) == 30.0
    assert test["metadata"]["machine"] == Machine.from_dict(PRESS).to_dict()
    assert SensorPipeline.load(out / "models" / "model2.pt").machine["name"] == "press"


def test_the_template_derives_pivot_b_and_old_files_with_it_still_load(tmp_path):
    path = tmp_path / "machine.toml"
    assert main(["init", "--out", str(path)]) == 0
    text = path.read_text()
    assert "\npivot_b" not in text and "\npivot_a" not in text
    # Editing ground_length alone, as the template's comment invites, moves B with it.
    path.write_text(re.sub(r"^ground_length = \S+", "ground_length = 0.32", text, flags=re.M))
    assert main(["check", str(path)]) == 0
    assert Machine.from_file(path).mechanism.pivot_b == (0.32, 0.0)
    old = _with(PRESS, "mechanism.pivot_b", [0.45, 0.0])  # a file written before: consistent
    assert Machine.from_dict(old) == Machine.from_dict(PRESS)
    with pytest.raises(MachineFileError, match=r"mechanism\.pivot_b.*\[ground_length, 0\]"):
        Machine.from_dict(_with(PRESS, "mechanism.pivot_b", [0.30, 0.0]))


def test_the_machine_is_one_frozen_value_the_env_takes_whole():
    press = Machine.from_dict(PRESS)
    with pytest.raises(AttributeError, match="frozen"):
        press.frame_rate = 25.0
    env = FourBarVisionEnv(machine=press)
    assert env.mechanism is press.mechanism  # the linkage itself, not a copy through a dict
    grouped = FourBarVisionEnv(camera_config=press.camera_config, frame_rate=30.0,
                               mechanism=press.mechanism)  # fmt: skip
    assert repr(grouped.camera) == repr(env.camera)
    with pytest.raises(ValueError, match="sets width; do not also pass width=640"):
        FourBarVisionEnv(machine=press, camera_config={"width": 640})
    with pytest.raises(ValueError, match=r"camera_config\['width'\] and width= are both given"):
        FourBarVisionEnv(width=640, camera_config={"width": 640})
    with pytest.raises(ValueError, match="unknown key 'fov'; allowed: model, pose"):
        FourBarVisionEnv(camera_config={"fov": 40})
