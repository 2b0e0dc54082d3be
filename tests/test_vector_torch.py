"""The torch backend of the native vector env equals the numpy one (and so the single env)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import vsensor_env  # noqa: F401  (registers the ids)
from vsensor_env.envs.vector import FourBarVisionVectorEnv
from vsensor_env.envs.vector_torch import FourBarVisionTorchVectorEnv

torch.set_num_threads(1)


def _worst_relative(a, b, path: str = "") -> float:
    """Largest relative difference of two (nested) infos/arrays; shapes, dtypes, NaNs and
    booleans must match exactly."""
    if isinstance(a, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        return max([_worst_relative(a[k], b[k], f"{path}/{k}") for k in a] + [0.0])
    x, y = np.asarray(a), np.asarray(b)
    assert x.shape == y.shape and x.dtype == y.dtype, (path, x.shape, y.shape, x.dtype, y.dtype)
    if x.dtype.kind in "bO":
        assert (x == y).all(), path
        return 0.0
    assert (np.isnan(x) == np.isnan(y)).all(), path
    if not x.size or np.isnan(x).all():
        return 0.0
    scale = np.maximum(np.abs(x), 1e-6)  # pixels, mm, N: 1e-6 is far below any signal
    return float(np.nanmax(np.abs(x - y) / scale))


def _run_both(steps: int, **kwargs) -> float:
    n = 64
    a = FourBarVisionVectorEnv(n, **kwargs)
    b = FourBarVisionTorchVectorEnv(n, **kwargs)
    worst = max(
        _worst_relative(x, y) for x, y in zip(a.reset(seed=5), b.reset(seed=5), strict=True)
    )
    rng = np.random.default_rng(1)
    for _ in range(steps):
        act = rng.uniform(-1.2, 1.2, (n, 1))  # beyond the box too: clipped the same way
        for x, y in zip(a.step(act), b.step(act), strict=True):
            worst = max(worst, _worst_relative(x, y))
    return worst


def test_torch_backend_equals_numpy_over_1000_steps_with_every_source() -> None:
    # Table 3's camera pose, crank length and centroid noise; episodes of 300 steps, so the
    # run crosses three autoresets.
    assert _run_both(1000, uncertainty="paper", max_episode_steps=300) < 1e-9


def test_torch_backend_equals_numpy_in_torque_control() -> None:
    assert _run_both(150, uncertainty="paper", control="torque", max_episode_steps=100) < 1e-9


def test_masked_reset_and_tensor_outputs() -> None:
    n = 8
    a = FourBarVisionVectorEnv(n, uncertainty="paper")
    b = FourBarVisionTorchVectorEnv(n, uncertainty="paper", tensors=True)
    a.reset(seed=2)
    obs_t, info_t = b.reset(seed=2)
    assert isinstance(obs_t, torch.Tensor) and obs_t.dtype == torch.float32
    assert isinstance(info_t["reactions"], torch.Tensor)
    act = np.full((n, 1), 0.3)
    a.step(act)
    b.step(torch.full((n, 1), 0.3, dtype=torch.float64))
    mask = np.array([True, False] * 4)
    oa, ia = a.reset(options={"reset_mask": mask})
    ob, ib = b.reset(options={"reset_mask": mask})
    assert _worst_relative(oa, ob.numpy()) < 1e-12
    ib = {k: v for k, v in ib.items()}
    assert _worst_relative(ia["reactions"], ib["reactions"].numpy()) < 1e-12


def test_gym_make_vec_takes_the_backend_and_refuses_mixed_options() -> None:
    envs = gym.make_vec("FourBarVisionPaper-v0", num_envs=4, backend="torch", device="cpu")
    assert isinstance(envs, FourBarVisionTorchVectorEnv) and envs.max_episode_steps == 1800
    obs, _ = envs.reset(seed=0)
    assert isinstance(obs, np.ndarray) and obs.shape == (4, 4)
    with pytest.raises(ValueError, match="backend='torch'"):
        gym.make_vec("FourBarVision-v0", num_envs=4, device="cpu")
    with pytest.raises(ValueError, match="backend"):
        gym.make_vec("FourBarVision-v0", num_envs=4, backend="jax")
    with pytest.raises(ValueError, match="SAME_STEP"):
        FourBarVisionTorchVectorEnv(2, autoreset_mode="SameStep")
    with pytest.raises(ValueError, match="ideal lens"):
        FourBarVisionTorchVectorEnv(2, camera_model="pinhole", distortion=(-0.2, 0, 0, 0, 0))
    with pytest.raises(ValueError, match="rng"):
        FourBarVisionTorchVectorEnv(2, rng="cupy")


def test_device_generator_draws_table3_noise_reproducibly() -> None:
    def offsets(seed: int) -> torch.Tensor:
        env = FourBarVisionTorchVectorEnv(512, uncertainty="paper", rng="torch", tensors=True)
        env.reset(seed=seed)
        info = env.step(torch.zeros(512, 1))[-1]
        return info["uncertainty"]["centroid_offsets_px"]

    a, b = offsets(3), offsets(3)
    assert torch.equal(a, b) and not torch.equal(a, offsets(4))
    # Table 3: each centroid offset is Gaussian with a 2 px standard deviation.
    assert abs(float(a.std()) - 2.0) < 0.1 and abs(float(a.mean())) < 0.1


def test_float32_physics_agrees_with_float64() -> None:
    """The closed form runs in float32; the crank state is integrated in float64 (without it,
    the float32 angle drifted 0.012 rad in 30 s of simulated time, 1.2 mm at the markers,
    and an unreduced angle of hundreds of radians lost 1e-4 rad in float32)."""
    kw = {"max_episode_steps": 2000, "tensors": True}
    hi = FourBarVisionTorchVectorEnv(8, **kw)
    lo = FourBarVisionTorchVectorEnv(8, dtype=torch.float32, **kw)
    hi.reset(seed=1)
    lo.reset(seed=1)
    act = torch.linspace(-1, 1, 8)[:, None]
    for _ in range(600):  # 10 s: the fastest crank is past 250 rad
        a, b = hi.step(act)[-1], lo.step(act)[-1]
    assert b["reactions"].dtype == torch.float32
    assert torch.equal(a["crank"]["angle"], b["crank"]["angle"])
    span = float(a["reactions"].abs().max())
    assert float((a["reactions"] - b["reactions"].double()).abs().max()) < 1e-5 * span
    assert float((a["points"] - b["points"].double()).abs().max()) < 1e-3  # mm


def test_the_fixed_pivot_is_held_on_tensors_as_on_arrays() -> None:
    """A hidden P0 is held at the mean of its measured pixels (the chain's hold_pivot) by the
    same sums on tensors as on numpy arrays, envs by env, frame after frame."""
    from vsensor_env.measurement.chain import NO_PIVOT, hold_pivot

    rng = np.random.default_rng(0)
    n = 32
    state_np = tuple(np.zeros(n) if k < 2 else np.zeros(n, np.int64) for k in range(3))
    state_t = tuple(torch.as_tensor(s) for s in state_np)
    for _ in range(20):
        px = [rng.normal(500, 3, n) for _ in range(6)]
        hidden = rng.random(n) < 0.4
        px[0][hidden] = px[1][hidden] = np.nan
        out_np, state_np = hold_pivot(tuple(px), state_np)
        out_t, state_t = hold_pivot(tuple(torch.as_tensor(p) for p in px), state_t)
        for a, b in zip(out_np, out_t, strict=True):
            np.testing.assert_allclose(b.numpy(), a, rtol=1e-12, equal_nan=True)
    assert NO_PIVOT[2] == 0
