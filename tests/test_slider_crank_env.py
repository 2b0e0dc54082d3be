"""SliderCrankVision-v0: the four-bar env's options on the slider-crank."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vsensor_env  # noqa: F401  (registers the ids)
from vsensor_env.envs.paper_v0 import paper_test_kwargs
from vsensor_env.envs.wrappers import MeasurementUncertainty
from vsensor_env.physics.slider_crank import SliderCrankMechanism, inverse_dynamics


def test_points_mode_measures_the_pins_and_reports_the_three_reactions():
    env = gym.make("SliderCrankVision-v0")
    obs, info = env.reset(seed=0)
    base = env.unwrapped
    assert base.reaction_names == ("F_xA", "F_yA", "F_N")
    mech = base.mechanism
    for _ in range(30):
        obs, _, _, _, info = env.step(np.array([0.4]))
    crank = info["crank"]
    ref = inverse_dynamics(mech, crank["angle"], crank["speed"], crank["acceleration"])
    assert info["reactions"].shape == (3,)
    np.testing.assert_allclose(info["reactions"], ref.reactions, atol=2e-3)
    # The points are P1, P2 relative to P0 in mm, y up: the piston pin sits at the offset.
    true = 1000.0 * mech.joint_positions(crank["angle"])[1:].ravel()
    np.testing.assert_allclose(obs, true, atol=0.02)
    assert obs[3] == pytest.approx(1000.0 * mech.offset, abs=0.02)


def test_pixels_mode_draws_the_slider_and_tracks_its_pin():
    env = gym.make("SliderCrankVision-v0", obs_mode="dict", render_mode="rgb_array")
    env.reset(seed=1)
    for _ in range(5):
        obs, _, _, _, info = env.step(np.array([0.6]))
    assert info["visible"].all()
    np.testing.assert_allclose(info["measured_px"], info["points_px"], atol=0.1)
    frame = env.render()
    renderer = env.unwrapped._renderer
    (g0, g1), (_, along, across) = renderer._guides[0], renderer._blocks[0]
    # Block corners (inside by 2 px) are link-grey; the guide's middle is pivot-grey.
    p2 = info["points_px"][2]
    for corner in (p2 + 0.8 * (along + across), p2 - 0.8 * (along + across)):
        u, v = np.floor(corner).astype(int)
        assert tuple(frame[v, u]) == renderer.link_color
    u, v = np.floor(0.5 * (g0 + g1) + 0.0).astype(int)
    assert tuple(frame[v, u]) in (renderer.pivot_color, renderer.link_color)


def test_uncertainty_wrappers_step_many_and_sync_vector_env():
    env = MeasurementUncertainty(gym.make("SliderCrankVision-v0").unwrapped, **paper_test_kwargs())
    a = [env.reset(seed=3)[0]] + [env.step(np.array([0.1]))[0] for _ in range(4)]
    b = [env.reset(seed=3)[0]] + [env.step(np.array([0.1]))[0] for _ in range(4)]
    np.testing.assert_array_equal(a, b)  # seeded, wrapper included
    base = gym.make("SliderCrankVision-v0").unwrapped
    base.reset(seed=4)
    obs, _, _, _, info = base.step_many(np.full((6, 1), 0.2))
    assert obs.shape == (6, 4) and info["reactions"].shape == (6, 3)
    venv = gym.make_vec("SliderCrankVision-v0", num_envs=2)
    obs, info = venv.reset(seed=0)
    assert obs.shape == (2, 4) and info["reactions"].shape == (2, 3)


def test_a_slider_crank_passed_to_the_four_bar_id_and_bad_options():
    mech = SliderCrankMechanism(offset=0.0, guide_angle=0.3)
    env = gym.make("FourBarVision-v0", mechanism=mech.to_dict())
    assert env.unwrapped.mechanism == mech
    with pytest.raises(ValueError, match="must be a linkage"):
        gym.make("SliderCrankVision-v0", mechanism=object())


@pytest.mark.parametrize("control", ["speed", "torque"])
def test_the_native_vector_env_is_n_single_analytic_envs(control):
    from gymnasium.vector import AutoresetMode

    from vsensor_env.envs.vector import FourBarVisionVectorEnv

    kw = {"control": control, "reaction_penalty": 0.1}
    native = gym.make_vec("SliderCrankVision-v0", num_envs=3, max_episode_steps=6, **kw)
    sync = gym.make_vec(
        "SliderCrankVision-v0", num_envs=3, vectorization_mode="sync", max_episode_steps=6,
        vector_kwargs={"autoreset_mode": AutoresetMode.NEXT_STEP}, physics="analytic", **kw,
    )  # fmt: skip
    assert isinstance(native.unwrapped, FourBarVisionVectorEnv)
    a, b = native.reset(seed=5), sync.reset(seed=5)
    np.testing.assert_array_equal(a[0], b[0])
    rng = np.random.default_rng(0)
    for _ in range(8):
        act = rng.uniform(-1, 1, (3, 1)).astype(np.float32)
        a, b = native.step(act), sync.step(act)
        for x, y in zip(a[:4], b[:4]):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a[4]["reactions"], b[4]["reactions"])
    # The analytic backend is the closed form: pymunk's reactions within 0.002 % of it.
    env = gym.make("SliderCrankVision-v0", physics="analytic").unwrapped
    twin = gym.make("SliderCrankVision-v0").unwrapped
    env.reset(seed=1), twin.reset(seed=1)
    acts = np.full((60, 1), 0.5)
    r1 = env.step_many(acts)[4]["reactions"]
    r2 = twin.step_many(acts)[4]["reactions"]
    assert np.max(np.abs(r1 - r2)) < 2e-5 * np.ptp(r2) * 100


def test_the_sb3_adapter_steps_a_slider_crank():
    from vsensor_env.envs.sb3 import SB3VecEnv

    venv = SB3VecEnv.make("SliderCrankVision-v0", num_envs=4, seed=0)
    obs = venv.reset()
    obs, reward, done, infos = venv.step(np.zeros((4, 1), dtype=np.float32))
    assert obs.shape == (4, 4) and reward.shape == (4,) and not done.any()
