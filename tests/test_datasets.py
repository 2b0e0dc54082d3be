"""Datasets 1-3: generation is the env itself, file format, errors, windows."""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np
import pytest

from vsensor_env import datasets as ds
from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
from vsensor_env.envs.wrappers import MeasurementUncertainty, MotionLawFollower
from vsensor_env.physics.motion import MultiSine, Steps, law_from_dict
from vsensor_env.uncertainty.tables import TABLE5


@pytest.fixture(scope="module")
def small2():
    """Dataset 2 in miniature: 3 episodes of 0.25 s (15 frames) and a 5-frame tail."""
    return ds.generate(2, seed=7, seconds=0.8333333, episode_seconds=0.25, progress=False)


def _env_rollout(data, e):
    """Episode e of a dataset, produced by stepping the wrapped gym env."""
    law = law_from_dict(data["metadata"]["law"])
    unc = data["metadata"]["uncertainty"]
    env = FourBarVisionEnv()
    if unc is not None:
        env = MeasurementUncertainty(env, **unc)
    env = MotionLawFollower(env, law)
    options = {
        "time_offset": float(data["episode_time_offset"][e]),
        "crank_angle": float(data["episode_crank_angle0"][e]),
    }
    _, info = env.reset(seed=int(data["episode_seed"][e]), options=options)
    infos = [info]
    for _ in range(int(np.sum(data["episode"] == e)) - 1):
        infos.append(env.step(None)[-1])
    return infos


def test_dataset_is_the_env_stepped_frame_by_frame(small2):
    """Generation batches the env (step_many): the same numbers as stepping it one by one."""
    assert small2["episode_start"].tolist() == [0, 15, 30, 45]
    for e in range(4):
        sl = small2["episode"] == e
        infos = _env_rollout(small2, e)
        np.testing.assert_allclose(
            np.array([i["points"] for i in infos]), small2["points"][sl], rtol=0, atol=1e-6
        )
        np.testing.assert_allclose(
            np.array([i["measured_px"] for i in infos]), small2["measured_px"][sl], atol=1e-6
        )
        np.testing.assert_array_equal(np.array([i["reactions"] for i in infos]),
                                      small2["reactions"][sl])  # fmt: skip
        crank = [[i["crank"][k] for k in ("angle", "speed", "acceleration")] for i in infos]
        np.testing.assert_array_equal(np.array(crank), small2["crank"][sl])
        np.testing.assert_allclose([i["law_time"] for i in infos], small2["time"][sl], atol=1e-12)
        unc = infos[0]["uncertainty"]
        offset = [unc["camera_offset"][k] for k in ("dXc", "dYc", "dZc", "droll", "dXt", "dZt")]
        np.testing.assert_array_equal(offset, small2["episode_camera_offset"][e])
        assert unc["crank_length_error_mm"] == small2["episode_crank_length_error_mm"][e]
        assert unc["pose_resamples"] == small2["episode_pose_resamples"][e]
        np.testing.assert_array_equal(
            np.array([i["uncertainty"]["centroid_offsets_px"] for i in infos]),
            small2["centroid_offsets_px"][sl],
        )


def test_episodes_join_up_in_time_and_angle(small2):
    np.testing.assert_allclose(np.diff(small2["time"]), 1 / 60, atol=1e-9)
    # each restart begins where the continuous motion would be: no jump in crank angle
    dtheta = np.diff(small2["crank"][:, 0])
    assert np.all(np.abs(dtheta - np.median(dtheta)) < 0.05)
    assert len(set(map(tuple, small2["episode_camera_offset"]))) == 4  # a pose per episode


def test_dataset1_is_ideal_and_shares_the_law():
    d1 = ds.generate(1, seed=7, seconds=0.5, progress=False)
    d2 = ds.generate(2, seed=7, seconds=0.5, progress=False)
    assert d1["metadata"]["law"] == d2["metadata"]["law"] == MultiSine.random(7).to_dict()
    assert d1["metadata"]["uncertainty"] is None
    np.testing.assert_array_equal(d1["measured_px"], d1["true_px"])
    assert not np.any(d1["centroid_offsets_px"]) and not np.any(d1["episode_camera_offset"])
    np.testing.assert_array_equal(d1["reactions"], d2["reactions"])  # same physics
    assert not np.allclose(d1["points"], d2["points"])  # different measurement
    assert (
        ds.generate(1, seed=8, seconds=0.5, progress=False)["metadata"]["law"]
        != (d1["metadata"]["law"])
    )


def test_dataset3_uses_table5_and_the_steps_law():
    d3 = ds.generate(3, progress=False)
    assert d3["time"].shape == (900,) and d3["episode_start"].tolist() == [0]
    assert d3["metadata"]["law"] == Steps().to_dict()
    offset = dict(zip(d3["metadata"]["camera_offset_columns"], d3["episode_camera_offset"][0]))
    assert offset == {k: TABLE5[k] for k in offset}
    assert d3["episode_crank_length_error_mm"][0] == TABLE5["delta_L_mm"]
    assert d3["centroid_offsets_px"].std() == pytest.approx(2.0, rel=0.05)
    assert np.all(d3["visible"])


def test_seeds_reproduce_and_differ(small2):
    again = ds.generate(2, seed=7, seconds=0.8333333, episode_seconds=0.25, progress=False)
    other = ds.generate(2, seed=8, seconds=0.8333333, episode_seconds=0.25, progress=False)
    for key in ("points", "reactions", "episode_camera_offset"):
        np.testing.assert_array_equal(again[key], small2[key])
    assert not np.allclose(other["points"], small2["points"])


def test_save_load_round_trip_and_regenerate(small2, tmp_path):
    path = ds.save(tmp_path / "d2.npz", small2)
    loaded = ds.load(path)
    for key in (*ds.FRAME_ARRAYS, *ds.EPISODE_ARRAYS):
        np.testing.assert_array_equal(loaded[key], small2[key])
        assert loaded[key].dtype == small2[key].dtype
    assert loaded["metadata"] == json.loads(json.dumps(small2["metadata"]))
    meta = loaded["metadata"]
    assert meta["format_version"] == ds.FORMAT_VERSION and meta["dataset"] == 2
    assert meta["mechanism"]["crank_length"] == 0.08 and "pose" in meta["camera"]
    assert meta["package_version"] and meta["episodes"] == 4
    regen = ds.regenerate(meta, progress=False)
    np.testing.assert_array_equal(regen["points"], loaded["points"])
    # plain numpy can read it too
    with np.load(path, allow_pickle=False) as z:
        assert json.loads(bytes(z["metadata_json"]))["dataset"] == 2
    assert [p.name for p in tmp_path.iterdir()] == ["d2.npz"]  # no temporary left
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0600


def test_load_errors_name_the_file(small2, tmp_path):
    good = ds.save(tmp_path / "good.npz", small2)
    raw = good.read_bytes()
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="truncated.npz.*truncated or corrupt"):
        ds.load(truncated)
    corrupt = tmp_path / "corrupt.npz"
    mid = len(raw) // 2
    corrupt.write_bytes(raw[:mid] + bytes(b ^ 0xFF for b in raw[mid : mid + 64]) + raw[mid + 64 :])
    with pytest.raises(ValueError, match="corrupt.npz"):
        ds.load(corrupt)
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(ValueError, match="text.npz"):
        ds.load(text)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        ds.load(tmp_path / "missing.npz")
    # a future format version, and an array of the wrong shape
    newer = dict(small2, metadata={**small2["metadata"], "format_version": 99})
    ds.save(tmp_path / "newer.npz", newer)
    with pytest.raises(ValueError, match="newer.npz: format_version 99"):
        ds.load(tmp_path / "newer.npz")
    with zipfile.ZipFile(tmp_path / "bad_shape.npz", "w") as zf:
        with zipfile.ZipFile(good) as src:
            for item in src.namelist():
                if item != "points.npy":
                    zf.writestr(item, src.read(item))
        with zf.open("points.npy", "w") as f:
            np.lib.format.write_array(f, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="bad_shape.npz: array 'points' has shape"):
        ds.load(tmp_path / "bad_shape.npz")


def test_interrupted_save_leaves_the_old_file(small2, tmp_path, monkeypatch):
    path = ds.save(tmp_path / "d.npz", small2)
    before = path.read_bytes()

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ds.format.np, "savez", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ds.save(path, small2)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["d.npz"]


def test_windows_shapes_and_episode_boundaries():
    n = 180_000
    X, y = ds.make_windows(np.zeros((n, 4)), np.zeros((n, 4)))
    assert X.shape == (179_996, 5, 4) and y.shape == (179_996, 4)
    assert X.dtype == y.dtype == np.float32 and X.reshape(len(X), -1).shape == (179_996, 20)

    frames = np.arange(23, dtype=float)
    points = np.repeat(frames[:, None], 4, axis=1)
    reactions = points + 0.5
    episode = np.array([0] * 10 + [1] * 3 + [2] * 10)  # the middle episode is too short
    X, y = ds.make_windows(points, reactions, episode, window=5)
    assert X.shape == (12, 5, 4)
    for xw, yw in zip(X, y):
        idx = xw[:, 0].astype(int)
        assert np.all(np.diff(idx) == 1) and len(set(episode[idx])) == 1
        assert yw[0] == idx[-1] + 0.5  # the reaction of the window's last frame
    assert X[0, :, 0].tolist() == [0, 1, 2, 3, 4] and X[6, 0, 0] == 13
    with pytest.raises(ValueError, match="window"):
        ds.make_windows(points, reactions, window=0)
    with pytest.raises(ValueError, match="no episode"):
        ds.make_windows(points, reactions, episode, window=11)
    with pytest.raises(ValueError, match="episode must have shape"):
        ds.make_windows(points, reactions, episode[:-1])


def test_workers_give_the_same_data(small2):
    par = ds.generate(2, seed=7, seconds=0.8333333, episode_seconds=0.25, workers=2,
                      progress=False)  # fmt: skip
    for key in ("points", "reactions", "episode_camera_offset", "centroid_offsets_px"):
        np.testing.assert_array_equal(par[key], small2[key])


def test_bad_arguments():
    with pytest.raises(ValueError, match="dataset=4"):
        ds.generate(4, progress=False)
    with pytest.raises(ValueError, match="mode="):
        ds.generate(1, seconds=0.1, mode="video", progress=False)
    with pytest.raises(ValueError, match="seed="):
        ds.generate(1, seconds=0.1, seed=-1, progress=False)


def test_pixels_mode_tracks_the_same_points():
    pix = ds.generate(3, seconds=0.1, mode="pixels", progress=False)
    pts = ds.generate(3, seconds=0.1, mode="points", progress=False)
    assert pix["metadata"]["generation"]["mode"] == "pixels"
    np.testing.assert_array_equal(pix["reactions"], pts["reactions"])
    # the tracker finds the rendered discs to a few hundredths of a pixel; the noise is the same
    np.testing.assert_allclose(pix["measured_px"], pts["measured_px"], atol=0.1)
    np.testing.assert_allclose(pix["points"], pts["points"], atol=0.25)  # 0.1 px ~ 0.09 mm


def test_cli_generate(tmp_path, capsys):
    from vsensor_env.cli import main

    out = tmp_path / "d3.npz"
    rc = main(["generate", "--dataset", "3", "--seconds", "0.5", "--out", str(out), "--seed", "1",
               "--no-progress"])  # fmt: skip
    assert rc == 0 and out.is_file()
    loaded = ds.load(out)
    assert loaded["time"].shape == (30,) and loaded["metadata"]["generation"]["seed"] == 1
    assert "d3.npz" in capsys.readouterr().out
    assert main(["generate", "--dataset", "3", "--seconds", "0.5", "--out", str(out)]) == 2


def test_dropouts_and_start_angle_are_recorded_and_regenerate(tmp_path):
    from vsensor_env.uncertainty.tables import paper_test_kwargs

    unc = {**paper_test_kwargs(), "dropout": {"rate_hz": 3.0, "mean_duration_s": 0.1}}
    data = ds.simulate_dataset(Steps(), seconds=3.0, uncertainty=unc, seed=2, crank_angle=1.25)
    meta = data["metadata"]
    assert meta["uncertainty"]["dropout"]["type"] == "bursts"
    assert data["crank"][0, 0] == pytest.approx(1.25)
    assert 0 < (~data["visible"]).any(axis=1).mean() < 0.6
    again = ds.regenerate(meta)
    for key in ("points", "visible", "reactions", "crank"):
        np.testing.assert_array_equal(again[key], data[key])
    ds.save(tmp_path / "d.npz", data)
    np.testing.assert_array_equal(ds.regenerate(ds.load(tmp_path / "d.npz")["metadata"])["points"],
                                  data["points"])  # fmt: skip
    with pytest.raises(ValueError, match="mode='pixels'"):
        ds.simulate_dataset(Steps(), seconds=1.0, env_kwargs={"exposure_s": 0.005})


def test_randomised_training_law_is_recorded_and_regenerates(tmp_path):
    from vsensor_env.cli import main
    from vsensor_env.datasets.definitions import RANDOMISED_LAW

    data = ds.generate(2, seed=3, seconds=40.0, training_law="randomised", physics="analytic",
                       progress=False)  # fmt: skip
    meta = data["metadata"]
    record = meta["training_law"]
    assert record["name"] == "randomised" and record["params"]["seed"] == 3
    assert record["params"]["max_acceleration"] == RANDOMISED_LAW["max_acceleration"]
    assert record["segments"] == [d["type"] for d in meta["law"]["laws"]]
    assert meta["law"]["type"] == "segments" and meta["env"]["physics"] == "analytic"
    assert "randomised training law" in meta["description"]
    np.testing.assert_array_equal(ds.regenerate(meta)["reactions"], data["reactions"])
    paper = ds.generate(2, seed=3, seconds=1.0, episode_seconds=0.5, progress=False)
    assert paper["metadata"]["training_law"]["name"] == "paper"
    with pytest.raises(ValueError, match="training_law"):
        ds.generate(3, training_law="randomised", progress=False)
    with pytest.raises(ValueError, match="training_law"):
        ds.generate(2, seconds=1.0, training_law="wild", progress=False)
    out = tmp_path / "d2r.npz"
    rc = main(["generate", "--dataset", "2", "--seconds", "2", "--episode-seconds", "1",
               "--training-law", "randomised", "--physics", "analytic", "--out", str(out),
               "--no-progress"])  # fmt: skip
    assert rc == 0 and ds.load(out)["metadata"]["training_law"]["name"] == "randomised"


def test_a_worker_error_reaches_the_caller_as_itself():
    from vsensor_env.datasets.generation import _run_in_processes

    # Tasks the worker cannot run: its KeyError comes back, with the worker's traceback.
    with pytest.raises(KeyError, match="mode") as info:
        _run_in_processes([{"frames": 1}, {"frames": 1}], 2, None)
    assert "in the generation worker" in str(info.value.__cause__)


def test_run_in_processes_keeps_task_order_and_raises_a_task_error_as_itself():
    import math

    from vsensor_env._processes import run_in_processes

    done: list[int] = []
    roots = run_in_processes(math.sqrt, [16.0, 1.0, 9.0], 2, on_done=lambda i, r: done.append(i))
    assert roots == [4.0, 1.0, 3.0] and sorted(done) == [0, 1, 2]
    with pytest.raises(ValueError, match="math domain error") as info:
        run_in_processes(math.sqrt, [4.0, -1.0], 2, what="training worker")
    assert "in the training worker" in str(info.value.__cause__)
