"""The written-out CPU attention used in training gives what PyTorch's fused kernel gives, gradients included."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from smolmem.policy.attention import attention


def _fused(q, k, v, key_mask, causal):
    mask = None if key_mask is None else key_mask[:, None, None, :]
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal, enable_gqa=q.shape[1] != k.shape[1])


@pytest.mark.parametrize("causal", [False, True])
@pytest.mark.parametrize("kv_heads", [6, 2])
def test_written_out_attention_matches_the_fused_kernel_and_its_gradients(causal: bool, kv_heads: int) -> None:
    torch.manual_seed(0)
    q = torch.randn(3, 6, 5, 8, requires_grad=True)
    t = 5 if causal else 7
    k = torch.randn(3, kv_heads, t, 8, requires_grad=True)
    v = torch.randn(3, kv_heads, t, 8, requires_grad=True)
    key_mask = None if causal else torch.tensor([[1, 1, 0, 1, 0, 1, 1], [0] * 7, [1] * 7], dtype=torch.bool)
    out = attention(q, k, v, key_mask, causal)
    ref = _fused(q, k, v, key_mask, causal)
    assert torch.allclose(out, ref, atol=1e-5)
    if key_mask is not None:  # a sample whose every key is masked reads nothing, as in the fused kernel
        assert out[1].abs().max() == 0
    w = torch.randn_like(out)
    grads = torch.autograd.grad((out * w).sum(), (q, k, v))
    ref_grads = torch.autograd.grad((ref * w).sum(), (q, k, v))
    for g, r in zip(grads, ref_grads, strict=True):
        assert torch.isfinite(g).all()
        assert torch.allclose(g, r, atol=1e-5)


def test_attention_without_gradients_is_the_fused_kernel() -> None:
    q, k = torch.randn(2, 4, 3, 8), torch.randn(2, 2, 6, 8)
    with torch.no_grad():
        assert torch.equal(attention(q, k, k), _fused(q, k, k, None, False))


def test_causal_attention_after_a_prefix_sees_the_prefix_and_no_later_token() -> None:
    torch.manual_seed(0)
    q = torch.randn(2, 4, 5, 8, requires_grad=True)
    k = torch.randn(2, 2, 3 + 5, 8, requires_grad=True)  # 3 prefix keys, then the queries' own 5
    v = torch.randn(2, 2, 3 + 5, 8, requires_grad=True)
    key_mask = torch.tensor([[1, 0, 1] + [1] * 5, [1] * 8], dtype=torch.bool)
    seen = torch.ones(5, 8, dtype=torch.bool).tril(3)  # query i: every prefix key and its own keys 0..i
    ref = F.scaled_dot_product_attention(q, k, v, attn_mask=key_mask[:, None, None, :] & seen, enable_gqa=True)
    out = attention(q, k, v, key_mask, causal=True)
    assert torch.allclose(out, ref, atol=1e-5)
    with torch.no_grad():
        assert torch.allclose(attention(q, k, v, key_mask, causal=True), ref, atol=1e-5)
    w = torch.randn_like(out)
    (grad_k,) = torch.autograd.grad((out * w)[:, :, :2].sum(), (k,))
    assert grad_k[:, :, :3].abs().sum() > 0 and grad_k[:, :, 3 + 2:].abs().max() == 0  # no query 0-1 reads key 2+
