"""The action expert: interleaved cross-attention to the backbone's per-layer keys/values and causal
self-attention among action tokens, predicting a flow-matching velocity for a chunk of actions.

Cross-attention layers see the backbone prefix (and any memory/imagination tokens) through keys and
values that do not depend on the noisy actions, so `build_context` computes them once per chunk and
every denoising step reuses them. With `prefix_self_attn`, self-attention layers see their backbone layer's
prefix too, before the earlier action tokens, as SmolVLA's do: with a 2-layer expert that is what lets
its one cross-attention layer ask for something the instruction named.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from smolmem.policy.attention import attention
from smolmem.policy.memory import sinusoidal_encoding


@dataclass(frozen=True)
class ExpertShape:
    width: int
    layers: int
    heads: int
    kv_heads: int
    head_dim: int
    ffn: int
    context_kv_dim: int  # per-layer key/value width of the backbone (kv_heads * head_dim)
    extra_dim: int  # width of memory / imagination tokens appended to the cross-attention context
    self_attn_every: int = 2
    prefix_self_attn: bool = False  # self-attention layers also read their backbone layer's prefix


class RMSNorm(nn.Module):
    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(dim))
        self.eps = eps

    def forward(self, x: Tensor) -> Tensor:
        return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + self.eps) * self.weight


class SwiGLU(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.gate, self.up, self.down = nn.Linear(dim, hidden, bias=False), nn.Linear(dim, hidden, bias=False), \
            nn.Linear(hidden, dim, bias=False)

    def forward(self, x: Tensor) -> Tensor:
        return self.down(F.silu(self.gate(x)) * self.up(x))


@dataclass
class LayerContext:
    """Projected keys/values (B, kv_heads, T, head_dim) and a key mask (B, T) for one cross layer."""

    k: Tensor
    v: Tensor
    mask: Tensor


class ExpertLayer(nn.Module):
    def __init__(self, s: ExpertShape, cross: bool):
        super().__init__()
        self.cross, self.s = cross, s
        self.norm1, self.norm2 = RMSNorm(s.width), RMSNorm(s.width)
        self.q_proj = nn.Linear(s.width, s.heads * s.head_dim, bias=False)
        kv_in = s.context_kv_dim if cross else s.width
        self.k_proj = nn.Linear(kv_in, s.kv_heads * s.head_dim, bias=False)
        self.v_proj = nn.Linear(kv_in, s.kv_heads * s.head_dim, bias=False)
        if cross:  # memory / imagination tokens enter the same attention through their own projections
            self.extra_k = nn.Linear(s.extra_dim, s.kv_heads * s.head_dim, bias=False)
            self.extra_v = nn.Linear(s.extra_dim, s.kv_heads * s.head_dim, bias=False)
        self.sees_prefix = cross or s.prefix_self_attn
        if not cross and s.prefix_self_attn:
            self.prefix_k = nn.Linear(s.context_kv_dim, s.kv_heads * s.head_dim, bias=False)
            self.prefix_v = nn.Linear(s.context_kv_dim, s.kv_heads * s.head_dim, bias=False)
        self.o_proj = nn.Linear(s.heads * s.head_dim, s.width, bias=False)
        self.mlp = SwiGLU(s.width, s.ffn)

    def _heads(self, x: Tensor, n: int) -> Tensor:
        return x.view(x.shape[0], x.shape[1], n, self.s.head_dim).transpose(1, 2)

    def project_context(self, kv: tuple[Tensor, Tensor], mask: Tensor, extra: Tensor | None,
                        extra_mask: Tensor | None) -> LayerContext:
        """Backbone (k, v) of shape (B, kvh_b, T, hd_b) plus extra tokens (B, M, extra_dim) -> this layer's K/V.

        A self-attention layer takes the backbone's part only (memory and imagination join cross-attention)."""
        k, v = kv
        k_proj, v_proj = (self.k_proj, self.v_proj) if self.cross else (self.prefix_k, self.prefix_v)
        dtype = k_proj.weight.dtype
        k, v = k.to(dtype), v.to(dtype)
        b, _, t, _ = k.shape
        k = self._heads(k_proj(k.transpose(1, 2).reshape(b, t, -1)), self.s.kv_heads)
        v = self._heads(v_proj(v.transpose(1, 2).reshape(b, t, -1)), self.s.kv_heads)
        if extra is not None and self.cross:
            extra = extra.to(dtype)
            k = torch.cat([k, self._heads(self.extra_k(extra), self.s.kv_heads)], dim=2)
            v = torch.cat([v, self._heads(self.extra_v(extra), self.s.kv_heads)], dim=2)
            mask = torch.cat([mask, extra_mask], dim=1)
        return LayerContext(k, v, mask)

    def forward(self, x: Tensor, ctx: LayerContext | None) -> Tensor:
        h = self.norm1(x)
        q = self._heads(self.q_proj(h), self.s.heads)
        if self.cross:
            out = attention(q, ctx.k, ctx.v, ctx.mask)
        else:
            k = self._heads(self.k_proj(h), self.s.kv_heads)
            v = self._heads(self.v_proj(h), self.s.kv_heads)
            if ctx is None:
                out = attention(q, k, v, causal=True)
            else:  # prefix first, then the action tokens causally
                own = torch.ones(x.shape[0], x.shape[1], dtype=torch.bool, device=x.device)
                out = attention(q, torch.cat([ctx.k, k.to(ctx.k.dtype)], 2), torch.cat([ctx.v, v.to(ctx.v.dtype)], 2),
                                torch.cat([ctx.mask, own], 1), causal=True)
        x = x + self.o_proj(out.transpose(1, 2).reshape(x.shape[0], x.shape[1], -1))
        return x + self.mlp(self.norm2(x))


class ActionExpert(nn.Module):
    """Velocity field v(x_t, t | context) over an action chunk."""

    def __init__(self, s: ExpertShape, action_dim: int, chunk_size: int):
        super().__init__()
        self.s = s
        self.action_in = nn.Linear(action_dim, s.width)
        self.pos = nn.Parameter(torch.randn(chunk_size, s.width) * 0.02)
        self.time_mlp = nn.Sequential(nn.Linear(2 * s.width, s.width), nn.SiLU(), nn.Linear(s.width, s.width))
        # layer i self-attends when i % self_attn_every == 0 and cross-attends to backbone layer i otherwise
        self.layers = nn.ModuleList(ExpertLayer(s, cross=i % s.self_attn_every != 0) for i in range(s.layers))
        self.norm = RMSNorm(s.width)
        self.action_out = nn.Linear(s.width, action_dim)

    def build_context(self, layer_kv: list[tuple[Tensor, Tensor]], prefix_mask: Tensor, extra: Tensor | None = None,
                      extra_mask: Tensor | None = None) -> list[LayerContext | None]:
        """Once per chunk: each layer's projected keys/values of the prefix (+ extra tokens for cross layers)."""
        if len(layer_kv) < self.s.layers:
            raise ValueError(f"the expert has {self.s.layers} layers but the backbone gave {len(layer_kv)}")
        return [layer.project_context(layer_kv[i], prefix_mask, extra, extra_mask) if layer.sees_prefix else None
                for i, layer in enumerate(self.layers)]

    def forward(self, x_t: Tensor, t: Tensor, context: list[LayerContext | None]) -> Tensor:
        a = self.action_in(x_t.to(self.action_in.weight.dtype)) + self.pos[: x_t.shape[1]]
        te = sinusoidal_encoding(t * 1000.0, self.s.width).to(a.dtype)[:, None].expand_as(a)
        x = self.time_mlp(torch.cat([a, te], dim=-1))
        for layer, ctx in zip(self.layers, context, strict=True):
            x = layer(x, ctx)
        return self.action_out(self.norm(x)).float()
