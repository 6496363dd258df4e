"""What a policy makes of a told environment state: a perception-like offset of its (x, y) values per training sample,
and the values it ignores."""

from __future__ import annotations

import torch
from torch import Tensor

from smolmem.errors import SmolMemError


def xy_std(names: list[str], std) -> list[float]:
    """The dataset's std of each (x, y)-named value, 0 for the others (the noise's scale, kept in the config)."""
    return [float(v) if str(n).endswith((".x", ".y")) else 0.0
            for n, v in zip(names, torch.as_tensor(std).reshape(-1).tolist(), strict=True)]


def perception_like_offset(env_state: Tensor, std: list[float] | None, sigma: float) -> Tensor:
    """One Gaussian draw of `sigma` metres per sample of a (B, G, D) normalised state, shared by its G frames, on
    the values `std` scales (in normalised units: metres / the dataset's std)."""
    if std is None or len(std) != env_state.shape[-1]:
        raise SmolMemError("environment_state_train_noise needs the dataset's observation.environment_state "
                           "std (kept when the policy is made from a dataset's metadata, as lerobot-train does)")
    scale = torch.tensor(std, device=env_state.device)
    scale = torch.where(scale > 0, sigma / scale.clamp_min(1e-6), 0.0)
    return torch.randn(env_state.shape[0], 1, env_state.shape[-1], device=env_state.device) * scale


def ignored_dims(names: list[str]) -> list[int]:
    """Indices in a twin's environment_state of the named values ("object.yaw", ...)."""
    from smolmem.sim.tasks.base import ENVIRONMENT_STATE_NAMES

    unknown = [n for n in names if n not in ENVIRONMENT_STATE_NAMES]
    if unknown:
        raise SmolMemError(f"--policy.environment_state_ignore: unknown {unknown}; the twins' environment_state "
                           f"holds {ENVIRONMENT_STATE_NAMES}")
    return [ENVIRONMENT_STATE_NAMES.index(n) for n in names]


def hold_ignored(env_state: Tensor, dims: list[int]) -> Tensor:
    """The normalised state with the ignored values at 0, the dataset's mean."""
    if not dims:
        return env_state
    keep = torch.ones(env_state.shape[-1], device=env_state.device, dtype=env_state.dtype)
    keep[dims] = 0
    return env_state * keep
