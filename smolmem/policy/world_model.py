"""The tiny latent world model ("imagination") and how its imagined tokens join the perceptual stream.

`LatentWorldModel` maps the frozen backbone's visual tokens of frame t (and optionally the first k
planned actions) to that backbone's tokens of frame t+k. It is distilled: its targets are the frozen
backbone's own features of the future frame, so no pixel is generated. It is trained first, then
frozen; `ImaginationFusion` refines the imagined tokens with a little self-attention and lets the
memory-augmented perceptual tokens read them by cross-attention and a gate.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from smolmem.policy.memory import GateFusion, RetrievalBlock


class LatentWorldModel(nn.Module):
    def __init__(self, feature_dim: int, num_tokens: int, dim: int = 256, layers: int = 4, heads: int = 4,
                 action_dim: int = 0, horizon: int = 8):
        super().__init__()
        self.horizon = horizon
        self.action_dim = action_dim
        self.in_proj = nn.Linear(feature_dim, dim)
        self.action_proj = nn.Linear(action_dim, dim) if action_dim else None
        self.pos = nn.Parameter(torch.randn(num_tokens + (horizon if action_dim else 0), dim) * 0.02)
        layer = nn.TransformerEncoderLayer(dim, heads, 4 * dim, dropout=0.0, norm_first=True, activation="gelu")
        self.blocks = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)
        self.out_proj = nn.Linear(dim, feature_dim)

    def forward(self, tokens: Tensor, actions: Tensor | None = None, token_mask: Tensor | None = None) -> Tensor:
        """tokens (B, N, feature_dim) of frame t -> predicted tokens (B, N, feature_dim) of frame t+horizon."""
        n = tokens.shape[1]
        x = self.in_proj(tokens)
        if self.action_proj is not None:
            if actions is None:
                raise ValueError("this world model was built with action conditioning: pass the planned actions")
            x = torch.cat([x, self.action_proj(actions[:, : self.horizon])], dim=1)
        x = x + self.pos[: x.shape[1]]
        pad = None
        if token_mask is not None:
            pad = ~token_mask
            if self.action_proj is not None:
                pad = torch.cat([pad, torch.zeros(pad.shape[0], self.horizon, dtype=torch.bool, device=pad.device)], 1)
        x = run_seq_first(self.blocks, x, pad)
        return self.out_proj(self.norm(x[:, :n]))


def run_seq_first(layers: nn.Module, x: Tensor, pad: Tensor | None) -> Tensor:
    """Run seq-first Transformer encoder layers on a batch-first (B, N, D) tensor.

    With `batch_first=True`, PyTorch's attention transposes its input to a non-contiguous view and its
    input projection then falls back to a batched matmul that copies the weight once per token (2.5x
    the whole training step on a CPU); a contiguous seq-first input keeps it one matrix product.
    """
    return layers(x.transpose(0, 1).contiguous(), src_key_padding_mask=pad).transpose(0, 1)


def distillation_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None, per_sample: bool = False) -> Tensor:
    """Cosine distance plus smooth-L1 on normalised features, averaged over valid tokens (per sample if asked)."""
    target = target.detach()
    per_token = (1 - F.cosine_similarity(pred, target, dim=-1)) + F.smooth_l1_loss(
        F.layer_norm(pred, pred.shape[-1:]), F.layer_norm(target, target.shape[-1:]), reduction="none").mean(-1)
    mask = torch.ones_like(per_token) if mask is None else mask.to(per_token.dtype)
    if per_sample:
        return (per_token * mask).sum(1) / mask.sum(1).clamp(min=1)
    return (per_token * mask).sum() / mask.sum().clamp(min=1)


class ImaginationFusion(nn.Module):
    """Refine imagined tokens, then fuse them into the perceptual stream by cross-attention and a gate."""

    def __init__(self, feature_dim: int, dim: int, heads: int = 4, fusion: str = "gate"):
        super().__init__()
        self.proj = nn.Linear(feature_dim, dim)
        self.refine = nn.TransformerEncoderLayer(dim, heads, 2 * dim, dropout=0.0, norm_first=True)
        self.read = RetrievalBlock(dim, heads)
        self.gate = GateFusion(dim, fusion)

    def forward(self, perceptual: Tensor, imagined: Tensor, imagined_mask: Tensor | None = None) -> Tensor:
        pad = None if imagined_mask is None else ~imagined_mask
        refined = run_seq_first(self.refine, self.proj(imagined), pad)
        read = self.read(perceptual, refined, refined, imagined_mask)
        return self.gate(perceptual, read)
