"""Action expert: causal self-attention, cached context equals uncached, flow matching shapes."""

import torch

from smolmem.policy.expert import ActionExpert, ExpertShape


def _expert(layers=4):
    torch.manual_seed(0)
    s = ExpertShape(width=48, layers=layers, heads=4, kv_heads=2, head_dim=16, ffn=96, context_kv_dim=32, extra_dim=24)
    return ActionExpert(s, action_dim=6, chunk_size=10).eval()


def _prefix(b=2, t=7, layers=4):
    kv = [(torch.randn(b, 2, t, 16), torch.randn(b, 2, t, 16)) for _ in range(layers)]
    mask = torch.ones(b, t, dtype=torch.bool)
    mask[1, 5:] = False  # padding in the second sample
    return kv, mask


def test_later_action_token_does_not_change_earlier_outputs():
    expert = _expert()
    kv, mask = _prefix()
    ctx = expert.build_context(kv, mask)
    x = torch.randn(2, 10, 6)
    t = torch.full((2,), 0.5)
    out = expert(x, t, ctx)
    x2 = x.clone()
    x2[:, 7:] += torch.randn(2, 3, 6)
    out2 = expert(x2, t, ctx)
    torch.testing.assert_close(out[:, :7], out2[:, :7])
    assert not torch.allclose(out[:, 7:], out2[:, 7:])


def test_padded_prefix_keys_are_ignored():
    expert = _expert()
    kv, mask = _prefix()
    ctx = expert.build_context(kv, mask)
    x, t = torch.randn(2, 10, 6), torch.full((2,), 0.3)
    out = expert(x, t, ctx)
    kv2 = [(k.clone(), v.clone()) for k, v in kv]
    for k, v in kv2:
        k[1, :, 5:] = 100.0
        v[1, :, 5:] = -100.0
    out2 = expert(x, t, expert.build_context(kv2, mask))
    torch.testing.assert_close(out[1], out2[1])


def test_cached_context_matches_recomputation_across_denoising_steps():
    from lerobot.policies.common.flow_matching import euler_integrate

    expert = _expert()
    kv, mask = _prefix()
    extra, extra_mask = torch.randn(2, 3, 24), torch.ones(2, 3, dtype=torch.bool)
    noise = torch.randn(2, 10, 6)
    ctx = expert.build_context(kv, mask, extra, extra_mask)
    cached = euler_integrate(lambda x, t: expert(x, t, ctx), noise, num_steps=5)
    uncached = euler_integrate(lambda x, t: expert(x, t, expert.build_context(kv, mask, extra, extra_mask)), noise,
                               num_steps=5)
    torch.testing.assert_close(cached, uncached)
    assert cached.shape == (2, 10, 6)


def test_layers_interleave_self_and_cross_attention():
    expert = _expert(layers=6)
    assert [layer.cross for layer in expert.layers] == [False, True, False, True, False, True]


def test_self_attention_layers_read_their_prefix_layer():
    from dataclasses import replace

    torch.manual_seed(0)
    s = ExpertShape(width=48, layers=2, heads=4, kv_heads=2, head_dim=16, ffn=96, context_kv_dim=32, extra_dim=24,
                    prefix_self_attn=True)  # one self-attention layer, one cross-attention layer (the nano-cpu shape)
    expert = ActionExpert(s, action_dim=6, chunk_size=10).eval()
    kv, mask = _prefix(layers=2)
    x, t = torch.randn(2, 10, 6), torch.full((2,), 0.4)
    out = expert(x, t, expert.build_context(kv, mask))
    changed = [(kv[0][0] + torch.randn_like(kv[0][0]), kv[0][1] + torch.randn_like(kv[0][1])), kv[1]]
    assert not torch.allclose(out, expert(x, t, expert.build_context(changed, mask)))
    torch.manual_seed(0)
    plain = ActionExpert(replace(expert.s, prefix_self_attn=False), action_dim=6, chunk_size=10).eval()
    torch.testing.assert_close(plain(x, t, plain.build_context(kv, mask)), plain(x, t, plain.build_context(changed, mask)))
