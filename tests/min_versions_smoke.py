"""Smoke test for the minimum-versions job (.ci/min-versions): every dependency at its declared
floor, each used once through the path a user takes. Run as a script (not collected by pytest);
exits non-zero on the first failure. About 30 s."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from importlib.metadata import version
from pathlib import Path

import gymnasium as gym
import numpy as np

import vsensor_env  # noqa: F401  (registers the environments)
import zoo
from vsensor_env import datasets
from vsensor_env.sensors import make_sensor


def vsensor(*args: str, cwd: Path) -> None:
    cmd = [sys.executable, "-m", "vsensor_env.cli", *args]
    subprocess.run(cmd, cwd=cwd, check=True)


def main() -> None:
    names = ("numpy", "gymnasium", "pymunk", "torch", "stable-baselines3", "optuna",
             "opencv-python-headless", "matplotlib", "scipy", "tqdm", "tomlkit")  # fmt: skip
    print("versions:", ", ".join(f"{n} {version(n)}" for n in names), flush=True)
    # gymnasium: every registered id, and the native vector env
    ids = [k for k in gym.registry if k.startswith("FourBarVision")]
    for env_id in ids:
        env = gym.make(env_id)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
    envs = gym.make_vec("FourBarVisionPaper-v0", num_envs=8)
    envs.reset(seed=0)
    obs, *_ = envs.step(envs.action_space.sample())
    assert obs.shape == (8, 4), obs.shape
    # stable-baselines3 on the SB3 VecEnv
    from stable_baselines3 import PPO

    from vsensor_env.envs.sb3 import SB3VecEnv

    venv = SB3VecEnv.make("FourBarVisionPaper-v0", num_envs=4, seed=0)
    PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, verbose=0).learn(64)
    # datasets, a physics sensor (scipy), a zoo model (torch)
    d3 = datasets.generate(3, seconds=3.0, progress=False)
    est = make_sensor("kalman").predict_dataset(d3)
    assert est.shape == (len(d3["points"]), 4) and np.isfinite(est[-1]).all()
    X = np.random.default_rng(0).normal(size=(64, 5, 4))
    zoo.make("mlp", n_layers=1, n_neurons=8, max_epochs=2, threads=1).fit(X, X[:, -1] * 10)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        # optuna (journal storage), opencv (mp4 encode and decode), matplotlib (the plot)
        vsensor("generate", "--dataset", "2", "--seconds", "20", "--out", "d2.npz", cwd=work)
        vsensor("tune", "--data", "d2.npz", "--trials", "2", "--max-epochs", "2", "--k", "2",
                "--quiet", "--out", "best.json", cwd=work)  # fmt: skip
        vsensor("render", "--out", "demo.mp4", "--seconds", "1", cwd=work)
        vsensor("track", "demo.mp4", "--sensor", "kalman", "--out", "forces.csv",
                "--plot", "forces.png", cwd=work)  # fmt: skip
        assert (work / "best.json").is_file() and (work / "forces.png").is_file()
        # tomlkit: a calibration written into a commented machine file
        from vsensor_env.commands.calibrate_camera import _write_calibrated
        from vsensor_env.machine import Machine

        vsensor("init", "--out", "m.toml", cwd=work)
        path = work / "m.toml"
        path.write_text(path.read_text().replace('model = "orthographic"', 'model = "pinhole"', 1))
        machine = Machine.from_file(path).with_camera(focal_px=1200.0)
        _write_calibrated(machine, path, source=path, header="Camera calibrated by the smoke test")
        assert Machine.from_file(path).to_dict() == machine.to_dict()
        assert "# [m] A to B" in path.read_text()
    print("minimum-versions smoke test: ok")


if __name__ == "__main__":
    main()
