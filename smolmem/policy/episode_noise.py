"""The flow-matching noise a policy starts each chunk from at inference, seeded by its episode's first observation.

With noise from torch's global generator, an episode's actions depend on everything that drew from it before
(the policy's construction, earlier episodes in the same process), so the same seed gave another outcome when
evaluation split its seeds between more workers, or batched them differently. Seeded by what the episode first
shows (its joints and first camera, as the policy receives them), every episode draws the same noise wherever and
with whatever it runs, and on a real arm no two episodes start alike, so the noise stays as random as before.
"""

from __future__ import annotations

import hashlib

import torch
from torch import Tensor


def observation_seed(tensors: list[Tensor], sample: int) -> int:
    """A 63-bit seed from one sample's values of `tensors` (bit for bit: the same observation, the same seed)."""
    digest = hashlib.blake2b(digest_size=8)
    for t in tensors:
        digest.update(t[sample].detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return int.from_bytes(digest.digest(), "little") >> 1


class EpisodeNoise:
    """One generator per batch sample, seeded at the episode's first chunk (a fresh one at every episode start)."""

    def __init__(self) -> None:
        self._generators: list[torch.Generator] | None = None

    def sample(self, first_observation: list[Tensor], shape: tuple[int, ...], device: torch.device | str) -> Tensor:
        """Noise (B, *shape): the next draws of each sample's generator (seeded from `first_observation` once)."""
        b = first_observation[0].shape[0]
        if self._generators is None or len(self._generators) != b:
            self._generators = [torch.Generator().manual_seed(observation_seed(first_observation, i)) for i in range(b)]
        return torch.stack([torch.randn(shape, generator=g) for g in self._generators]).to(device)
