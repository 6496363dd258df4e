"""An exponential moving average of the trained weights, the weights a checkpoint deploys when it is on.

Flow-matching policies trained for a few thousand steps end on whatever the last noisy updates left, and two
training seeds with the same final loss can differ a lot in closed loop. The average of the last few hundred steps'
weights (Polyak averaging, as diffusion policies and TD-MPC keep) costs one copy of the trained parameters; what it
moved on held-out seeds is in `docs/results.md`.
LeRobot's training loop calls `policy.update()` after every optimiser step; SmolMemPolicy passes it here. The decay
warms up as `min(decay, (1 + n) / (10 + n))` after n updates, so the average of a short run is not dominated by its
random start. Checkpoints save the average; resuming a run starts from it.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class WeightAverage:
    """The running average of `module`'s trainable parameters (those with requires_grad when it is built)."""

    def __init__(self, module: nn.Module, decay: float):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"--policy.weight_average_decay must be 0 (off) or in (0, 1), got {decay}")
        self.decay = decay
        self.updates = 0
        self.shadow: dict[str, Tensor] = {n: p.detach().clone() for n, p in module.named_parameters()
                                          if p.requires_grad}
        # tied parameters appear once above; every name of one reads its one average
        first = {id(p): n for n, p in module.named_parameters()}
        self.aliases = {n: first[id(p)] for n, p in module.named_parameters(remove_duplicate=False)
                        if first[id(p)] in self.shadow}

    def current_decay(self) -> float:
        return min(self.decay, (1 + self.updates) / (10 + self.updates))

    @torch.no_grad()
    def update(self, module: nn.Module) -> None:
        """Fold the module's current weights into the average (after an optimiser step)."""
        decay = self.current_decay()
        params = dict(module.named_parameters())
        for name, avg in self.shadow.items():
            p = params[name].detach()
            if avg.device != p.device or avg.dtype != p.dtype:  # moved to another device, or cast, after building
                self.shadow[name] = avg = avg.to(device=p.device, dtype=p.dtype)
            avg.lerp_(p, 1.0 - decay)
        self.updates += 1

    def averaged(self, state_dict: dict[str, Tensor]) -> dict[str, Tensor]:
        """`state_dict` with the averaged parameters in place of the current ones (the rest, buffers and frozen
        parts, as they are)."""
        return {k: (self.shadow[self.aliases[k]].to(v.dtype) if k in self.aliases else v)
                for k, v in state_dict.items()}
