"""What a policy makes of a told environment state: a perception-like offset of its (x, y) values per training sample,
and the values it ignores."""

from __future__ import annotations

import torch
from torch import Tensor

from smolmem.errors import SmolMemError
from smolmem.schema import ENVIRONMENT_STATE_NAMES, PLANAR, environment_state_index


def xy_std(names: list[str], std) -> list[float]:
    """The dataset's std of each value on the table's plane (object and goal x, y), 0 for the others (the
    noise's scale, kept in the config); `names` are a twin kind's, in `ENVIRONMENT_STATE_NAMES` order."""
    values = torch.as_tensor(std).reshape(-1).tolist()
    if len(values) != len(names) or len(names) != len(ENVIRONMENT_STATE_NAMES):
        raise SmolMemError(f"environment_state_train_noise needs the twins' {len(ENVIRONMENT_STATE_NAMES)} "
                           f"environment-state values {ENVIRONMENT_STATE_NAMES}; the dataset has {list(names)}")
    return [float(v) if i in PLANAR else 0.0 for i, v in enumerate(values)]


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
    try:
        return [environment_state_index(n) for n in names]
    except ValueError as err:
        raise SmolMemError(f"--policy.environment_state_ignore: {err}") from err


def hold_ignored(env_state: Tensor, dims: list[int]) -> Tensor:
    """The normalised state with the ignored values at 0, the dataset's mean."""
    if not dims:
        return env_state
    keep = torch.ones(env_state.shape[-1], device=env_state.device, dtype=env_state.dtype)
    keep[dims] = 0
    return env_state * keep
