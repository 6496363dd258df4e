"""The layout a policy reads when its batch carries none: the episode's first frame through a layout perception that
is part of the checkpoint, normalised as the policy's training data was.

A policy told the layout (`--policy.use_environment_state=true`) learns from a dataset whose
`observation.environment_state` holds it; trained on kinematic labels (`smolmem.perception.kinematic`), that is
what a real arm's recording already shows. At run time no one tells it: `PerceivedLayout` predicts the layout from
the cameras and the instruction at the first frame of an episode, and the policy holds it until `reset()`, so
`lerobot-eval` and `lerobot-rollout` run the one checkpoint on pixels alone.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import TYPE_CHECKING

import torch
from lerobot.utils.constants import OBS_ENV_STATE
from torch import Tensor, nn

from smolmem.errors import SmolMemError
from smolmem.perception.model import LayoutPerception, LayoutPerceptionConfig, decode_targets

if TYPE_CHECKING:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from smolmem.policy.configuration_smolmem import SmolMemConfig

NORMALIZER_EPS = 1e-8  # LeRobot's NormalizerProcessorStep: (x - mean) / (std + eps)


def perception_settings(perception: LayoutPerception) -> str:
    """A perception's settings as the JSON text a SmolMemConfig keeps (`layout_perception`)."""
    return json.dumps(asdict(perception.config), sort_keys=True)


class PerceivedLayout(nn.Module):
    """A frozen layout perception and the environment-state statistics of the policy's training data."""

    def __init__(self, settings: str, state_dim: int):
        super().__init__()
        try:
            config = LayoutPerceptionConfig.from_saved(json.loads(settings))
        except (TypeError, ValueError) as err:
            raise SmolMemError(f"the policy's layout_perception settings cannot be read ({err}); use the config.json "
                               "saved with the checkpoint") from err
        self.perception = LayoutPerception(config).requires_grad_(False).eval()
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))

    @classmethod
    def from_perception(cls, perception: LayoutPerception, config, mean, std) -> PerceivedLayout:
        """A trained perception for a policy config (whose `layout_perception` it fills in) and the environment-state
        statistics of the policy's training data."""
        dim = config.env_state_feature.shape[0]
        if len(perception.config.target_mean) != 7 or dim != 6:
            raise SmolMemError(f"the layout perception predicts the twins' 6 layout values; this policy reads {dim}")
        config.layout_perception = perception_settings(perception)
        module = cls(config.layout_perception, dim)
        module.perception.load_state_dict(perception.state_dict())
        module.set_statistics(mean, std)
        return module

    @classmethod
    def for_policy(cls, config: SmolMemConfig, meta: LeRobotDatasetMetadata | None) -> PerceivedLayout | None:
        """A policy's own layout perception (None: it has none): read from `layout_perception_path` when training
        starts (normalised with the dataset's statistics in `meta`), rebuilt from the settings in the config when a
        checkpoint loads (its weights are in the checkpoint)."""
        if not config.use_environment_state or not (config.layout_perception or config.layout_perception_path):
            return None
        if config.layout_perception:
            return cls(config.layout_perception, config.env_state_feature.shape[0])
        stats = (getattr(meta, "stats", None) or {}).get(OBS_ENV_STATE, {})
        if stats.get("mean") is None or stats.get("std") is None:
            raise SmolMemError(f"--policy.layout_perception_path needs the dataset's {OBS_ENV_STATE} statistics "
                               "(meta/stats.json) to normalise what it perceives as training did")
        return cls.from_perception(LayoutPerception.load(config.layout_perception_path), config, stats["mean"],
                                   stats["std"])

    @property
    def cameras(self) -> list[str]:
        return self.perception.config.cameras

    def set_statistics(self, mean, std) -> None:
        self.state_mean.copy_(torch.as_tensor(mean, dtype=torch.float32).reshape(-1))
        self.state_std.copy_(torch.as_tensor(std, dtype=torch.float32).reshape(-1))

    def train(self, mode: bool = True):
        super().train(mode)
        self.perception.eval()  # frozen: trained on its own before the policy
        return self

    @torch.no_grad()
    def forward(self, batch: dict[str, Tensor]) -> Tensor:
        """Normalised environment state (B, D) from a preprocessed batch's current images and `task` strings."""
        images = {}
        for cam in self.cameras:
            x = batch.get(f"observation.images.{cam}")
            if x is None:
                raise SmolMemError(f"the policy's layout perception reads camera {cam!r} and the batch has "
                                   f"{sorted(k for k in batch if k.startswith('observation.images.'))}: rename the "
                                   "cameras with --rename_map")
            x = x[:, -1] if x.dim() == 5 else x
            size = self.perception.config.image_size
            if x.shape[-2:] != (size, size):
                raise SmolMemError(f"the policy's layout perception was trained on {size}-pixel images; camera "
                                   f"{cam!r} gives {tuple(x.shape[-2:])}: record or render at {size}x{size}")
            images[cam] = x.float().cpu()
        tasks = batch.get("task")
        if isinstance(tasks, str):
            tasks = [tasks]
        b = next(iter(images.values())).shape[0]
        if not tasks or len(tasks) != b:
            raise SmolMemError("the policy's layout perception needs the instruction of every sample (the batch's "
                               "'task' strings): run the batch through the policy's preprocessor")
        ids, lengths = self.perception.batch_tokens([str(t) for t in tasks])
        out = self.perception.averaged(images, ids, lengths) * self.perception.std + self.perception.mean
        state = torch.from_numpy(self.perception.config.fix_constants(decode_targets(out.numpy())))
        state = state.to(self.state_mean.device)
        return (state - self.state_mean) / (self.state_std + NORMALIZER_EPS)
