"""The registered vector entry points: ``gym.make_vec(id, num_envs=N, backend=...)``.

``backend="numpy"`` (the default) is :class:`~vsensor_env.envs.vector.FourBarVisionVectorEnv`;
``backend="torch"`` is :class:`~vsensor_env.envs.vector_torch.FourBarVisionTorchVectorEnv`
(imported only then: the numpy backend never loads torch), which also takes ``device``,
``rng``, ``tensors`` and ``dtype``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from vsensor_env._extras import require_extra
from vsensor_env.envs.vector import FourBarVisionVectorEnv

__all__ = ["BACKENDS", "paper_vector_env", "vector_env"]

#: Array libraries the native vector env runs on.
BACKENDS = ("numpy", "torch")
_TORCH_ONLY = ("device", "rng", "tensors", "dtype")


def vector_env(num_envs: int = 1, *, backend: str = "numpy", **kwargs: Any) -> Any:
    """Vector entry point of ``FourBarVision-v0`` on ``backend`` (module docstring)."""
    if backend == "numpy":
        given = sorted(k for k in _TORCH_ONLY if k in kwargs)
        if given:
            raise ValueError(
                f"{', '.join(given)} need backend='torch'; the numpy backend runs on the CPU"
            )
        return FourBarVisionVectorEnv(num_envs, **kwargs)
    if backend == "torch":
        require_extra("torch", what="the vector env's torch backend")
        from vsensor_env.envs.vector_torch import FourBarVisionTorchVectorEnv

        return FourBarVisionTorchVectorEnv(num_envs, **kwargs)
    raise ValueError(f"backend={backend!r} must be one of {BACKENDS}")


def paper_vector_env(
    num_envs: int = 1,
    *,
    uncertainty: str | Mapping[str, Any] | None = "paper",
    backend: str = "numpy",
    **kwargs: Any,
) -> Any:
    """Vector entry point of ``FourBarVisionPaper-v0``: :func:`vector_env` with the paper's
    uncertainty (Table 3 by default)."""
    return vector_env(num_envs, uncertainty=uncertainty, backend=backend, **kwargs)
