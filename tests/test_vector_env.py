"""The native vector env: equal to N single analytic envs, deterministic, faithful to pymunk."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import vsensor_env  # noqa: F401
from vsensor_env import datasets
from vsensor_env.benchmarks.analytic import reaction_errors
from vsensor_env.envs.fourbar_v0 import FourBarVisionEnv
from vsensor_env.envs.vector import CENTROID_BLOCK, FourBarVisionVectorEnv
from vsensor_env.physics.dynamics import inverse_dynamics
from vsensor_env.physics.motion import REV_PER_S, MultiSine, Steps


def _assert_same(a, b, path="info"):
    """Equal values, dtypes and shapes, nested dicts and ``_key`` masks included."""
    if isinstance(a, tuple):  # reset() or step() results
        assert isinstance(b, tuple) and len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{path}[{k}]")
        return
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (path, sorted(set(a) ^ set(b)))
        for key in a:
            _assert_same(a[key], b[key], f"{path}/{key}")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert (a.dtype, a.shape) == (b.dtype, b.shape), (path, a.dtype, b.dtype, a.shape, b.shape)
    if a.dtype == object:
        for x, y in zip(a, b):
            assert (x is None and y is None) or np.array_equal(x, y, equal_nan=True), path
    else:
        np.testing.assert_array_equal(a, b, err_msg=path)


def _pair(env_id, n, mode, steps=7, **kwargs):
    native = gym.make_vec(
        env_id, num_envs=n, max_episode_steps=steps, autoreset_mode=mode, **kwargs
    )
    sync = gym.make_vec(
        env_id, num_envs=n, vectorization_mode="sync", max_episode_steps=steps,
        vector_kwargs={"autoreset_mode": mode}, physics="analytic", **kwargs,
    )  # fmt: skip
    return native, sync


CASES = {
    "paper-next-step": ("FourBarVisionPaper-v0", AutoresetMode.NEXT_STEP, {}),
    "paper-same-step-hold": (
        "FourBarVisionPaper-v0",
        AutoresetMode.SAME_STEP,
        # poses that lose markers, so that "hold" and visibility are exercised
        {
            "lost_marker": "hold",
            "uncertainty": {"out_of_frame": "keep", "dXt": 800.0, "dZt": 500.0},
        },
    ),
    "table5-torque": (
        "FourBarVisionPaper-v0",
        AutoresetMode.NEXT_STEP,
        {"uncertainty": "paper_test", "control": "torque", "reaction_penalty": 0.1},
    ),
    "ideal-same-step": ("FourBarVision-v0", AutoresetMode.SAME_STEP, {"frame_rate": 50.0}),
    "pinhole-lens": (  # a distorting lens: pixels distorted, then undistorted before px -> mm
        "FourBarVisionPaper-v0",
        AutoresetMode.NEXT_STEP,
        {
            "camera_model": "pinhole",
            "distortion": (-0.2, 0.0, 0.0, 0.0, 0.0),
            "uncertainty": "paper_test",
        },
    ),
}


@pytest.mark.filterwarnings("ignore:.*not within the observation space")  # lost markers: NaN
@pytest.mark.parametrize("case", list(CASES))
def test_env_i_equals_a_single_analytic_env_with_seed_plus_i(case):
    """Observations, rewards, flags and every info entry (masks, dtypes) equal Gymnasium's
    SyncVectorEnv of single ``physics="analytic"`` envs, bit for bit, over autoresets."""
    env_id, mode, kwargs = CASES[case]
    n = 5  # not a multiple of a SIMD width: no lane-dependent rounding
    native, sync = _pair(env_id, n, mode, **kwargs)
    assert isinstance(native, FourBarVisionVectorEnv)
    assert native.metadata["autoreset_mode"] is mode
    _assert_same(native.reset(seed=3), sync.reset(seed=3))
    rng = np.random.default_rng(0)
    hidden = 0
    for _ in range(20):  # two autoresets at 7 steps per episode
        action = rng.uniform(-1.2, 1.2, (n, 1)).astype(np.float32)
        out, ref = native.step(action), sync.step(action)
        for a, b, name in zip(out, ref, ("obs", "reward", "terminated", "truncated", "info")):
            _assert_same(a, b, name)
        hidden += int((~out[4]["visible"]).sum())
    assert out[3].dtype == bool and out[1].dtype == np.float64
    if case == "paper-same-step-hold":
        assert hidden > 0  # the case did test lost markers


def test_reset_mask_and_disabled_autoreset_equal_the_sync_env():
    native, sync = _pair("FourBarVisionPaper-v0", 3, AutoresetMode.DISABLED, steps=4)
    _assert_same(native.reset(seed=[5, 6, 9]), sync.reset(seed=[5, 6, 9]))
    act = np.zeros((3, 1), np.float32)
    for _ in range(4):
        _assert_same(native.step(act), sync.step(act))
    with pytest.raises(RuntimeError, match="reset_mask"):
        native.step(act)
    mask = np.array([True, False, True])
    options = {"reset_mask": mask, "crank_angle": 1.0}
    _assert_same(
        native.reset(seed=[1, 2, 3], options=dict(options)),
        sync.reset(seed=[1, 2, 3], options=dict(options)),
    )
    native.reset(options={"reset_mask": ~mask})
    sync.reset(options={"reset_mask": ~mask})
    _assert_same(native.step(act), sync.step(act))


def test_same_seeds_same_rollouts():
    def rollout(env, seed):
        obs, info = env.reset(seed=seed)
        out = [obs, info["reactions"], info["uncertainty"]["camera_offset"]["dXc"]]
        rng = np.random.default_rng(1)
        for _ in range(CENTROID_BLOCK + 10):  # past one block of centroid draws
            obs, reward, _, _, info = env.step(rng.uniform(-1, 1, (4, 1)).astype(np.float32))
            out += [obs, reward, info["reactions"]]
        return out

    a = gym.make_vec("FourBarVisionPaper-v0", num_envs=4, max_episode_steps=100)
    b = gym.make_vec("FourBarVisionPaper-v0", num_envs=4, max_episode_steps=100)
    first = rollout(a, 11)
    for x, y in zip(first, rollout(b, 11)):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(first, rollout(a, 11)):  # a reseeded env starts over
        np.testing.assert_array_equal(x, y)
    other = rollout(a, 12)
    assert not np.allclose(first[0], other[0])
    np.testing.assert_array_equal(first[0][1:], other[0][:-1])  # env i of seed 12 = env i+1 of 11
    # An unseeded reset continues each env's streams: a new episode, not the seeded one.
    again = a.reset()[0]
    assert not np.allclose(again, first[0])


def test_spaces_info_and_truncation():
    env = gym.make_vec("FourBarVisionPaper-v0", num_envs=3)
    assert env.num_envs == 3 and env.unwrapped.max_episode_steps == 1800
    assert env.observation_space.shape == (3, 4) and env.action_space.shape == (3, 1)
    assert env.single_observation_space == FourBarVisionEnv().observation_space
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info["reactions"].shape == (3, 4) and info["_reactions"].all()
    assert info["points_px"].shape == (3, 3, 2) and info["visible"].dtype == bool
    assert info["crank"]["angle"].shape == (3,) and info["camera"]["Xc"].shape == (3,)
    assert info["uncertainty"]["centroid_offsets_px"].shape == (3, 3, 2)
    assert len(set(info["uncertainty"]["camera_offset"]["dXc"].tolist())) == 3
    # Reactions at the reported crank state are the closed form's.
    ref = inverse_dynamics(
        env.unwrapped.mechanism, info["crank"]["angle"], info["crank"]["speed"], 0.0
    ).reactions
    np.testing.assert_allclose(info["reactions"], ref, rtol=1e-12, atol=1e-12)
    short = gym.make_vec("FourBarVision-v0", num_envs=2, max_episode_steps=3)
    short.reset(seed=0)
    flags = [short.step(np.zeros((2, 1), np.float32))[3].tolist() for _ in range(4)]
    assert flags == [[False, False], [False, False], [True, True], [False, False]]


def test_bad_arguments_and_usage():
    with pytest.raises(ValueError, match="analytic backend only"):
        gym.make_vec("FourBarVision-v0", num_envs=2, physics="pymunk")
    with pytest.raises(ValueError, match="points mode only"):
        gym.make_vec("FourBarVision-v0", num_envs=2, obs_mode="pixels")
    with pytest.raises(ValueError, match="num_envs"):
        FourBarVisionVectorEnv(0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        FourBarVisionVectorEnv(2, autoreset_mode="Sometimes")
    with pytest.raises(ValueError, match="control="):
        FourBarVisionVectorEnv(2, control="position")  # the single env's own checks
    env = FourBarVisionVectorEnv(2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros((2, 1)))
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.ones(2, bool)})  # the first reset is a full one
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 1\)"):
        env.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"envs \[1\]"):
        env.step(np.array([[0.0], [np.nan]]))
    with pytest.raises(ValueError, match="one per env"):
        env.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"time_offset": 1.0})
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.zeros(2, bool)})


# ---------------------------------------------------------------------- against pymunk
def _speed_rollout(env, law, frames):
    """Reactions (frames + 1, 4) of env 0 following ``law`` from angle 0 (either env kind)."""
    base = env.unwrapped
    single = isinstance(base, FourBarVisionEnv)
    proto = base if single else base.prototype
    options = {"crank_angle": 0.0, "crank_speed": float(law.speed(0.0))}
    _, info = env.reset(seed=0, options=options)
    out = [info["reactions"] if single else info["reactions"][0]]
    for k in range(frames):
        action = proto.action_for_speed(float(law.speed((k + 1) / 60.0)))
        info = env.step(action if single else np.tile(action, (env.num_envs, 1)))[-1]
        out.append(info["reactions"] if single else info["reactions"][0])
    return np.array(out)


@pytest.mark.parametrize("law", [MultiSine.random(1), Steps()], ids=["multisine", "steps"])
def test_speed_control_reactions_match_pymunk(law):
    """Same per-frame commands: within 0.01 % RMS of each reaction's half peak-to-peak."""
    frames = 600
    vec = gym.make_vec("FourBarVisionPaper-v0", num_envs=2, max_episode_steps=None)
    ref = _speed_rollout(FourBarVisionEnv(physics="pymunk"), law, frames)
    err = reaction_errors(_speed_rollout(vec, law, frames), ref)
    assert max(err["rms_pct"]) < 0.01 and max(err["max_pct"]) < 0.1, err


def _pd_rollout(env, seconds=3.0, speed=4.0 * math.pi):
    """PD control about a 2 rev/s ramp plus gravity compensation, on each env's own state
    (the loop of ``vsensor perf analytic``); reactions of env 0."""
    base = env.unwrapped
    single = isinstance(base, FourBarVisionEnv)
    mech = base.mechanism
    _, info = env.reset(seed=0, options={"crank_angle": 0.3, "crank_speed": speed})
    out = []
    for k in range(int(round(seconds * 60))):
        crank = {key: np.atleast_1d(v)[0] for key, v in info["crank"].items() if key[0] != "_"}
        gravity = float(inverse_dynamics(mech, float(crank["angle"]), 0.0, 0.0).torque)
        torque = (
            1.0 * (0.3 + speed * k / 60.0 - crank["angle"])
            + 0.1 * (speed - crank["speed"])
            + gravity
        )
        action = np.array([torque / 3.0], np.float32)  # max_torque = 3 N m
        info = env.step(action if single else np.tile(action, (env.num_envs, 1)))[-1]
        out.append(info["reactions"] if single else info["reactions"][0])
    return np.array(out)


def test_torque_control_reactions_match_converged_pymunk():
    """pymunk converges to the analytic trajectory at first order in its substep: at 320
    substeps within 0.1 % RMS, and the Richardson extrapolation 2 R(320) - R(160) within
    0.01 % (at pymunk's default 20 substeps it is ~1 % off, see ``vsensor perf analytic``)."""
    vec = gym.make_vec("FourBarVision-v0", num_envs=2, control="torque", max_episode_steps=None)
    out = _pd_rollout(vec)
    fine = {n: _pd_rollout(FourBarVisionEnv(control="torque", substeps=n)) for n in (160, 320)}
    err320 = reaction_errors(fine[320], out)
    assert max(err320["rms_pct"]) < 0.1, err320
    err_ext = reaction_errors(2 * fine[320] - fine[160], out)
    assert max(err_ext["rms_pct"]) < 0.01, err_ext


# ---------------------------------------------------------------------- the single env
def test_single_analytic_env_passes_the_checkers():
    from gymnasium.utils.env_checker import check_env

    for control in ("speed", "torque"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            env = gym.make("FourBarVision-v0", control=control, physics="analytic")
            check_env(env.unwrapped)
    assert FourBarVisionEnv().physics == "pymunk"  # the single env's default stays pymunk
    with pytest.raises(ValueError, match="physics="):
        FourBarVisionEnv(physics="bullet")


def test_analytic_step_many_is_its_steps_and_dataset2_matches_pymunk():
    """Generation on the analytic backend: one closed-form pass per step_many, bit for bit the
    env stepped frame by frame, and within the speed-control tolerance of the pymunk path."""
    kw = dict(seed=3, seconds=2.0, episode_seconds=1.0, progress=False)
    fast = datasets.generate(2, physics="analytic", **kw)
    assert fast["metadata"]["env"]["physics"] == "analytic"
    ref = datasets.generate(2, **kw)
    err = reaction_errors(fast["reactions"], ref["reactions"])
    assert max(err["rms_pct"]) < 0.01, err
    np.testing.assert_array_equal(fast["crank"], ref["crank"])
    np.testing.assert_array_equal(fast["centroid_offsets_px"], ref["centroid_offsets_px"])
    assert np.nanmax(np.abs(fast["points"] - ref["points"])) < 0.01  # mm
    again = datasets.regenerate(fast["metadata"])
    np.testing.assert_array_equal(again["reactions"], fast["reactions"])
    # step_many == step on the analytic backend, exactly.
    a, b = FourBarVisionEnv(physics="analytic"), FourBarVisionEnv(physics="analytic")
    a.reset(seed=1)
    b.reset(seed=1)
    actions = np.random.default_rng(2).uniform(-1, 1, (50, 1)).astype(np.float32)
    _, rewards, _, _, info = a.step_many(actions)
    for k, act in enumerate(actions):
        _, r, _, _, single = b.step(act)
        assert r == rewards[k]
        np.testing.assert_array_equal(single["reactions"], info["reactions"][k])
        np.testing.assert_array_equal(single["points"], info["points"][k])
        assert single["crank"]["angle"] == info["crank"]["angle"][k]
    with pytest.raises(ValueError, match="contradicts"):
        datasets.generate(2, physics="analytic", env_kwargs={"physics": "pymunk"}, **kw)


# ---------------------------------------------------------------------- stable-baselines3
def test_sb3_adapter_follows_the_vec_env_conventions():
    from stable_baselines3.common.vec_env import VecMonitor

    from vsensor_env.envs.sb3 import SB3VecEnv

    env = SB3VecEnv.make("FourBarVisionPaper-v0", 3, seed=4, max_episode_steps=4)
    ref = gym.make_vec("FourBarVisionPaper-v0", num_envs=3, max_episode_steps=4)
    monitored = VecMonitor(env)
    obs = monitored.reset()
    np.testing.assert_array_equal(obs, ref.reset(seed=4)[0])
    act = np.full((3, 1), 0.2, np.float32)
    for _ in range(4):
        obs, rewards, dones, infos = monitored.step(act)
        ref_obs, ref_rewards, _, _, _ = ref.step(act)
        assert rewards.dtype == np.float32 and len(infos) == 3
        np.testing.assert_allclose(rewards, ref_rewards.astype(np.float32))
    assert dones.all()
    for i in range(3):
        np.testing.assert_array_equal(infos[i]["terminal_observation"], ref_obs[i])
        assert infos[i]["TimeLimit.truncated"] and "episode" in infos[i]
        assert infos[i]["episode"]["l"] == 4
    assert not np.array_equal(obs, ref_obs)  # the returned obs are the new episodes'
    assert env.get_attr("render_mode") == [None] * 3
    with pytest.raises(ValueError, match="SAME_STEP"):
        SB3VecEnv(gym.make_vec("FourBarVision-v0", num_envs=2))
    rich = SB3VecEnv.make("FourBarVision-v0", 2, info_keys=("reactions", "crank"))
    rich.reset()
    info = rich.step(np.zeros((2, 1), np.float32))[3][1]
    assert info["reactions"].shape == (4,) and set(info["crank"]) == {
        "angle",
        "speed",
        "acceleration",
    }
    assert info["crank"]["speed"] == pytest.approx(2 * REV_PER_S)
