"""The layout a policy reads when its batch carries none: the episode's first frame through a layout perception that
is part of the checkpoint, normalised as the policy's training data was.

A policy told the layout (`--policy.use_environment_state=true`) learns from a dataset whose
`observation.environment_state` holds it; trained on kinematic labels (`smolmem.perception.kinematic`), that is
what a real arm's recording already shows. At run time no one tells it: `PerceivedLayout` predicts the layout from
the cameras and the instruction at the first frame of an episode, and the policy holds it until `reset()`, so
`lerobot-eval` and `lerobot-rollout` run the one checkpoint on pixels alone. Several perceptions (trained with other
seeds) make an ensemble: their predictions are averaged before decoding, so the yaw is the circular mean of its
sin/cos targets.
"""

from __future__ import annotations

import json
from dataclasses import asdict

import torch
from torch import Tensor, nn

from smolmem.errors import SmolMemError
from smolmem.perception.model import LayoutPerception, LayoutPerceptionConfig, decode_targets

NORMALIZER_EPS = 1e-8  # LeRobot's NormalizerProcessorStep: (x - mean) / (std + eps)


def perception_settings(perceptions: list[LayoutPerception]) -> str:
    """Perceptions' settings as the JSON text a SmolMemConfig keeps (`layout_perception`): one object for one
    perception, a list for an ensemble."""
    settings = [asdict(p.config) for p in perceptions]
    return json.dumps(settings[0] if len(settings) == 1 else settings, sort_keys=True)


def _read_settings(settings: str) -> list[LayoutPerceptionConfig]:
    try:
        raw = json.loads(settings)
        return [LayoutPerceptionConfig(**item) for item in (raw if isinstance(raw, list) else [raw])]
    except (TypeError, ValueError) as err:
        raise SmolMemError(f"the policy's layout_perception settings cannot be read ({err}); use the config.json "
                           "saved with the checkpoint") from err


class PerceivedLayout(nn.Module):
    """Frozen layout perceptions (one, or an ensemble) and the environment-state statistics of the policy's
    training data."""

    def __init__(self, settings: str, state_dim: int):
        super().__init__()
        configs = _read_settings(settings)
        self.perception = LayoutPerception(configs[0]).requires_grad_(False).eval()
        # the ensemble's other members; a single perception keeps the checkpoint keys it always had
        self.ensemble = nn.ModuleList(LayoutPerception(c).requires_grad_(False).eval() for c in configs[1:])
        self.register_buffer("state_mean", torch.zeros(state_dim))
        self.register_buffer("state_std", torch.ones(state_dim))

    @classmethod
    def from_perceptions(cls, perceptions: list[LayoutPerception], config, mean, std) -> PerceivedLayout:
        """Trained perceptions (several: an ensemble) for a policy config (whose `layout_perception` it fills in)
        and the environment-state statistics of the policy's training data."""
        if not perceptions:
            raise SmolMemError("no layout perception given")
        dim = config.env_state_feature.shape[0]
        if any(len(p.config.target_mean) != 7 for p in perceptions) or dim != 6:
            raise SmolMemError(f"the layout perception predicts the twins' 6 layout values; this policy reads {dim}")
        first = perceptions[0].config
        for p in perceptions[1:]:
            if p.config.cameras != first.cameras or p.config.image_size != first.image_size:
                raise SmolMemError(f"an ensemble's perceptions must read the same cameras at the same size: "
                                   f"{first.cameras} at {first.image_size} px, and {p.config.cameras} at "
                                   f"{p.config.image_size} px")
        config.layout_perception = perception_settings(perceptions)
        module = cls(config.layout_perception, dim)
        for member, trained in zip(module.members, perceptions, strict=True):
            member.load_state_dict(trained.state_dict())
        module.set_statistics(mean, std)
        return module

    @property
    def members(self) -> list[LayoutPerception]:
        return [self.perception, *self.ensemble]

    @property
    def cameras(self) -> list[str]:
        return self.perception.config.cameras

    def set_statistics(self, mean, std) -> None:
        self.state_mean.copy_(torch.as_tensor(mean, dtype=torch.float32).reshape(-1))
        self.state_std.copy_(torch.as_tensor(std, dtype=torch.float32).reshape(-1))

    def train(self, mode: bool = True):
        super().train(mode)
        for member in self.members:
            member.eval()  # frozen: trained on their own before the policy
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
        outs = []
        for member in self.members:  # each its own vocabulary and target statistics
            ids, lengths = member.batch_tokens([str(t) for t in tasks])
            outs.append(member(images, ids, lengths) * member.std + member.mean)
        out = torch.stack(outs).mean(0)
        state = torch.from_numpy(self.perception.config.fix_constants(decode_targets(out.numpy())))
        state = state.to(self.state_mean.device)
        return (state - self.state_mean) / (self.state_std + NORMALIZER_EPS)
