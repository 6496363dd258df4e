"""`attention`: scaled dot-product attention for the expert and the memory bank, fastest kernel per device.

On CPU, the backward pass of PyTorch's fused flash-attention kernel is slow for the short sequences used
here (50 action tokens, 128-token memory reads): 2-5x slower than two matrix products and a softmax. So
training on CPU writes the attention out, with the softmax in float32; inference (no gradient, where the
fused kernel is faster) and other devices use `F.scaled_dot_product_attention` (`benchmarks/cpu_attention.py`).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def attention(q: Tensor, k: Tensor, v: Tensor, key_mask: Tensor | None = None, causal: bool = False) -> Tensor:
    """q (B, H, L, D), k/v (B, Hkv, T, D) with H a multiple of Hkv, key_mask (B, T) bool -> (B, H, L, D).

    Query head h reads key/value head h // (H // Hkv), as in grouped-query attention. `causal`: the last L
    keys are the queries' own, each query seeing those up to itself; any T - L keys before them (a prefix)
    every query sees.
    """
    b, h, n, d = q.shape
    kv_heads, t = k.shape[1], k.shape[2]
    if q.device.type != "cpu" or not torch.is_grad_enabled():
        mask = None if key_mask is None else key_mask[:, None, None, :]
        if causal and t != n:  # is_causal aligns the mask top-left; the prefix needs it bottom-right
            seen = torch.ones(n, t, dtype=torch.bool, device=q.device).tril(t - n)
            mask, causal = seen if mask is None else mask & seen, False
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal,
                                              enable_gqa=q.shape[1] != k.shape[1])
    rep = h // kv_heads
    # (B, Hkv, rep * L, D): each key/value head serves its rep query heads without being copied
    scores = (q.reshape(b, kv_heads, rep * n, d) * d**-0.5) @ k.transpose(-1, -2)
    # masks as a float32 bias: adding it casts the scores up and masks them in one pass over the largest tensor
    # of the step; a finite fill gives a query with no valid key a uniform softmax (zeroed below), finite gradients
    hidden = torch.finfo(torch.float32).min / 2
    bias = None
    if causal:
        future = torch.ones(n, t, dtype=torch.bool, device=q.device).triu(1 + t - n).repeat(rep, 1)
        bias = torch.zeros(future.shape, device=q.device).masked_fill(future, hidden)
    if key_mask is not None:
        keys = torch.zeros(key_mask.shape, device=q.device).masked_fill(~key_mask, hidden)[:, None, None, :]
        bias = keys if bias is None else bias + keys
    scores = scores.float() if bias is None else scores + bias
    out = scores.softmax(-1).to(v.dtype) @ v
    if key_mask is not None:  # as F.scaled_dot_product_attention: zeros where every key is masked
        out = out * key_mask.any(-1).to(out.dtype)[:, None, None, None]
    return out.reshape(b, h, n, d)
