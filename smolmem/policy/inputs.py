"""What a SmolMem policy reads from a preprocessed LeRobot batch, checked: cameras (with a mask for absent
optional ones), joint state and the tokenized instruction, as one `PolicyInputs`; and each sample's frame index.

Every check names the keys and the fix (a rename map, `--policy.optional_cameras`, the policy's preprocessor).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE
from torch import Tensor

from smolmem.errors import SmolMemError
from smolmem.policy.configuration_smolmem import SmolMemConfig

IMAGE_PREFIX = "observation.images."


class PolicyInputs(NamedTuple):
    """One batch's inputs; `images` and `camera_mask` are None for frames whose prefix is cached."""

    images: Tensor | None  # (B, G, C, 3, H, W), zeros for an absent optional camera
    camera_mask: Tensor | None  # (B, C) bool: which cameras the batch has
    state: Tensor  # (B, G, S)
    lang_ids: Tensor  # (B, L)
    lang_mask: Tensor  # (B, L) bool


def policy_inputs(batch: dict[str, Tensor], config: SmolMemConfig, state_dim: int,
                  images_optional: bool = False) -> PolicyInputs:
    """The batch's inputs in the policy's camera order. With `images_optional` a batch without any camera gives
    images and camera mask None (frames whose prefix is cached, e.g. after `fill_prefix_cache`)."""
    camera_keys = config.camera_keys
    extra = [k for k in batch if k.startswith(IMAGE_PREFIX) and not k.endswith("_is_pad") and k not in camera_keys]
    if extra:
        raise SmolMemError(
            f"unexpected camera key(s) {extra}; this policy was trained on {camera_keys}: rename them with "
            "--rename_map='{\"" + extra[0] + "\": \"" + camera_keys[0] + "\"}' or drop them")
    present = [k for k in camera_keys if k in batch]
    if not present and images_optional and batch.get(OBS_STATE) is not None and OBS_LANGUAGE_TOKENS in batch:
        state = batch[OBS_STATE]
        return PolicyInputs(None, None, state if state.dim() == 3 else state[:, None], batch[OBS_LANGUAGE_TOKENS],
                            batch[OBS_LANGUAGE_ATTENTION_MASK].bool())
    if not present:
        raise SmolMemError(f"the batch has none of the policy's cameras {camera_keys}: rename yours with "
                           "--rename_map='{\"observation.images.<yours>\": \"" + camera_keys[0] + "\"}'")
    missing = [k for k in camera_keys if k not in batch]
    required_missing = [k for k in missing if k.removeprefix(IMAGE_PREFIX) not in config.optional_cameras
                        and k not in config.optional_cameras]
    if required_missing:
        raise SmolMemError(
            f"missing camera key(s) {required_missing}; the policy expects {camera_keys}: rename your cameras "
            "with --rename_map, or list absent ones in --policy.optional_cameras to mask them")
    ref = batch[present[0]]
    grouped = ref.dim() == 5
    b = ref.shape[0]
    g = ref.shape[1] if grouped else 1
    h, w = ref.shape[-2:]
    imgs, cam_mask = [], []
    for k in camera_keys:
        if k in batch:
            imgs.append(batch[k] if grouped else batch[k][:, None])
            cam_mask.append(torch.ones(b, dtype=torch.bool, device=ref.device))
        else:
            imgs.append(torch.zeros(b, g, 3, h, w, device=ref.device))
            cam_mask.append(torch.zeros(b, dtype=torch.bool, device=ref.device))
    images = torch.stack(imgs, dim=2)  # each backbone resizes to its own input size
    state = batch.get(OBS_STATE)
    if state is None and (config.training_stage == "world_model" or not state_dim):
        state = torch.zeros(b, g, max(1, state_dim), device=ref.device)  # not used by this stage
    elif state is None:
        raise SmolMemError(f"the batch has no {OBS_STATE}; the policy expects {state_dim} joint values")
    elif state.dim() == 2:
        state = state[:, None]
    if state_dim and state.shape[-1] != state_dim:
        raise SmolMemError(f"observation.state has {state.shape[-1]} values, the policy expects {state_dim}")
    if OBS_LANGUAGE_TOKENS not in batch:
        raise SmolMemError("the batch has no tokenized instruction: run it through the policy's preprocessor "
                           "(make_smolmem_pre_post_processors) so the task string is tokenized")
    return PolicyInputs(images, torch.stack(cam_mask, dim=1), state, batch[OBS_LANGUAGE_TOKENS],
                        batch[OBS_LANGUAGE_ATTENTION_MASK].bool())


def frame_index(batch: dict[str, Tensor], fps: float | None) -> Tensor | None:
    """Each sample's frame index in its episode: given, or from the timestamp LeRobot's processors keep (they
    drop `frame_index`); None when neither tells it."""
    if "frame_index" in batch:
        return batch["frame_index"]
    if "timestamp" in batch and fps:
        return torch.round(batch["timestamp"].double() * fps).long()
    return None
