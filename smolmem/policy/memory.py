"""The Perceptual-Cognitive Memory Bank (PCMB): per-episode bank, retrieval, gate fusion, consolidation.

Follows MemoryVLA's released code: entries are detached copies of each step's tokens with their
timestep; retrieval is two cross-attention blocks whose *keys* carry a sinusoidal timestep encoding
(values and queries do not); fusion is `g * retrieved + (1 - g) * current` with `g` from a linear
gate initialised near 0.5 (or a plain average); over capacity, the most similar adjacent pair is
merged by averaging (or the oldest entry is dropped, FIFO). One bank holds a whole batch of
episodes that are written in lockstep, as in training groups and at inference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from smolmem.policy.attention import attention


def sinusoidal_encoding(t: Tensor, dim: int, max_period: float = 10_000.0) -> Tensor:
    """(...,) timesteps -> (..., dim) sin/cos features."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[..., None] * freqs
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TimestepEncoder(nn.Module):
    """Sinusoid of the entry's episode step, then Linear-SiLU-Linear, as in MemoryVLA."""

    def __init__(self, dim: int):
        super().__init__()
        self.freq_dim = max(8, dim // 4)
        self.mlp = nn.Sequential(nn.Linear(self.freq_dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, t: Tensor) -> Tensor:
        return self.mlp(sinusoidal_encoding(t, self.freq_dim))


class RetrievalBlock(nn.Module):
    """Cross-attention from the current tokens to the bank, post-LN residual, post-LN 4x GELU FFN."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.q, self.k, self.v = (nn.Linear(dim, dim) for _ in range(3))
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.ffn = nn.Sequential(nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim))

    def forward(self, x: Tensor, keys: Tensor, values: Tensor, key_mask: Tensor | None) -> Tensor:
        """x (R*B, N, D) reads keys/values (B, T, D): query row r*B + j reads bank j (R > 1: a group's frames)."""
        b, n, d = x.shape
        h, repeat = self.heads, b // keys.shape[0]

        def split(t: Tensor) -> Tensor:
            t = t.repeat(repeat, 1, 1) if t.shape[0] != b else t  # project the bank once, then tile it
            return t.view(b, -1, h, d // h).transpose(1, 2)

        out = attention(split(self.q(x)), split(self.k(keys)), split(self.v(values)), key_mask)
        x = self.norm1(x + out.transpose(1, 2).reshape(b, n, d))
        return self.norm2(x + self.ffn(x))


class GateFusion(nn.Module):
    """`g * retrieved + (1 - g) * current`, g = sigmoid(Linear([current, retrieved])), g ~ 0.5 at init."""

    def __init__(self, dim: int, mode: str = "gate"):
        super().__init__()
        if mode not in ("gate", "add"):
            raise ValueError(f"fusion mode must be 'gate' or 'add', got {mode!r}")
        self.mode = mode
        self.proj = nn.Linear(2 * dim, dim)
        nn.init.normal_(self.proj.weight, std=1e-3)
        nn.init.normal_(self.proj.bias, std=1e-3)
        self.last_gate: Tensor | None = None  # kept for visualisation (e.g. drawn on rollout videos)

    def forward(self, current: Tensor, retrieved: Tensor) -> Tensor:
        if self.mode == "add":
            return 0.5 * (current + retrieved)
        g = torch.sigmoid(self.proj(torch.cat([current, retrieved], dim=-1)))
        self.last_gate = g.detach()
        return g * retrieved + (1 - g) * current


class MemoryStream(nn.Module):
    """Retrieval (timestep encoding on keys only) and fusion for one stream of tokens."""

    def __init__(self, dim: int, heads: int = 4, layers: int = 2, fusion: str = "gate", timestep_encoding: bool = True):
        super().__init__()
        self.time_enc = TimestepEncoder(dim) if timestep_encoding else None
        self.blocks = nn.ModuleList(RetrievalBlock(dim, heads) for _ in range(layers))
        self.fusion = GateFusion(dim, fusion)

    def keys_values(self, entries: Tensor, times: Tensor) -> tuple[Tensor, Tensor]:
        """entries (B, L, N, D), times (B, L) -> keys and values of shape (B, L*N, D)."""
        b, length, n, d = entries.shape
        values = entries.reshape(b, length * n, d)
        if self.time_enc is None:
            return values, values
        enc = self.time_enc(times).unsqueeze(2).expand(b, length, n, d).reshape(b, length * n, d)
        return values + enc, values

    def forward(self, current: Tensor, entries: Tensor | None, times: Tensor | None,
                entry_mask: Tensor | None = None) -> Tensor:
        """current (B, N, D); entries (B, L, M, D) with times (B, L) and token mask (B, L, M)."""
        if entries is None or entries.shape[1] == 0:
            return current  # an empty bank passes the current tokens through (MemoryVLA, OpenVLA branch)
        keys, values = self.keys_values(entries, times)
        key_mask = None if entry_mask is None else entry_mask.reshape(entries.shape[0], -1)  # (B, L, N) -> (B, L*N)
        has_memory = None
        if key_mask is not None:
            has_memory = key_mask.any(dim=1)
            key_mask = key_mask | ~has_memory[:, None]  # an all-masked row would give NaN; it is replaced below
        x = current
        for block in self.blocks:
            x = block(x, keys, values, key_mask)
        fused = self.fusion(current, x)
        if has_memory is not None:
            fused = torch.where(has_memory[:, None, None], fused, current)  # nothing valid yet: pass through
        return fused

    def read_earlier_frames(self, current: Tensor, times: Tensor, token_mask: Tensor | None = None) -> Tensor:
        """current (G, B, N, D): G frames of B episodes in order, times (G, B), token_mask (G, B, N) -> fused
        (G, B, N, D), frame i reading a bank of frames 0..i-1 written unfused.

        Equal to G `forward` calls with each frame appended between them while no consolidation happens
        (G - 1 <= capacity), in one pass: the bank's keys and values are projected once, not once per frame.
        """
        g, b, n, d = current.shape
        if g == 1:
            return current
        entries = current[:-1].detach().float().transpose(0, 1)  # (B, G-1, N, D), as append_and_consolidate stores
        keys, values = self.keys_values(entries, times[:-1].T)
        t = (g - 1) * n
        tokens = (torch.ones(b, t, dtype=torch.bool, device=current.device) if token_mask is None
                  else token_mask[:-1].bool().transpose(0, 1).reshape(b, t))
        key_frame = torch.arange(g - 1, device=current.device).repeat_interleave(n)  # (T,)
        earlier = key_frame[None, :] < torch.arange(1, g, device=current.device)[:, None]  # (G-1 readers, T)
        key_mask = (earlier[:, None, :] & tokens[None]).reshape((g - 1) * b, t)
        has_memory = key_mask.any(dim=1)
        key_mask = key_mask | ~has_memory[:, None]
        readers = current[1:].reshape((g - 1) * b, n, d)
        x = readers
        for block in self.blocks:
            x = block(x, keys, values, key_mask)
        fused = torch.where(has_memory[:, None, None], self.fusion(readers, x), readers)
        return torch.cat([current[:1], fused.view(g - 1, b, n, d)])  # frame 0: an empty bank passes it through


@dataclass
class BankState:
    """The bank of a batch of episodes: entries (B, L, N, D) per stream, timesteps (B, L)."""

    entries: dict[str, Tensor] = field(default_factory=dict)
    times: Tensor | None = None
    masks: dict[str, Tensor] = field(default_factory=dict)  # (B, L, N) True for real tokens

    def mask(self, name: str) -> Tensor | None:
        return self.masks.get(name)

    def __len__(self) -> int:
        return 0 if self.times is None else self.times.shape[1]

    def to_tensors(self) -> dict[str, Tensor]:
        """Flat tensors for safetensors (a server keeps one bank per robot)."""
        out = {f"entries.{k}": v.contiguous() for k, v in self.entries.items()}
        out.update({f"masks.{k}": v.contiguous() for k, v in self.masks.items()})
        if self.times is not None:
            out["times"] = self.times.contiguous()
        return out

    @classmethod
    def from_tensors(cls, tensors: dict[str, Tensor]) -> BankState:
        entries = {k.split(".", 1)[1]: v for k, v in tensors.items() if k.startswith("entries.")}
        masks = {k.split(".", 1)[1]: v.bool() for k, v in tensors.items() if k.startswith("masks.")}
        return cls(entries=entries, times=tensors.get("times"), masks=masks)


@torch.no_grad()
def append_and_consolidate(state: BankState, new: dict[str, Tensor], t: Tensor, capacity: int,
                           mode: str = "merge", masks: dict[str, Tensor] | None = None) -> BankState:
    """Write one step (tokens (B, N, D) per stream, timestep (B,), optional token masks (B, N)) and
    consolidate down to `capacity` entries."""
    if mode not in ("merge", "fifo"):
        raise ValueError(f"consolidation must be 'merge' or 'fifo', got {mode!r}")
    entries, out_masks = {}, {}
    for name, tokens in new.items():
        item = tokens.detach().clone().unsqueeze(1)
        old = state.entries.get(name)
        entries[name] = item if old is None else torch.cat([old, item], dim=1)
        m = (masks or {}).get(name)
        m = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device) if m is None else m.bool()
        old_m = state.masks.get(name)
        if old_m is None and old is not None:
            old_m = torch.ones(old.shape[:3], dtype=torch.bool, device=tokens.device)
        out_masks[name] = m[:, None] if old_m is None else torch.cat([old_m, m[:, None]], dim=1)
    t = t.detach().to(torch.float32).unsqueeze(1)
    times = t if state.times is None else torch.cat([state.times, t], dim=1)
    while times.shape[1] > capacity:
        if mode == "fifo":
            entries = {k: v[:, 1:] for k, v in entries.items()}
            out_masks = {k: v[:, 1:] for k, v in out_masks.items()}
            times = times[:, 1:]
            continue
        entries, out_masks, times = _merge_most_similar_adjacent(entries, out_masks, times)
    return BankState(entries=entries, times=times, masks=out_masks)


def _merge_most_similar_adjacent(entries: dict[str, Tensor], masks: dict[str, Tensor], times: Tensor):
    """Average the adjacent pair with the highest mean token cosine (summed over streams); keep the earlier time."""
    b, length = times.shape
    sims = torch.zeros(b, length - 1, device=times.device)
    for v in entries.values():
        sims += F.cosine_similarity(v[:, :-1], v[:, 1:], dim=-1).mean(dim=-1)
    pair = sims.argmax(dim=1)  # (B,) index i: merge entries i and i+1
    idx = torch.arange(length, device=times.device).expand(b, length)
    keep = idx != (pair + 1)[:, None]  # drop the second of the pair
    rows = torch.arange(b, device=times.device)
    out, out_masks = {}, {}
    for name, v in entries.items():
        merged = v.clone()
        merged[rows, pair] = 0.5 * (v[rows, pair] + v[rows, pair + 1])
        out[name] = merged[keep].view(b, length - 1, *v.shape[2:])
        m = masks[name].clone()
        m[rows, pair] = m[rows, pair] | m[rows, pair + 1]
        out_masks[name] = m[keep].view(b, length - 1, *m.shape[2:])
    return out, out_masks, times[keep].view(b, length - 1)
